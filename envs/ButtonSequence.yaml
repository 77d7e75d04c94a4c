# Training distribution: programs of 1-4 presses over orange/blue (T1-T3 held out for evaluation).
task_id: ButtonSequence-v1
robot: panda
backend: physx_cpu
obs_mode: rgb+state
control_mode: pd_ee_delta_pos
chunk_size: 8                 # H; the env factory also passes it to the task (its success hold is 2 calls)
max_episode_steps: 192        # env steps: ~1.5x the scripted expert's longest episode (docs/tasks.md)
camera_size: [64, 64]
instructions:                # the task writes each episode's instruction itself (this is its text)
  - press orange once, then blue twice
task_kwargs:
  program_distribution:      # length uniform in 1-4, each press uniform; the paper programs held out
    lengths: [1, 2, 3, 4]
    exclude: [T1, T2, T3]
