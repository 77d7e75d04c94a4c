# recipes/train.py: train a RecastVLA policy (or Matched Base, memory=none) on a demo store (docs/training.md).
#   python recipes/train.py data=demos/buttons env=ButtonSequence policy=small memory=shared recipe=paper out_dir=runs/x
#   python recipes/train.py ... env=ButtonSequence env.obs_mode=state eval.every=100   # an env field, the Hydra way
#   torchrun --nproc_per_node=2 recipes/train.py data=... device=cuda        # DistributedDataParallel
defaults:
  - env: null         # env config (envs/NAME.yaml), e.g. env=PushCube env.max_episode_steps=80: names the task
                       #   (tasks: null -> {env: env}) and is the closed-loop eval env
  - recipe: paper      # paper: T=4, stride 1, R=4, noised writes | memory: T=16 from the episode start, stride H, R=2, generated writes
  - encoder: small     # small: trained from scratch (CPU default) | hf: a Hugging Face Qwen-VL backbone on camera
                       #   images (encoder=hf encoder.name_or_path=DIR; recipes/configs/encoder/, docs/backbone.md)
  - _self_
  - override hydra/job_logging: stdout

data: ???              # demo store directory (recipes/collect_demos.py)
tasks: null            # {task name in the store: group}; null: {env: env} if env is set, else every task of the store
val_fraction: 0.1      # held-out episodes per task (DemoStore.split_episodes); 0 disables validation and the best checkpoint
split_seed: 0
balance: none          # none: windows uniform over all frames | task: each task an equal share | group: each group

policy: small          # preset: tiny | demo | small | paper
memory: shared         # shared (RecastVLA) | layer_local (App. A.2 control) | none (Matched Base)
chunk_size: null       # H; null: the store's H (another value than the store's is refused)
memory_flavour: paper  # paper: the paper's memory equations | fast: the CPU flavour (config.MEMORY_FLAVOURS, docs/policy.md)
policy_overrides: {}   # extra preset fields, e.g. +policy_overrides.num_blocks=2 on the command line

# window, stride, anchor, strict_length, replicas, write_source, burn_in, write_repeats: set by the recipe group
window_schedule: null  # window-length curriculum [[first_step, T], ...], e.g. [[0,2],[300,4]]; null: the recipe's T
memory_schedule:
  inner_lr_warmup_steps: 0    # ramp the memory's step size eta from start x eta to eta over these steps; 0: off
  inner_lr_warmup_start: 0.1
batch_size: 8          # windows per optimiser step (per rank under torchrun)
steps: 1000            # optimiser steps
optim:
  lr: 3.0e-4
  weight_decay: 0.01
  betas: [0.9, 0.95]
  grad_clip: 1.0       # max global grad norm; null: no clipping
schedule:
  warmup_steps: 50
  min_lr_ratio: 0.1    # cosine decays to lr x this at the last step
ema:
  decay: 0.999
  warmup: true         # decay ramps as min(decay, (1 + n) / (10 + n)) over the first averages
precision: fp32        # fp32 | bf16 (autocast; the memory update stays fp32)
compile_step: false    # torch.compile each position's expert forward and memory step (training loss only; the
                       #   first step pays ~1 min of compilation on a CPU core: docs/training.md "Compiling the step")
seed: 0
device: cpu            # cpu | cuda (cuda:LOCAL_RANK under torchrun)
threads: 1             # torch intra-op threads of this process (null: torch's default; 1 lets two runs share 2 cores)
find_unused_parameters: false  # DDP option

out_dir: ???           # run directory: config.yaml, logs/, checkpoints/{last,best}, curves.json, curves.png
resume: false          # continue the run in out_dir from checkpoints/last (same config required)
log_every: 10          # train-loss log interval (steps)
val_every: 100         # validation interval (steps); EMA weights, fixed held-out windows and noise
val_batches: 4         # validation batches of batch_size windows
checkpoint_every: 200  # last-checkpoint interval (steps); also written at the end
logger: csv            # csv | tensorboard | wandb | null
progress: true         # tqdm bar
eval:                  # optional closed-loop evaluation of the EMA policy (slow: real sim); the success rate per
  every: 0             #   task goes into curves.json (learning curves). steps; 0: off
  tasks: null          # env config names evaluated, e.g. [ButtonSequence,ButtonCount]; null: the env node (env=NAME)
  task_fields: {}      # EnvConfig fields for every eval.tasks env, e.g. +eval.task_fields.obs_mode=state (tasks null: env.FIELD=VALUE)
  episodes: 4
  seed: 10000
log_level: INFO

hydra:
  searchpath: [pkg://recast_rl.configs]   # the env configs: groups env / envs (recast_rl/envs/config_groups.py)
  help:                # `python recipes/train.py --help`: the recipe's docstring, these options, its config groups
    app_name: train
    template: ${recipe_help:train}
  run:
    dir: .
  sweep:              # -m: only Hydra's record of the sweep (multirun.yaml) goes here; each job writes
    dir: multirun/${now:%Y-%m-%d}/${now:%H-%M-%S}   #   to its own out_dir (interpolate the swept keys)
    subdir: .
  output_subdir: null
  job:
    chdir: false
