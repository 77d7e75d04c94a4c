# recipes/so101_rollout.py: trials of a checkpoint on SO101Env (docs/so101.md, "Rollouts").
#   python recipes/so101_rollout.py checkpoint=ckpt/buttons out_dir=rollouts/b     # simulator, 20 trials
#   python recipes/so101_rollout.py checkpoint=ckpt/buttons out_dir=rollouts/real backend=lerobot max_episode_steps=600 \
#       '+backend_kwargs={port: /dev/ttyACM0}'
defaults:
  - env: SO101ButtonSequence  # sim: the env config (envs/NAME.yaml, backend so101_sim) the env is built from, as the
                              # demos were: task kwargs, obs_mode, camera size, chunk_size (must equal the policy's),
                              # episode limit; env.FIELD=VALUE changes one; unused with backend=lerobot
  - _self_
  - override hydra/job_logging: stdout

checkpoint: ???            # checkpoint directory (recast_rl.checkpoint.save_checkpoint)
use_ema: true              # load the EMA weights (false: the raw trained weights)
device: cpu
torch_threads: 1           # torch intra-op threads (null: torch's default); on CPU next to the simulator's render
                           # threads, 2 threads made policy calls 30-60x slower here (docs/so101.md, "Rollouts")
backend: sim               # sim | lerobot
backend_kwargs: {}         # lerobot: passed to LeRobotBackend (port, robot_id, cameras, ...); refused with sim
instruction: ""            # lerobot: the task text (the arm gives none); refused with sim (the task writes its own)
trials: 20                 # the paper's protocol: 20 trials per task
seed: 0                    # trial k resets the simulator from seed + k (hardware ignores it)
max_episode_steps: null    # env steps per trial before truncation; null: the env config's (sim), required on hardware
max_relative_target: null  # largest joint change per step (LeRobot units), scalar or {joint: value}; null: off
joint_limits: null         # {joint: [lower, upper]} narrowing the URDF limits (LeRobot units)
watchdog_s: null           # hold the arm when no command arrives within this many seconds (hardware: e.g. 0.5)
out_dir: ???               # directory for trials.jsonl / trials.csv / videos (must not hold a trial log yet)
video: false               # write the frames the policy saw per trial to <out_dir>/videos/trial_<k>.mp4
video_camera: null         # camera to record; null: the backend's first camera
record_lerobot: false      # also record every env step (observation, command sent) and export <out_dir>/lerobot (LeRobotDataset v3.0)
log_level: INFO

hydra:
  searchpath: [pkg://recast_rl.configs]   # the env configs: groups env / envs (recast_rl/envs/config_groups.py)
  help:                # `python recipes/so101_rollout.py --help`: the recipe's docstring, these options, its config groups
    app_name: so101_rollout
    template: ${recipe_help:so101_rollout}
  run:
    dir: .
  sweep:              # -m: only Hydra's record of the sweep (multirun.yaml) goes here; each job writes
    dir: multirun/${now:%Y-%m-%d}/${now:%H-%M-%S}   #   to its own out_dir (interpolate the swept keys)
    subdir: .
  output_subdir: null
  job:
    chdir: false
