# ManiSkill PushCube-v1 with the Panda arm: push the cube onto the goal region.
task_id: PushCube-v1
robot: panda
backend: physx_cpu
obs_mode: rgb+state
control_mode: pd_ee_delta_pos
chunk_size: 8
max_episode_steps: 50        # env steps; ManiSkill's own limit for this task
camera_size: [64, 64]
instructions:
  - push the cube to the goal
  - push the cube onto the target
