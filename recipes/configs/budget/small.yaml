# @package _global_
# The default budget of `make demo`: measured about 66 min on the 2-core dev machine (target 30; docs/results.md).
budget_name: small
demos_per_task: 60
training_sets:
  memory: {steps: 600}
  manipulation: {steps: 500}
episodes: 20                  # evaluation episodes per policy and task
conditions: [full]
state_studies: false
probe: false
videos: 1
