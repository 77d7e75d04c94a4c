# recipes/state_interventions.py: the state studies on one multi-task checkpoint (docs/evaluation.md).
#   python recipes/state_interventions.py checkpoint=runs/recast/checkpoints/best \
#       'envs=[ButtonSequence-T1,ButtonSequence-T2,ButtonCount,PushCube]' \
#       '+groups={ButtonSequence-T1: sequence, ButtonSequence-T2: sequence, ButtonCount: count, PushCube: manipulation}'
defaults:
  - envs: []           # the evaluated env configs (envs/NAME.yaml): envs=[A,B] envs.A.FIELD=VALUE
  - _self_
  - override hydra/job_logging: stdout

checkpoint: ???        # one multi-task RecastVLA (or layer-local) checkpoint
groups: ???            # {env config name: group}, one entry per env of envs: which tasks are similar (same group)
sources: {}            # optional {target: {similar_task: SOURCE, other_task: SOURCE}}; default: the next task of
                       #   the target's group (similar) and the first task of the next group (other), in `groups` order
source_seed: 900000    # each source rollout's scene seed (fixed before any target episode; kept whatever its outcome)
episodes: 20
seed: 100000
noise_seed: 0
processes: 2           # evaluation processes for Full and Reset (each runs whole episodes: recast_rl/evaluation/shards.py)
num_workers: 2         # simulator processes of the imported-state conditions (a ParallelEnv)
use_ema: true
out_dir: results/state_interventions
threads: 1             # torch intra-op threads of this process (null: torch's default); simulator workers use 1
log_level: INFO

hydra:
  searchpath: [pkg://recast_rl.configs]   # the env configs: groups env / envs (recast_rl/envs/config_groups.py)
  help:                # `python recipes/state_interventions.py --help`: the recipe's docstring, these options, its config groups
    app_name: state_interventions
    template: ${recipe_help:state_interventions}
  run:
    dir: .
  sweep:              # -m: only Hydra's record of the sweep (multirun.yaml) goes here; each job writes
    dir: multirun/${now:%Y-%m-%d}/${now:%H-%M-%S}   #   to its own out_dir (interpolate the swept keys)
    subdir: .
  output_subdir: null
  job:
    chdir: false
