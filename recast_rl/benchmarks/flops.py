"""FLOPs of a call as ``torch.utils.flop_counter`` counts them (matmuls, convolutions, attention), without its
module tracker.

``FlopCounterMode`` tracks which module each op runs in, and that tracker asserts on the generated-writes
step (the no-graph K-step generation calls the DiT's modules inside a step whose forward has a graph). The
project's benchmarks need only the total, so this mode applies the same per-op formulas
(``flop_counter.flop_registry``) and the same decomposition of ops it has no formula for, and keeps no
module hierarchy. On calls the tracker handles, both give the same total (``benchmarks/train_step.py``'s
noised rows, checked when this was written).
"""

from __future__ import annotations

from collections.abc import Callable

import torch
from torch.utils._python_dispatch import TorchDispatchMode
from torch.utils.flop_counter import flop_registry


class _TotalFlops(TorchDispatchMode):
    def __init__(self) -> None:
        super().__init__()
        self.total = 0

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        kwargs = kwargs or {}
        packet = func._overloadpacket
        if packet not in flop_registry and func is not torch.ops.prim.device.default:
            with self:
                out = func.decompose(*args, **kwargs)
            if out is not NotImplemented:
                return out
        out = func(*args, **kwargs)
        if packet in flop_registry:
            self.total += flop_registry[packet](*args, **kwargs, out_val=out)
        return out


def count_flops(call: Callable[..., object], *args: object) -> int:
    """Total FLOPs of ``call(*args)`` (forward and, if it runs one, backward)."""
    with _TotalFlops() as mode:
        call(*args)
    return mode.total
