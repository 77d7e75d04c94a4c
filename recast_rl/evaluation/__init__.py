"""Closed-loop evaluation: collector rollouts, success / NCS metrics, state studies, reports.

The entry points: :func:`make_eval_env` (the seeded env stack), :func:`evaluate_episodes` (one
:class:`EpisodeRecord` per episode) and :func:`run_suite` (every policy x condition x task). They are
imported on first use, so ``recast_rl.evaluation.metrics`` and the other light modules load without
the simulator.
"""

from __future__ import annotations

import importlib
from typing import Any

#: public name -> the module that defines it
_EXPORTS = {
    "CallTrace": "recast_rl.evaluation.rollout",
    "EpisodeRecord": "recast_rl.evaluation.metrics",
    "evaluate_episodes": "recast_rl.evaluation.rollout",
    "make_eval_env": "recast_rl.evaluation.rollout",
    "run_suite": "recast_rl.evaluation.suite",
}
__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    if name not in _EXPORTS:
        raise AttributeError(f"module 'recast_rl.evaluation' has no attribute {name!r}; it exports {__all__}")
    return getattr(importlib.import_module(_EXPORTS[name]), name)
