"""Progress is invisible: a classifier on single observations at the expert's decision frames does no
better than chance. A positive control (the same frames plus the step count) shows the probe can learn."""

from __future__ import annotations

import gymnasium as gym
import pytest
import torch

import recast_rl.envs.tasks  # noqa: F401
from recast_rl.envs.experts import ButtonExpert

FAST_EPISODES, SLOW_EPISODES = 10, 200  # the fast variant runs T1 only
FAST_MARGIN, SLOW_MARGIN = 0.2, 0.06  # allowed accuracy above chance (about 2.5 standard errors)
MAX_STEPS = 300
PROBE_STEPS = 600


def decision_frames(env_id: str, episodes: int, label: str, **kwargs) -> tuple[torch.Tensor, ...]:
    """Observations ``[F, D]``, labels ``[F]``, step counts ``[F]`` and episode ids ``[F]`` at decision frames."""
    env = gym.make(env_id, obs_mode="state", **kwargs)
    base, expert = env.unwrapped, ButtonExpert()
    obs_l, lab_l, step_l, ep_l = [], [], [], []
    for ep in range(episodes):
        obs, _ = env.reset(seed=ep)
        expert.reset(env, seed=ep)
        for t in range(MAX_STEPS):
            action = expert.act(env)
            if expert.decision_frame[0]:
                obs_l.append(obs[0])
                lab_l.append((base.progress[0] if label == "progress" else base.program[0, 0]).clone())
                step_l.append(t)
                ep_l.append(ep)
            obs, _, term, trunc, info = env.step(action)
            if term.any() or trunc.any():
                break
        assert info["success"].item(), f"expert failed on seed {ep}"
    env.close()
    return torch.stack(obs_l), torch.stack(lab_l).long(), torch.tensor(step_l), torch.tensor(ep_l)


def probe_accuracy(x: torch.Tensor, y: torch.Tensor, episode: torch.Tensor) -> tuple[float, float]:
    """Test accuracy of an L2 logistic regression (trained on even episodes, tested on odd), and chance:
    the accuracy of the best constant guess on the test frames."""
    train, test = episode % 2 == 0, episode % 2 == 1
    mean, std = x[train].mean(0), x[train].std(0).clamp(min=1e-6)
    z = (x - mean) / std  # [F, D]
    classes = int(y.max()) + 1
    torch.manual_seed(0)
    w = torch.zeros(z.shape[1], classes, requires_grad=True)
    b = torch.zeros(classes, requires_grad=True)
    opt = torch.optim.Adam([w, b], lr=0.1)
    for _ in range(PROBE_STEPS):
        opt.zero_grad()
        loss = torch.nn.functional.cross_entropy(z[train] @ w + b, y[train]) + 1e-3 * (w**2).sum()
        loss.backward()
        opt.step()
    with torch.no_grad():
        acc = ((z[test] @ w + b).argmax(-1) == y[test]).float().mean().item()
    chance = torch.bincount(y[test], minlength=classes).max().item() / int(test.sum())  # best constant guess
    return acc, chance


CASES = [
    ("ButtonSequence-v1", "progress", {"sequence": "T1"}),
    ("ButtonCount-v1", "progress", {"color": "blue", "count": 3}),
    ("RememberColor-v1", "cue", {}),
]


def _check(env_id: str, label: str, kwargs: dict, episodes: int, margin: float) -> None:
    x, y, steps, episode = decision_frames(env_id, episodes, label, **kwargs)
    acc, chance = probe_accuracy(x, y, episode)
    assert acc <= chance + margin, f"{env_id}: progress probe accuracy {acc:.3f} vs chance {chance:.3f}"
    # positive control: with the step count (a leak the whitelist forbids) the probe does learn progress
    if label == "progress":
        leaky_acc, _ = probe_accuracy(steps[:, None].float(), y, episode)
        assert leaky_acc >= chance + 2 * margin, f"{env_id}: probe failed to use a leak ({leaky_acc:.3f})"


def test_progress_not_predictable_fast():
    env_id, label, kwargs = CASES[0]
    _check(env_id, label, kwargs, FAST_EPISODES, FAST_MARGIN)


@pytest.mark.slow
@pytest.mark.parametrize(("env_id", "label", "kwargs"), CASES)
def test_progress_not_predictable_200_episodes(env_id, label, kwargs):
    _check(env_id, label, kwargs, SLOW_EPISODES, SLOW_MARGIN)
