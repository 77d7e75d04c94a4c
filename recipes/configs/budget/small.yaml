# @package _global_
# The default budget of `make demo` (measured on 2 cores: docs/results.md, "The main job"). The memory arms are the
# critical path (two runs side by side); Matched Base and the oracle train on the same memory recipe and budget
# (demo.yaml). The budgets were chosen on the T1-T3 training set (docs/experiments/main_job_budget.md).
budget_name: small
demos_per_task: 60            # per task, for a set that does not name its own
training_sets:
  held_out:
    demos_per_task: 540       # the distribution's 27 programs, ~20 demos each (180 left the oracle's failures as
                              #   timeouts: docs/experiments/held_out_instructions.md, "More demos per program")
    budgets:                  # by training recipe: optimiser steps x windows per step x T = frames each arm sees, at
      memory: {steps: 4500, windows: 8, lr: 2.0e-3}     #   Adam's lr (the budget's lr wins over train_overrides);
                                                        #   recast, layer_local, matched_base, oracle: 4500 x 8 x 16
                                                        #   = 576k positions (padding past an episode's last call
                                                        #   is not run); on 540 demos 3,000 left RecastVLA's
                                                        #   outcome to the seed (same section)
episodes: 50                  # evaluation episodes per policy, condition and task
conditions: [full, reset_each_call]   # reset_each_call: reset_arms only
state_studies: false
probe: false
videos: 1
