# ManiSkill StackCube-v1 with the Panda arm: put the red cube on the green one.
task_id: StackCube-v1
robot: panda
backend: physx_cpu
obs_mode: rgb+state
control_mode: pd_ee_delta_pos
chunk_size: 8
max_episode_steps: 50        # env steps; ManiSkill's own limit for this task
camera_size: [64, 64]
instructions:
  - stack the red cube on the green cube
  - put the red cube on top of the green one
