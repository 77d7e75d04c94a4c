# scripts/memory_sweep.py: memory option sets x seeds on the synthetic recall task (docs/experiments/memory_flavour.md).
#   python scripts/memory_sweep.py -m set=paper,inner_norm seed=0,1,2 preset=small out=runs/sweep/small_T4
#   python scripts/memory_sweep.py -m                 # the grid of hydra.sweeper.params below
defaults:
  - _self_
  - override hydra/job_logging: stdout   # log to the terminal only

set: paper             # an option set of scripts/memory_sweep.py (OPTION_SETS)
seed: 0
preset: small          # the policy preset (widths)
window: 4              # T of the training windows
steps: 1500            # Adam steps
batch: 16              # windows per step
lr: 1.0e-3             # Adam lr
grad_clip: 1.0         # grad-norm clip; 0: off (train.py: 1.0)
schedule: constant     # outer lr: constant | cosine (train.py's warmup + cosine decay to 0.1 x lr)
eval_every: 100        # held-out evaluation every this many steps (and at the last)
retention: false       # also evaluate gaps 4/8/16 at the end
threads: 1             # torch threads per process
out: runs/sweep/memory_sweep   # the sweep's folder: one row per grid point in out/rows, the table in out/table.md

hydra:
  run:
    dir: ${out}/rows
  sweep:
    dir: ${out}
    subdir: rows       # every job's folder: its row is its only file
  output_subdir: null  # no .hydra/ per job: the row holds the job's settings
  sweeper:
    params:            # `-m` with no overrides: the default grid (a command line's set= / seed= replace these)
      set: paper,inner_norm
      seed: 0,1,2
  callbacks:
    table:
      _target_: __main__.PrintTable   # recast_rl.cli.rows.TableCallback, printing
      table: __main__.table
      rows: ${out}/rows
      out: ${out}/table.md
