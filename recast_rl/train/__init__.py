"""Training pieces the recipe ``recipes/train.py`` composes (docs/training.md).

- :mod:`~recast_rl.train.setup`: policy sized from a demo store, tasks, normalisation, fingerprint,
  window buffers, freezing parameters the loss never reaches.
- :mod:`~recast_rl.train.optim`: AdamW, warmup + cosine schedule, EMA (with a decay warmup).
- :mod:`~recast_rl.train.rng`: every RNG state a resumed run must restore.
- :mod:`~recast_rl.train.distributed`: torchrun / DistributedDataParallel helpers.
- :mod:`~recast_rl.train.curves`: loss history and its PNG.
- :mod:`~recast_rl.train.closed_loop`: success rate of a policy rolled out in an env.
- :mod:`~recast_rl.train.run_dir`: a run's directory, step checkpoints and the ``last``/``best`` pointers.
"""
