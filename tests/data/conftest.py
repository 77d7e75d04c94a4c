"""Synthetic episodes and stores for the demo-store tests."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict

from recast_rl import keys
from recast_rl.data import DemoStore

CAMERA = keys.camera_key("base")
SCHEMA = {
    CAMERA: ((3, 4, 4), torch.uint8),
    keys.PROPRIO: ((3,), torch.float32),
    keys.TASK_STATE: ((2,), torch.float32),
    keys.ACTION: ((2,), torch.float32),
}


def _make_episode(length: int, tag: float = 0.0) -> TensorDict:
    """An episode [T] whose action[t] = (tag + t, -(tag + t)) and proprio[t, 0] = tag + t."""
    t = torch.arange(length, dtype=torch.float32) + tag  # [T]
    return TensorDict(
        {
            CAMERA: (torch.arange(length) % 256).to(torch.uint8).view(-1, 1, 1, 1).expand(-1, 3, 4, 4).clone(),
            keys.PROPRIO: torch.stack([t, t * 2, torch.ones_like(t)], -1),
            keys.TASK_STATE: torch.stack([t, -t], -1),
            keys.ACTION: torch.stack([t, -t], -1),
        },
        batch_size=[length],
    )


@pytest.fixture
def store_path(tmp_path):
    return tmp_path / "store"


@pytest.fixture
def filled_store(store_path):
    """A two-task store, H=4, episodes of lengths 5, 12, 3, 30 (tasks B, A, B, A)."""
    store = DemoStore.create(store_path, 4, SCHEMA, capacity=8)
    for e, length in enumerate(LENGTHS):
        store.add_episode(
            _make_episode(length, tag=100.0 * e),
            task="A" if e % 2 else "B",
            instruction=f"instruction {e % 2}",
            seed=10 + e,
            durable=False,  # fsync is exercised by the tests that build their own stores
            success=e != 2,
        )
    yield store
    store.close()


LENGTHS = (5, 12, 3, 30)


@pytest.fixture
def make_episode():
    """``make_episode(T, tag)``: a synthetic episode [T] with action[t] = (tag + t, -(tag + t))."""
    return _make_episode


@pytest.fixture
def schema():
    return dict(SCHEMA)
