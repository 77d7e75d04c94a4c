# recipes/collect_demos.py: scripted-expert demos into one demo store (docs/data.md).
#   python recipes/collect_demos.py env=ButtonSequence env.max_episode_steps=200 episodes=200 out_dir=demos/buttons
#   python recipes/collect_demos.py 'envs=[ButtonSequence,ButtonCount]' envs.ButtonCount.obs_mode=state episodes=100 out_dir=demos/memory
defaults:
  - env: null          # one env config (envs/NAME.yaml): env=A env.FIELD=VALUE
  - envs: []           # several, one task each in the store: envs=[A,B] envs.A.FIELD=VALUE
  - _self_
  - override hydra/job_logging: stdout   # log to the terminal only (no collect_demos.log in the cwd)

episodes: 10           # stored episodes per env (a rerun resumes until this many are stored)
out_dir: ???           # store directory; an existing store is resumed (same H and schema)
chunk_size: null       # H of the stored action chunks; null: the env configs' chunk_size (must agree)
obs_mode: null         # override the env configs' obs_mode (state | rgb | rgb+state); images are stored only with rgb
keep_failures: false   # also store failed episodes (episode_success=False)
seed: 0                # first reset seed of an env new to the store (resumes continue from the store's next_seed)
max_attempts: null     # per env and call; null: 10 x episodes
pad_to: {}             # zero-pad low-dim fields so several tasks share a schema, e.g. {task_state: 32}
expert: null           # "module:Class" overriding recast_rl.envs.experts.make_expert(task_id)
threads: 1             # torch intra-op threads of this process (null: torch's default); simulator workers use 1
log_level: INFO

hydra:
  searchpath: [pkg://recast_rl.configs]   # the env configs: groups env / envs (recast_rl/envs/config_groups.py)
  help:                # `python recipes/collect_demos.py --help`: the recipe's docstring, these options, its config groups
    app_name: collect_demos
    template: ${recipe_help:collect_demos}
  run:
    dir: .             # write nothing next to the store
  sweep:              # -m: only Hydra's record of the sweep (multirun.yaml) goes here; each job writes
    dir: multirun/${now:%Y-%m-%d}/${now:%H-%M-%S}   #   to its own out_dir (interpolate the swept keys)
    subdir: .
  output_subdir: null
  job:
    chdir: false
