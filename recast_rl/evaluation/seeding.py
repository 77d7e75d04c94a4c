"""Common random numbers for evaluation: every policy and condition compared meets the same scenes
and the same generation noise, so a difference in outcome comes from the policy alone.

* :class:`EpisodeSeeds` (an env transform, one per simulator process) reseeds the base env before
  every reset from a fixed schedule ``first, first + stride, first + 2 stride, ...`` and publishes
  the seed of the running episode as ``episode_seed`` int64 ``[*B, 1]``. Worker ``w`` of ``n`` gets
  ``first = base + w`` and ``stride = n``, so the first ``episodes`` seeds are ``base .. base +
  episodes - 1`` whatever the worker count (when ``n`` divides ``episodes``; otherwise the worker
  quotas of :func:`worker_quotas` still pick exactly that set).
* :class:`EpisodeNoise` (a policy-side module) writes ``flow_noise`` ``[*B, H, d_a]`` as a pure
  function of ``(noise_seed, episode_seed, call index)``; :class:`~recast_rl.policy.RecastPolicy`
  integrates from it instead of drawing its own. The call index is ``step_count // H`` (a chunk
  always runs H steps unless the episode ends).
"""

from __future__ import annotations

import numpy as np
import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.data import Composite, Unbounded
from torchrl.envs.transforms import Transform

from recast_rl import keys


def worker_quotas(episodes: int, num_workers: int) -> list[int]:
    """Episodes counted per worker: worker ``w`` runs seeds ``base + w + n j`` for ``j < quota[w]``,
    which together are exactly ``base .. base + episodes - 1``."""
    if episodes < 1 or num_workers < 1:
        raise ValueError(f"episodes={episodes}, num_workers={num_workers}: expected both >= 1")
    return [episodes // num_workers + (w < episodes % num_workers) for w in range(num_workers)]


class EpisodeSeeds(Transform):
    """Reseed the base env before each reset from ``first + stride * k`` (k = resets so far) and
    publish that seed as ``episode_seed`` [*B, 1] on reset and on every step.

    For a single-env process (the CPU simulator). The base env must implement ``set_seed`` so that
    the next reset draws its scene from that seed (ManiSkillEnv and SO101Env do).
    """

    def __init__(self, first: int, stride: int = 1) -> None:
        if not isinstance(first, int) or first < 0:
            raise ValueError(f"first={first!r}: expected an int >= 0")
        if not isinstance(stride, int) or stride < 1:
            raise ValueError(f"stride={stride!r}: expected an int >= 1")
        super().__init__(in_keys=[], out_keys=[keys.EPISODE_SEED])
        self.first = first
        self.stride = stride
        self.resets = 0
        self.current: int | None = None

    def _reset_env_preprocess(self, tensordict: TensorDictBase | None) -> TensorDictBase | None:
        self.current = self.first + self.stride * self.resets
        self.resets += 1
        self.parent.base_env.set_seed(self.current)
        return tensordict

    def _seed_entry(self, like: TensorDictBase) -> torch.Tensor:
        if self.current is None:
            raise RuntimeError("EpisodeSeeds: step before the first reset")
        return torch.full((*like.batch_size, 1), self.current, dtype=torch.int64, device=like.device)

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        tensordict_reset.set(keys.EPISODE_SEED, self._seed_entry(tensordict_reset))
        return tensordict_reset

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        next_tensordict.set(keys.EPISODE_SEED, self._seed_entry(next_tensordict))
        return next_tensordict

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        observation_spec[keys.EPISODE_SEED] = Unbounded(
            shape=(*observation_spec.shape, 1), dtype=torch.int64, device=observation_spec.device
        )
        return observation_spec


def call_noise_seed(noise_seed: int, episode_seed: int, call: int) -> int:
    """The generator seed of one policy call's noise (SeedSequence: no collisions in practice)."""
    return int(np.random.SeedSequence([noise_seed, episode_seed, call]).generate_state(1, np.uint64)[0]) >> 1


class EpisodeNoise(TensorDictModuleBase):
    """Write ``flow_noise`` [*B, H, d_a] ~ N(0, 1), a function of ``(noise_seed, episode_seed, call)``.

    Put it before the policy (``TensorDictSequential(EpisodeNoise(...), policy)``); the env must carry
    ``episode_seed`` (:class:`EpisodeSeeds`) and ``step_count`` (ChunkStepCounter, or ChunkedManiSkillEnv).
    """

    def __init__(self, noise_seed: int, chunk_size: int, action_dim: int) -> None:
        super().__init__()
        self.noise_seed = int(noise_seed)
        self.chunk_size = int(chunk_size)
        self.action_dim = int(action_dim)
        self.in_keys = [keys.EPISODE_SEED, keys.STEP_COUNT]
        self.out_keys = [keys.FLOW_NOISE]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        for key in self.in_keys:
            if key not in tensordict.keys(True):
                raise KeyError(f"EpisodeNoise needs {key!r} in the tensordict: build the env with "
                               "recast_rl.evaluation.make_eval_env (EpisodeSeeds, and ChunkStepCounter or "
                               "ChunkedManiSkillEnv for step_count)")
        batch_shape = tensordict.batch_size
        seeds = tensordict.get(keys.EPISODE_SEED).reshape(-1).tolist()  # [B]
        calls = (tensordict.get(keys.STEP_COUNT).reshape(-1) // self.chunk_size).tolist()  # [B]
        noise = torch.empty(len(seeds), self.chunk_size, self.action_dim)  # [B, H, d_a]
        for b, (episode_seed, call) in enumerate(zip(seeds, calls, strict=True)):
            generator = torch.Generator().manual_seed(call_noise_seed(self.noise_seed, int(episode_seed), int(call)))
            noise[b] = torch.randn(self.chunk_size, self.action_dim, generator=generator)
        tensordict.set(keys.FLOW_NOISE, noise.reshape(*batch_shape, self.chunk_size, self.action_dim))
        return tensordict
