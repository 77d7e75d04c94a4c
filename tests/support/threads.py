"""One torch thread for tests of tiny models on the shared 2-core machine (import the fixture to use it)."""

from __future__ import annotations

import pytest
import torch


@pytest.fixture(autouse=True)
def one_torch_thread():
    """Torch's intra-op threads only add contention for these tiny models."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)
