# @package _global_
# The default budget of `make demo` (measured on 2 cores: docs/results.md, "The main job"). The memory arms are the
# critical path (two runs side by side). At lr 2e-3 they reach in 1,500 steps what 2,500 reached at 1e-3 (recast
# 78/74/90 against 84/80/90 on T1-T3: docs/results.md, "Fewer steps at a larger learning rate"). Matched Base and the
# oracle train on the same memory recipe and budget (demo.yaml). recast_paper gets the memory arms' optimiser
# budget (steps, windows, lr), not their frames: at 3,500 x 8 at 1e-3 (112k frames) it reached 0/0/2 %, at 1,500 x 8
# at 2e-3 0/0/0 %, in 47 % of the CPU time (docs/results.md, "The paper arm at the memory arms' budget").
budget_name: small
demos_per_task: 60
training_sets:
  memory:
    budgets:                  # by training recipe
      # optimiser steps x windows per step x T = frames each arm sees, at Adam's lr (the budget's lr wins over
      # train_overrides)
      memory: {steps: 1500, windows: 8, lr: 2.0e-3}     # recast, layer_local, matched_base, oracle: 1500 x 8 x 16 =
                                                        #   192k positions (demo episodes hold 10-13 calls: ~135k
                                                        #   frames; padding past the last one is not run)
      paper: {steps: 1500, windows: 8, lr: 2.0e-3}      # recast_paper: 1500 x 8 x 4 = 48k frames
episodes: 50                  # evaluation episodes per policy, condition and task
conditions: [full, reset_each_call]   # reset_each_call: reset_arms only
state_studies: false
probe: false
videos: 1
