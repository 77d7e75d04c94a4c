"""Torch thread counts, set explicitly by every recipe (config field ``threads``) and evaluation worker.

On a small CPU machine torch's default (one intra-op thread per core) makes two processes fight for
the same cores: a ``small`` training step took 4.3 s with 2 threads next to one other process and
0.6 s with 1 thread (docs/results.md). Recipes therefore take ``threads`` from their config (default
1; null keeps torch's default) and simulator workers run with one thread each.
"""

from __future__ import annotations

import logging

import torch

logger = logging.getLogger(__name__)


def set_threads(threads: int | None, field: str = "threads") -> None:
    """``torch.set_num_threads(threads)``; ``None`` keeps torch's default. Refuses anything but an int >= 1."""
    if threads is None:
        return
    if not (isinstance(threads, int) and not isinstance(threads, bool) and threads >= 1):
        raise ValueError(f"{field}={threads!r} is invalid: expected an int >= 1 or null (torch's default)")
    torch.set_num_threads(threads)
    logger.debug("torch intra-op threads: %d", threads)
