"""Settings for every test process.

Under pytest-xdist (``make test`` runs ``-n 2``), each worker keeps to one torch thread: two workers share
the 2-core machine, and torch's default of one thread per core would put four threads on two cores (a
``small`` training step took 4.3 s with two threads beside another process and 0.6 s with one). A
recipe a test starts as a subprocess sets its own threads from its config (``threads``).
"""

from __future__ import annotations

import os

import torch


def pytest_configure(config) -> None:
    if os.environ.get("PYTEST_XDIST_WORKER"):
        torch.set_num_threads(1)
