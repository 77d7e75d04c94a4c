"""Every RNG a training step reads, captured and restored for an exact resume."""

from __future__ import annotations

import random
from collections.abc import Mapping

import numpy as np
import torch


def capture_rng(generators: Mapping[str, torch.Generator]) -> dict[str, torch.Tensor]:
    """States of the given generators plus torch's global CPU/CUDA RNGs, Python's and NumPy's."""
    state = {f"gen.{name}": g.get_state() for name, g in generators.items()}
    state["torch"] = torch.get_rng_state()
    if torch.cuda.is_available() and torch.cuda.is_initialized():
        state["cuda"] = torch.cuda.get_rng_state()
    py_version, py_internal, py_gauss = random.getstate()
    state["python"] = torch.tensor(py_internal, dtype=torch.int64)
    state["python_meta"] = torch.tensor([py_version, -1 if py_gauss is None else 1], dtype=torch.int64)
    state["python_gauss"] = torch.tensor([0.0 if py_gauss is None else py_gauss], dtype=torch.float64)
    _, np_keys, np_pos, np_has_gauss, np_gauss = np.random.get_state()
    state["numpy"] = torch.from_numpy(np_keys.astype(np.int64))
    state["numpy_meta"] = torch.tensor([np_pos, np_has_gauss], dtype=torch.int64)
    state["numpy_gauss"] = torch.tensor([np_gauss], dtype=torch.float64)
    return state


def restore_rng(state: Mapping[str, torch.Tensor], generators: Mapping[str, torch.Generator]) -> None:
    """Inverse of :func:`capture_rng`; every named generator must be in ``state``."""
    missing = [name for name in generators if f"gen.{name}" not in state]
    if missing:
        raise KeyError(f"RNG state lacks generators {missing}; it holds {sorted(state)}")
    for name, g in generators.items():
        g.set_state(state[f"gen.{name}"])
    torch.set_rng_state(state["torch"])
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state(state["cuda"])
    version, has_gauss = state["python_meta"].tolist()
    gauss = float(state["python_gauss"][0]) if has_gauss == 1 else None
    random.setstate((version, tuple(state["python"].tolist()), gauss))
    pos, np_has_gauss = state["numpy_meta"].tolist()
    np.random.set_state(("MT19937", state["numpy"].numpy().astype(np.uint32), pos, np_has_gauss,
                         float(state["numpy_gauss"][0])))
