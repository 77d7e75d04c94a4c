# @package _global_
# The default budget of `make demo`: about 30 min on a 2-core CPU (docs/demo.md has the measured stage times).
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
