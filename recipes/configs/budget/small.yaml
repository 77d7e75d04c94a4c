# @package _global_
# The default budget of `make demo` (measured time: docs/results.md, "The main job").
budget_name: small
demos_per_task: 60
training_sets:
  memory: {steps: 1000}
episodes: 50                  # evaluation episodes per policy, condition and task
conditions: [full, reset_each_call]   # reset_each_call: reset_arms only
state_studies: false
probe: false
videos: 1
