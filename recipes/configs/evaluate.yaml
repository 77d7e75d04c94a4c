# recipes/evaluate.py: roll checkpoints out through a TorchRL Collector and report (docs/evaluation.md).
#   python recipes/evaluate.py '+policies.base=[runs/base/checkpoints/best]' '+policies.recast=[runs/recast/checkpoints/best]' \
#       'envs=[ButtonSequence-T1,PushCube]' envs.PushCube.obs_mode=state episodes=50 out_dir=results/eval
defaults:
  - envs: []           # the evaluated env configs (envs/NAME.yaml): envs=[A,B] envs.A.FIELD=VALUE
  - envs@held_out_envs: [ButtonSequence]   # held_out=true: also these; 'envs@held_out_envs=[A]' held_out_envs.A.FIELD=VALUE
  - _self_
  - override hydra/job_logging: stdout

policies: {}           # label -> list of checkpoints (one per training seed; their episodes are pooled)
held_out: false        # also evaluate held_out_envs, checking their programs are absent from every policy's training store
episodes: 20           # per policy, condition and task
seed: 100000           # scene seeds seed .. seed + episodes - 1 (demos are collected from seed 0 upwards)
noise_seed: 0          # generation noise: a function of (noise_seed, episode seed, call), the same for every policy
processes: 2           # evaluation processes, each running whole episodes (policy and simulator together)
num_workers: 0         # simulator processes under each (a ParallelEnv, batched policy calls; 0: none)
conditions: [full]     # add reset_each_call for the Full vs Reset diagnostic (memory policies only)
probe: false           # linear probe of task progress from W_t (memory policies, tasks that publish progress)
videos: 1              # mp4s of the first full-condition episodes per (policy, task), rendered in the evaluation itself; 0: none
use_ema: true
out_dir: results/eval
title: Evaluation
threads: 1             # torch intra-op threads of this process (null: torch's default); simulator workers use 1
log_level: INFO

hydra:
  searchpath: [pkg://recast_rl.configs]   # the env configs: groups env / envs (recast_rl/envs/config_groups.py)
  help:                # `python recipes/evaluate.py --help`: the recipe's docstring, these options, its config groups
    app_name: evaluate
    template: ${recipe_help:evaluate}
  run:
    dir: .
  sweep:              # -m: only Hydra's record of the sweep (multirun.yaml) goes here; each job writes
    dir: multirun/${now:%Y-%m-%d}/${now:%H-%M-%S}   #   to its own out_dir (interpolate the swept keys)
    subdir: .
  output_subdir: null
  job:
    chdir: false
