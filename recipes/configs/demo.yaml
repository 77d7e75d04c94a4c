# recipes/demo.py: the main job (`make demo`): demos of the ButtonSequence distribution -> four arms on equal
# budgets -> one evaluation on held-out T1-T3 and the distribution, same seeds (docs/demo.md). `make demo-full`
# runs budget=full (adds the paper-recipe arm and the set trained on T1-T3 themselves).
#   python recipes/demo.py                      # the default budget (docs/results.md: measured time)
#   python recipes/demo.py budget=full          # larger budgets, PushCube gate, state studies (hours on a CPU)
defaults:
  - budget: small
  - _self_
  - override hydra/job_logging: stdout

out_dir: runs/demo            # demos/<set>/, demos_privileged/<set>/, runs/<set>/<arm>/, evaluations/, results/, summary.md
training_sets:                # one store and one checkpoint per arm and set (steps and windows per recipe: budget/*.yaml)
  held_out:                   # the paper's protocol: train on the distribution (programs of 1-4 presses over orange /
    tasks: {ButtonSequence: sequence}   # blue, T1-T3 excluded; tasks: env config -> group, for the state studies)
    evaluate:                 # evaluated on: T1-T3 held out (evaluate.py held_out=true refuses a program of the
      ButtonSequence-T1: sequence       #   set's store) and the training distribution itself (new scene seeds)
      ButtonSequence-T2: sequence
      ButtonSequence-T3: sequence
      ButtonSequence: sequence
    privileged_arms: true     # the privileged arm trains here too (the button tasks publish their progress)
env_overrides:                # every task: state observations, each policy call's chunk run inside the env (the
  obs_mode: state             #   transform stack's episodes to the entry, TorchRL's per-step machinery once per call:
  chunk_execution: env        #   docs/envs.md, "The chunk inside the env"); the instruction text the only
  task_kwargs: {program_in_state: false}   # description of the program (docs/experiments/held_out_instructions.md)
task_overrides: {}            # {env config: EnvConfig fields} for one task only
policy: demo                  # the CPU main job's preset: tiny's layout at width 64 (tiny, width 32, did not learn the
                              #   motor skill at this budget; small, 128, learned less in the same wall time;
                              #   docs/results.md "Main job preset")
encoder: {type: small, state_token: joint, text_encoder: gru}   # every arm's encoder (train.py encoder=, its
                              #   SmallEncoderConfig fields): the GRU reads new programs where the transformer does not
                              #   (docs/experiments/held_out_instructions.md)
arms:                         # label -> memory kind, training recipe (recipes/configs/recipe/) and its field
                              #   overrides, memory flavour, whether it sees the task's progress and whether its
                              #   training step goes through torch.compile (train.py compile_step)
  # Matched Base and the oracle: recast's recipe, budget and seed without the memory, so the two differ only in
  # the memory (docs/results.md, "The memoryless arms on the memory recipe": Matched Base 12 / 10 / 70 % on T1-T3
  # against 10 / 6 / 64 on single decision frames at 3,500 x 32, in 0.95x its CPU time; the oracle in 0.77x)
  # Every arm trains with the next-press loss (recipe.next_press_weight: docs/objectives.md), which took the oracle
  # from 20 / 6 % to 50 / 62 % and RecastVLA from 12 / 10 % to 30 / 34 % on held-out T1 / T2
  # (docs/experiments/held_out_instructions.md)
  matched_base: {memory: none, recipe: memory, recipe_overrides: {next_press_weight: 0.5}, compile_step: true}
  oracle: {memory: none, recipe: memory, privileged: true, recipe_overrides: {next_press_weight: 0.5},
           compile_step: true}    # upper bound: progress in its task state
  # the memory arms write from the replicas' noised-action features (the paper's Algorithm 1) instead of a
  # K-step generation per frame: the same success at half the step time (docs/results.md, "Main job preset").
  # compile_step: ~1.6x faster memory-recipe steps after ~70 s of compilation (benchmarks/compile_step.py);
  # the paper recipe gains 1.30x, which its steps do not turn into a saving beside another run (recast_paper
  # compiled: 8.9 min against 7.4 eager at 3,500 steps; docs/results.md), so it stays eager
  recast: {memory: shared, recipe: memory, memory_flavour: fast,
           recipe_overrides: {write_source: noised, next_press_weight: 0.5}, compile_step: true}
  layer_local: {memory: layer_local, recipe: memory, memory_flavour: fast,
                recipe_overrides: {write_source: noised, next_press_weight: 0.5}, compile_step: true}
reset_arms: [recast]          # arms also evaluated with reset_each_call (W_0 before every call) when the
                              #   budget's conditions name it
balance: task                 # every task the same share of training windows (train.py balance=)
train_seed: 0
train_overrides: []           # extra train.py overrides for every arm (Adam's lr is per recipe: budget/*.yaml budgets,
                              #   chosen by measurement: docs/results.md, "Learning to press", "Fewer steps at a
                              #   larger learning rate")
parallel_jobs: 2              # stages at once (collect, train, evaluate; an evaluation runs `processes` of its own);
                              #   each training gets `threads` torch threads
threads: 1
eval_seed: 100000             # evaluation scene seeds eval_seed .. eval_seed + episodes - 1 (demos use 0, 1, ...)
processes: 0                 # processes of each evaluation stage (one stage per policy and group; each runs whole
                             #   episodes, policy and simulator together; 0: in the stage's own process, so the
                             #   queue keeps `parallel_jobs` processes on the cores: docs/results.md, "The main job")
num_workers: 0               # simulator processes under each (0: the env in the evaluation process)
state_studies_processes: 2   # evaluation processes of the state studies (budget=full; a stage of its own at the end)
python: null                  # interpreter for the stages; null: this one
log_level: INFO

hydra:
  help:                # `python recipes/demo.py --help`: the recipe's docstring, these options, its config groups
    app_name: demo
    template: ${recipe_help:demo}
  run:
    dir: .
  output_subdir: null
  job:
    chdir: false
