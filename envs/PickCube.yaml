# ManiSkill PickCube-v1 with the Panda arm: grasp the cube and lift it to the goal position.
task_id: PickCube-v1
robot: panda
backend: physx_cpu
obs_mode: rgb+state
control_mode: pd_ee_delta_pos
chunk_size: 8
max_episode_steps: 50        # env steps; ManiSkill's own limit for this task
camera_size: [64, 64]
instructions:
  - pick up the cube and move it to the goal
  - lift the red cube to the target
