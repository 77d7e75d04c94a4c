# recipes/demo.py: the main job (`make demo`): demos -> four policies on equal budgets -> one evaluation
# (docs/demo.md). `make demo-full` runs budget=full.
#   python recipes/demo.py                      # the default budget (measured ~66 min on 2 CPU cores)
#   python recipes/demo.py budget=full          # larger budgets (hours on a CPU)
defaults:
  - budget: small
  - _self_
  - override hydra/job_logging: stdout

out_dir: runs/demo            # demos/, runs/<set>/<arm>/, evaluations/<set>/, results/, summary.md; a rerun resumes
training_sets:                # one checkpoint per arm and set (steps per set: budget/*.yaml); each task is evaluated
  memory:                     #   with its set's checkpoints. tasks: env config -> group (state studies' groups)
    tasks: {ButtonSequence-T1: sequence, ButtonSequence-T2: sequence, ButtonSequence-T3: sequence, ButtonCount: count}
  manipulation:               # PushCube, the gate that the pipeline learns (Matched Base >= 70%)
    tasks: {PushCube: manipulation}
env_overrides:                # every task: state observations, task_state zero-padded to one width
  obs_mode: state
  pad_to: {task_state: 36}
task_overrides:               # PushCube's task_state (17 values: poses) in columns 18-34, after the button tasks'
  PushCube: {pad_offset: {task_state: 18}}   # (18: layout and program): one store, no column mixing meanings
policy: small
arms:                         # label -> memory kind and training recipe (recipes/configs/recipe/)
  matched_base: {memory: none, recipe: paper}
  layer_local: {memory: layer_local, recipe: paper}
  recast_paper: {memory: shared, recipe: paper}
  recast_memory: {memory: shared, recipe: memory}
frames_per_step: 32           # equal budgets: every arm trains a set's steps on this many frames each
                              #   (windows per step = frames_per_step / T: 8 for the paper recipe, 2 for memory)
balance: task                 # every task the same share of training windows (train.py balance=)
train_seed: 0
train_overrides: []           # extra train.py overrides for every arm, e.g. ["schedule.warmup_steps=10"]
eval_seed: 100000             # evaluation scene seeds eval_seed .. eval_seed + episodes - 1 (demos use 0, 1, ...)
num_workers: 2                # simulator processes while evaluating
python: null                  # interpreter for the stages; null: this one
log_level: INFO

hydra:
  run:
    dir: .
  output_subdir: null
  job:
    chdir: false
