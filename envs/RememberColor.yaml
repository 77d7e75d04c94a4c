# A colour cue shown only during the first policy call picks the button (of 3) to press once.
task_id: RememberColor-v1
robot: panda
backend: physx_cpu
obs_mode: rgb+state
control_mode: pd_ee_delta_pos
chunk_size: 8                 # H; the env factory also passes it to the task (its success hold is 2 calls)
max_episode_steps: 96         # env steps: ~1.5x the scripted expert's longest episode (docs/tasks.md)
camera_size: [64, 64]
instructions:                # the task writes each episode's instruction itself (this is its text)
  - press the button of the colour shown at the start
task_kwargs:
  colors: [orange, blue, green]
