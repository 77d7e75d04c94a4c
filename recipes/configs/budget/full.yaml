# @package _global_
# `make demo-full`: larger budgets, the Full vs Reset diagnostic, the state studies and the progress probe.
budget_name: full
demos_per_task: 200
training_sets:
  memory: {steps: 4000}
  manipulation: {steps: 2000}
episodes: 50
conditions: [full, reset_each_call]
state_studies: true
probe: true
videos: 2
