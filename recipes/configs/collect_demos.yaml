# recipes/collect_demos.py: scripted-expert demos into one demo store (docs/data.md).
#   python recipes/collect_demos.py env=ButtonSequence episodes=200 out_dir=demos/buttons
#   python recipes/collect_demos.py 'env=[ButtonSequence,ButtonCount]' episodes=100 out_dir=demos/memory
env: ???               # env config name(s) (envs/NAME.yaml) or YAML path(s); a list puts several tasks in one store
episodes: 10           # stored episodes per env (a rerun resumes until this many are stored)
out_dir: ???           # store directory; an existing store is resumed (same H and schema)
out: null              # the old name of out_dir: refused with a message
chunk_size: null       # H of the stored action chunks; null: the env configs' chunk_size (must agree)
obs_mode: null         # override the env configs' obs_mode (state | rgb | rgb+state); images are stored only with rgb
keep_failures: false   # also store failed episodes (episode_success=False)
seed: 0                # first reset seed of an env new to the store (resumes continue from the store's next_seed)
max_attempts: null     # per env and call; null: 10 x episodes
pad_to: {}             # zero-pad low-dim fields so several tasks share a schema, e.g. {task_state: 32}
expert: null           # "module:Class" overriding recast_rl.envs.experts.make_expert(task_id)
env_overrides: {}      # extra EnvConfig fields for every env, e.g. {max_episode_steps: 200}
task_overrides: {}     # {env name: EnvConfig fields} for one env only, e.g. {PushCube: {pad_offset: {task_state: 18}}}
threads: 1             # torch intra-op threads of this process (null: torch's default); simulator workers use 1
log_level: INFO

defaults:
  - _self_
  - override hydra/job_logging: stdout   # log to the terminal only (no collect_demos.log in the cwd)

hydra:
  run:
    dir: .             # write nothing next to the store
  output_subdir: null
  job:
    chdir: false
