"""Training: :func:`run_training` runs one training run from its config (``recipes/train.py`` is its
command line; docs/training.md).

- :mod:`~recast_rl.train.run`: :func:`run_training`, the steps from config to a trained run.
- :mod:`~recast_rl.train.checks`: the config's refusals, its tasks and closed-loop eval envs.
- :mod:`~recast_rl.train.spec`: ``RecipeSpec``, the recipe's window and loss settings resolved once.
- :mod:`~recast_rl.train.validator`: the EMA policy's held-out loss on fixed windows and noise.
- :mod:`~recast_rl.train.resume`: what a resumed run may change, and the state it reads back.
- :mod:`~recast_rl.train.loop`: the loop (optimise, log, validate / evaluate, checkpoint).
- :mod:`~recast_rl.train.schedules`: the window curriculum and the inner-lr warmup.
- :mod:`~recast_rl.train.setup`: policy sized from a demo store, tasks, normalisation, fingerprint,
  window buffers, freezing parameters the loss never reaches.
- :mod:`~recast_rl.train.optim`: AdamW, warmup + cosine schedule, EMA (with a decay warmup).
- :mod:`~recast_rl.train.rng`: every RNG state a resumed run must restore.
- :mod:`~recast_rl.train.distributed`: torchrun / DistributedDataParallel helpers.
- :mod:`~recast_rl.train.curves`: loss history and its PNG.
- :mod:`~recast_rl.train.closed_loop`: success rate of a policy rolled out in an env.
- :mod:`~recast_rl.train.run_dir`: a run's directory, step checkpoints and the ``last``/``best`` pointers.
"""

from __future__ import annotations

from typing import Any

__all__ = ["run_training"]


def __getattr__(name: str) -> Any:
    """``run_training`` imported on first use: the pieces above (``setup``, ``optim``) need no env stack."""
    if name == "run_training":
        from recast_rl.train.run import run_training

        return run_training
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
