# ManiSkill PickCubeSO100-v1: the SO-100 arm (joint controllers only; ManiSkill's units: radians).
task_id: PickCubeSO100-v1
robot: so100
backend: physx_cpu
obs_mode: rgb+state
control_mode: pd_joint_delta_pos
chunk_size: 8
max_episode_steps: 50        # env steps; ManiSkill's own limit for this task
camera_size: [64, 64]
instructions:
  - pick up the cube and move it to the goal
