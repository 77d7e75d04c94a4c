# @package _global_
# `make demo-full`: larger budgets, the paper-recipe arm, a second training set on T1-T3 themselves with
# ButtonCount (programs seen in training), the PushCube gate (its own training set: one checkpoint per arm), the
# state studies and the progress probe. Hours on a 2-core CPU.
budget_name: full
demos_per_task: 200
training_sets:
  held_out:
    demos_per_task: 540                      # 540 demos x 6,000 steps at lr 2e-3: RecastVLA 90 / 88 / 92 % on
    budgets:                                 #   held-out T1-T3 (seed 0, the recast arm alone:
      memory: {steps: 6000, windows: 8, lr: 2.0e-3}   # docs/experiments/held_out_instructions.md, "More demos per program")
      paper: {steps: 12000, windows: 8, lr: 1.0e-3}
  memory:                                    # seen programs: trained and evaluated on T1-T3 and ButtonCount
    tasks: {ButtonSequence-T1: sequence, ButtonSequence-T2: sequence, ButtonSequence-T3: sequence, ButtonCount: count}
    privileged_arms: true
    budgets:
      memory: {steps: 4500, windows: 8, lr: 1.0e-3}
      paper: {steps: 12000, windows: 8, lr: 1.0e-3}
  manipulation:                              # PushCube, the gate that the pipeline learns (Matched Base >= 70%)
    tasks: {PushCube: manipulation}
    budgets:
      memory: {steps: 2000, windows: 8, lr: 1.0e-3}
      paper: {steps: 6000, windows: 8, lr: 1.0e-3}
arms:
  recast_paper: {memory: shared, recipe: paper, memory_flavour: paper,   # the paper's equations and recipe
                 recipe_overrides: {next_press_weight: 0.5}}
env_overrides:                # task_state zero-padded to one width: the button tasks' 18 values in columns 0-17,
  pad_to: {task_state: 36}    #   PushCube's 17 (poses) in 18-34, so no column mixes meanings (docs/data.md)
task_overrides:
  PushCube: {pad_offset: {task_state: 18}}
episodes: 100
conditions: [full, reset_each_call]
state_studies: true
probe: true
videos: 2
