# recipes/evaluate.py: roll checkpoints out through a TorchRL Collector and report (docs/evaluation.md).
#   python recipes/evaluate.py '+policies.base=[runs/base/checkpoints/best]' '+policies.recast=[runs/recast/checkpoints/best]' \
#       'tasks=[ButtonSequence-T1,PushCube]' episodes=50 out_dir=results/eval
policies: {}           # label -> list of checkpoints (one per training seed; their episodes are pooled)
tasks: ???             # env config names (envs/NAME.yaml) evaluated
held_out: false        # also evaluate held_out_tasks, checking their programs are absent from every policy's training store
held_out_tasks: [ButtonSequence]
env_overrides: {}      # EnvConfig fields for every task, e.g. {obs_mode: state, pad_to: {task_state: 32}}
task_overrides: {}     # {env name: EnvConfig fields} for one task only, e.g. {PushCube: {pad_offset: {task_state: 18}}}
episodes: 20           # per policy, condition and task
seed: 100000           # scene seeds seed .. seed + episodes - 1 (demos are collected from seed 0 upwards)
noise_seed: 0          # generation noise: a function of (noise_seed, episode seed, call), the same for every policy
num_workers: 2         # simulator processes (0: one env in this process)
conditions: [full]     # add reset_each_call for the Full vs Reset diagnostic (memory policies only)
probe: false           # linear probe of task progress from W_t (memory policies, tasks that publish progress)
videos: 1              # mp4s of the first episodes per (policy, task); 0: none
use_ema: true
out_dir: results/eval
title: Evaluation
threads: 1             # torch intra-op threads of this process (null: torch's default); simulator workers use 1
log_level: INFO

defaults:
  - _self_
  - override hydra/job_logging: stdout

hydra:
  run:
    dir: .
  output_subdir: null
  job:
    chdir: false
