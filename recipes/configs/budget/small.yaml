# @package _global_
# The default budget of `make demo`, sized for ~30 min on 2 cores (measured: docs/results.md, "The main job");
# the memory arms are the critical path (their step is ~10x a decision step).
budget_name: small
demos_per_task: 60
training_sets:
  memory:
    budgets:                  # by training recipe: optimiser steps x windows per step x T = frames each arm sees
      decision: {steps: 3000, windows: 32}    # matched_base, oracle: 3000 x 32 x 1 = 96k frames
      memory: {steps: 1000, windows: 8}       # recast, layer_local: 1000 x 8 x 16 = 128k positions (demo episodes
                                              #   hold 10-13 calls: ~90k frames; padding past the last one is not run)
      paper: {steps: 3000, windows: 8}        # recast_paper: 3000 x 8 x 4 = 96k frames
episodes: 50                  # evaluation episodes per policy, condition and task
conditions: [full, reset_each_call]   # reset_each_call: reset_arms only
state_studies: false
probe: false
videos: 1
