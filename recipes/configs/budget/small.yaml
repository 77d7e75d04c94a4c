# @package _global_
# The default budget of `make demo` (measured time: docs/results.md, "The main job").
budget_name: small
demos_per_task: 60
training_sets:
  memory:
    budgets:                  # by training recipe: optimiser steps x windows per step x T = frames each arm sees
      decision: {steps: 4000, windows: 32}    # matched_base, oracle: 4000 x 32 x 1 = 128k frames
      memory: {steps: 1500, windows: 8}       # recast, layer_local: 1500 x 8 x 16 = 192k positions (demo episodes hold 10-13 calls: the rest is padding)
      paper: {steps: 4000, windows: 8}        # recast_paper: 4000 x 8 x 4 = 128k frames
episodes: 50                  # evaluation episodes per policy, condition and task
conditions: [full, reset_each_call]   # reset_each_call: reset_arms only
state_studies: false
probe: false
videos: 1
