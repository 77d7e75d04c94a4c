# recipes/state_interventions.py: the state studies on one multi-task checkpoint (docs/evaluation.md).
#   python recipes/state_interventions.py checkpoint=runs/recast/checkpoints/best \
#       '+groups={ButtonSequence-T1: sequence, ButtonSequence-T2: sequence, ButtonCount: count, PushCube: manipulation}'
checkpoint: ???        # one multi-task RecastVLA (or layer-local) checkpoint
groups: ???            # {env config name: group}: the evaluated tasks and which are similar (same group)
sources: {}            # optional {target: {similar_task: SOURCE, other_task: SOURCE}}; default: the next task of
                       #   the target's group (similar) and the first task of the next group (other), in `groups` order
source_seed: 900000    # each source rollout's scene seed (fixed before any target episode; kept whatever its outcome)
env_overrides: {}      # EnvConfig fields for every task, e.g. {obs_mode: state, pad_to: {task_state: 32}}
task_overrides: {}     # {env name: EnvConfig fields} for one task only, e.g. {PushCube: {pad_offset: {task_state: 18}}}
episodes: 20
seed: 100000
noise_seed: 0
num_workers: 2
use_ema: true
out_dir: results/state_interventions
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
