# benchmarks/recall.py: the hard recall task, one job per seed (docs/objectives.md).
#   python benchmarks/recall.py -m seed=0,1,2 preset=tiny flavour=fast
#   python benchmarks/recall.py memory=none seed=0 out=runs/recall/base   # Matched Base, the control (stays >= 1)
defaults:
  - _self_
  - override hydra/job_logging: stdout   # log to the terminal only

seed: 0
preset: tiny           # the policy preset (widths)
flavour: fast          # the memory flavour (config.MEMORY_FLAVOURS)
memory: shared         # the memory kind (none: Matched Base)
steps: 1500            # Adam steps per seed
out: runs/recall       # the sweep's folder: one row per grid point in out/rows, the table in out/table.md

hydra:
  run:
    dir: ${out}/rows
  sweep:
    dir: ${out}
    subdir: rows       # every job's folder: its row is its only file
  output_subdir: null  # no .hydra/ per job: the row holds the job's settings
  sweeper:
    params:            # `-m` with no overrides: seeds 0, 1, 2 (a command line's seed= replaces them)
      seed: 0,1,2
  callbacks:
    table:
      _target_: __main__.PrintTable   # recast_rl.cli.rows.TableCallback, printing
      table: __main__.table
      rows: ${out}/rows
      out: ${out}/table.md
