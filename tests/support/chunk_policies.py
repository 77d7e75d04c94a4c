"""Env-test helpers: a stand-in stateful chunk policy (the LSTMModule pattern, without a network), a
success forced at a chosen env step, and a render counter."""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.data import Unbounded
from torchrl.envs import TensorDictPrimer

from recast_rl import keys

CALLS = "calls"  # int64 [*B, 1]: policy calls since the episode began (the stand-in fast state)


class CountingChunkPolicy(TensorDictModuleBase):
    """Emits a constant chunk ``[*B, H, d_a]`` and advances a counter state once per call.

    The counter is reset where ``is_init`` is True (``torch.where``), read from ``calls`` and
    written to ``("next", calls)``, exactly like a recurrent policy's state.
    """

    def __init__(self, chunk_size: int, action_dim: int, value: float = 0.0) -> None:
        super().__init__()
        self.in_keys = [keys.IS_INIT, CALLS]
        self.out_keys = [keys.ACTION, ("next", CALLS)]
        self.chunk_size, self.action_dim, self.value = chunk_size, action_dim, value

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        calls = td.get(CALLS)  # [*B, 1]
        calls = torch.where(td.get(keys.IS_INIT), torch.zeros_like(calls), calls)
        td.set(keys.ACTION, torch.full((*td.shape, self.chunk_size, self.action_dim), self.value))
        td.set(("next", CALLS), calls + 1)
        return td

    def make_tensordict_primer(self) -> TensorDictPrimer:
        return TensorDictPrimer({CALLS: Unbounded(shape=(1,), dtype=torch.int64)}, expand_specs=True)


def succeed_from_step(monkeypatch, sim, step: int) -> None:
    """Make the ManiSkill env ``sim`` report success from its env step ``step`` on (its own ``evaluate`` otherwise)."""
    original = sim.evaluate

    def evaluate():
        info = original()
        info["success"] = sim.elapsed_steps >= step
        return info

    monkeypatch.setattr(sim, "evaluate", evaluate)


def count_renders(renderer):
    """Count the calls of ``renderer._render`` (a ManiSkillEnv or an SO-101 sim backend), passing each on.
    Returns ``(calls, restore)``: a list that grows by one per render, and a function undoing the patch."""
    calls = []
    original = renderer._render

    def counted():
        calls.append(1)
        return original()

    renderer._render = counted
    return calls, lambda: setattr(renderer, "_render", original)
