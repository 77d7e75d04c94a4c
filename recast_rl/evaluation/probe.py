"""A linear probe of task progress from the fast state: does W_t encode how far the episode got?

Features: each call's W_t (the state it read), flattened and standardised. Label: the task's
correct presses so far (``("eval", "progress")``, privileged, never an input of the policy).
Ridge regression in its dual form (calls << state size), rounded to the nearest count; episodes are
split into train and test so no episode is on both sides. Two references on the same split: the
majority count, and the same probe on the call index alone (one-hot), because progress grows with
time and a state that only counts its updates would already predict part of it.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import torch

from recast_rl.evaluation.rollout import CallTrace


@dataclass
class ProbeResult:
    calls_train: int
    calls_test: int
    accuracy_state: float
    """Test accuracy of the rounded W_t probe."""
    accuracy_call_index: float
    """Test accuracy of the same probe on the call index alone."""
    accuracy_majority: float
    """Test accuracy of always predicting the train split's most common count."""

    def to_dict(self) -> dict[str, float | int]:
        return asdict(self)


def ridge_predict(x_train: torch.Tensor, y_train: torch.Tensor, x_test: torch.Tensor, ridge: float) -> torch.Tensor:
    """Dual ridge with an intercept: x [N, F] float64 (standardised on train), y [N] -> predictions [M]."""
    mean, std = x_train.mean(0), x_train.std(0).clamp_min(1e-8)
    a, b = (x_train - mean) / std, (x_test - mean) / std
    y_mean = y_train.mean()
    kernel = a @ a.T  # [N, N]
    alpha = torch.linalg.solve(kernel + ridge * kernel.diagonal().mean().clamp_min(1e-12) * torch.eye(len(a),
                               dtype=a.dtype), y_train - y_mean)
    return b @ (a.T @ alpha) + y_mean


def progress_probe(trace: CallTrace, *, test_fraction: float = 0.3, ridge: float = 1e-2, seed: int = 0) -> ProbeResult:
    """Fit and score the probe on a trace from :func:`~recast_rl.evaluation.rollout.evaluate_episodes`."""
    if not 0 < test_fraction < 1:
        raise ValueError(f"test_fraction={test_fraction}: expected a float in (0, 1)")
    keep = [i for i, p in enumerate(trace.progress) if p >= 0]
    if not keep:
        raise ValueError("the trace has no calls with a task progress (memory tasks publish ('eval', 'progress'))")
    episodes = sorted({(trace.task[i], trace.episode[i]) for i in keep})
    if len(episodes) < 2:
        raise ValueError(f"the probe needs calls of at least 2 episodes to split; the trace has {len(episodes)}")
    order = torch.randperm(len(episodes), generator=torch.Generator().manual_seed(seed)).tolist()
    n_test = min(len(episodes) - 1, max(1, round(test_fraction * len(episodes))))
    test_eps = {episodes[i] for i in order[:n_test]}
    is_test = torch.tensor([(trace.task[i], trace.episode[i]) in test_eps for i in keep])
    x = torch.stack([trace.states[i] for i in keep]).double()  # [N, S]
    y = torch.tensor([trace.progress[i] for i in keep], dtype=torch.float64)  # [N]
    calls = torch.tensor([trace.call[i] for i in keep])
    x_call = torch.nn.functional.one_hot(calls, int(calls.max()) + 1).double()  # [N, max_call + 1]
    train, test = ~is_test, is_test

    def accuracy(pred: torch.Tensor) -> float:
        return float((pred.round() == y[test]).double().mean())

    majority = torch.mode(y[train]).values
    return ProbeResult(
        calls_train=int(train.sum()),
        calls_test=int(test.sum()),
        accuracy_state=accuracy(ridge_predict(x[train], y[train], x[test], ridge)),
        accuracy_call_index=accuracy(ridge_predict(x_call[train], y[train], x_call[test], ridge)),
        accuracy_majority=accuracy(majority.expand(int(test.sum()))),
    )
