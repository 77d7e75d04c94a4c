# @package _global_
# The default budget of `make demo` (measured on 2 cores: docs/results.md, "The main job"). The memory arms are the
# critical path (their step is 3-4x a decision step with noised writes, two runs side by side). 2,500 memory steps reach
# the 60 % target on T1 and T2, and the job then takes more than 30 min; 1,500 fit in 30 min with recast at 42 % on T1.
budget_name: small
demos_per_task: 60
training_sets:
  memory:
    budgets:                  # by training recipe: optimiser steps x windows per step x T = frames each arm sees
      decision: {steps: 3500, windows: 32}    # matched_base, oracle: 3500 x 32 x 1 = 112k frames
      memory: {steps: 2500, windows: 8}       # recast, layer_local: 2500 x 8 x 16 = 320k positions (demo episodes
                                              #   hold 10-13 calls: ~225k frames; padding past the last one is not run)
      paper: {steps: 3500, windows: 8}        # recast_paper: 3500 x 8 x 4 = 112k frames
episodes: 50                  # evaluation episodes per policy, condition and task
conditions: [full, reset_each_call]   # reset_each_call: reset_arms only
state_studies: false
probe: false
videos: 1
