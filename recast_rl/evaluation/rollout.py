"""Evaluate a policy on one env config through a TorchRL ``Collector``: fixed episode seeds, common
generation noise, the fast state carried by the policy's primer, one :class:`EpisodeRecord` each.

Env stack (``make_eval_env``: :func:`~recast_rl.envs.factory.make_env` with a worker hook)::

    [ParallelEnv over n workers:]  ManiSkillEnv | SO101Env
                                   + ChunkStepCounter + ChunkedActions (MultiAction, H per call)
                                   [chunk_execution "env": ChunkedManiSkillEnv in place of the three]
                                   + EpisodeSeeds(base + w, stride n)         # per worker w
    + InitTracker + policy primer                                              # in this process

The actor is ``EpisodeNoise -> StateConditionPolicy(policy)``. The collector runs until every
worker has finished its quota of episodes (:func:`~recast_rl.evaluation.seeding.worker_quotas`), so
the evaluated seeds are exactly ``seed .. seed + episodes - 1`` for any worker count; episodes a
worker starts past its quota are discarded.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from dataclasses import dataclass, field, fields

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictSequential
from torchrl.collectors import Collector
from torchrl.envs import TransformedEnv

from recast_rl import keys
from recast_rl.envs.config import EnvConfig
from recast_rl.envs.factory import make_env
from recast_rl.envs.maniskill import CLIPPED_KEY
from recast_rl.evaluation.conditions import FULL, StateConditionPolicy
from recast_rl.evaluation.metrics import EpisodeRecord, failure_kind
from recast_rl.evaluation.seeding import EpisodeNoise, EpisodeSeeds, worker_quotas
from recast_rl.policy import RecastPolicy

logger = logging.getLogger(__name__)

# Policy calls per worker in one collector batch. The calls a worker runs past its last counted episode are
# thrown away (at most CALLS_PER_BATCH - 1 per shard; a batch of a whole episode's calls, 20 on the button
# tasks, wasted about half an episode per shard, and most of the single-episode video shards' time).
CALLS_PER_BATCH = 4


class EpisodeSeedsPerWorker:
    """``make_env``'s worker transforms of an evaluation: worker ``w`` of ``n`` resets from seeds
    ``first + w, first + w + n, ...`` (:class:`EpisodeSeeds`); picklable, for ParallelEnv workers."""

    def __init__(self, first: int) -> None:
        self.first = first

    def __call__(self, worker: int, num_workers: int) -> list[EpisodeSeeds]:
        return [EpisodeSeeds(self.first + worker, num_workers)]


def make_eval_env(cfg: EnvConfig, policy: RecastPolicy, *, seed: int, num_workers: int = 0) -> TransformedEnv:
    """The evaluation env stack (module doc): :func:`~recast_rl.envs.factory.make_env` with per-worker
    episode seeds; ``num_workers = 0`` one env here, ``n > 0`` n simulator processes (batch ``[n]``)."""
    return make_env(cfg, policy, num_workers=num_workers, worker_transforms=EpisodeSeedsPerWorker(seed))


@dataclass
class CallTrace:
    """Per-call data kept for the probe and the drift plot (only when asked for)."""

    states: list[torch.Tensor] = field(default_factory=list)  # flattened W_t read by each call [S]
    progress: list[int] = field(default_factory=list)  # ("eval", "progress") before each call (-1: none)
    call: list[int] = field(default_factory=list)  # call index within its episode
    episode: list[int] = field(default_factory=list)  # the call's episode seed
    task: list[str] = field(default_factory=list)

    def extend(self, other: CallTrace) -> None:
        """Append ``other``'s calls after this trace's (shards merged in seed order)."""
        for f in fields(self):
            getattr(self, f.name).extend(getattr(other, f.name))


def flat_state(state: TensorDictBase) -> torch.Tensor:
    """A fast state [*B] -> [*B, S] (fields in key order)."""
    return torch.cat([state.get(k).flatten(len(state.batch_size)) for k in sorted(state.keys())], dim=-1)


def _flat_init_state(policy: RecastPolicy) -> torch.Tensor:
    """W_0 flattened like :func:`flat_state` [S]."""
    return flat_state(TensorDict({k: v.detach() for k, v in policy.memory.init_state.items()}, batch_size=[]))


@torch.no_grad()
def evaluate_episodes(
    policy: RecastPolicy,
    cfg: EnvConfig,
    *,
    task: str,
    policy_label: str,
    episodes: int,
    seed: int = 0,
    noise_seed: int = 0,
    num_workers: int = 0,
    condition: str = FULL,
    imported_state: TensorDict | None = None,
    train_seed: int | None = None,
    checkpoint: str | None = None,
    trace: CallTrace | None = None,
    frames: dict[int, torch.Tensor] | None = None,
    final_states: dict[int, TensorDict] | None = None,
    on_episode: Callable[[EpisodeRecord], None] | None = None,
) -> list[EpisodeRecord]:
    """Run ``episodes`` episodes (seeds ``seed .. seed + episodes - 1``) and return their records in seed order.

    Args:
        policy: the policy (moved to CPU and eval mode in place; its parameters are not changed).
        cfg: the env config; ``task`` names it in the records.
        num_workers: simulator processes (0: one env in this process).
        condition / imported_state: the state condition (:mod:`recast_rl.evaluation.conditions`).
        trace: when given, each counted call's W_t (flattened) and task progress are appended to it.
        frames: when given (and the env has a camera), ``frames[episode_seed]`` receives each counted
            episode's frames, uint8 [calls + 1, 3, H, W] (the first camera; one frame per policy call).
        final_states: when given, ``final_states[episode_seed]`` receives each counted episode's last
            ``("next", "fast_state")`` (W after its last call; the source state of the state studies).
        on_episode: called with each counted record as it finishes (progress bars).
    """
    if not isinstance(episodes, int) or episodes < 1:
        raise ValueError(f"episodes={episodes!r}: expected an int >= 1")
    policy = policy.cpu().eval()
    if (trace is not None or final_states is not None) and not policy.state_keys:
        raise ValueError("trace / final_states need a policy with a fast state; this one has "
                         f"memory_kind={policy.config.memory_kind!r}")
    if frames is not None and cfg.obs_mode == "state":
        raise ValueError("frames were asked for but obs_mode='state' has no camera: use 'rgb' or 'rgb+state'")
    workers = max(num_workers, 1)
    quotas = worker_quotas(episodes, workers)
    if num_workers > episodes:
        raise ValueError(f"num_workers={num_workers} > episodes={episodes}: some workers would count no episode")
    actor = TensorDictSequential(
        EpisodeNoise(noise_seed, policy.config.expert.chunk_size, policy.config.expert.action_dim),
        StateConditionPolicy(policy, condition, imported_state),
    )
    env = make_eval_env(cfg, policy, seed=seed, num_workers=num_workers)
    calls_per_batch = min(math.ceil(cfg.max_episode_steps / cfg.chunk_size), CALLS_PER_BATCH)
    collector = Collector(env, actor, frames_per_batch=workers * calls_per_batch, total_frames=-1)
    records: list[EpisodeRecord] = []
    open_calls: list[list[TensorDictBase]] = [[] for _ in range(workers)]
    counted = [0] * workers
    try:
        for batch in collector:
            batch = batch.reshape(workers, -1)  # [n, calls]
            for w in range(workers):
                for t in range(batch.shape[1]):
                    call = batch[w, t]
                    open_calls[w].append(call)
                    if not bool(call.get(("next", keys.DONE))):
                        continue
                    episode, open_calls[w] = open_calls[w], []
                    if counted[w] >= quotas[w]:
                        continue
                    counted[w] += 1
                    record = _episode_record(policy, episode, cfg, task=task, policy_label=policy_label,
                                             condition=condition, train_seed=train_seed, checkpoint=checkpoint)
                    records.append(record)
                    if trace is not None:
                        _append_trace(trace, episode, task)
                    if frames is not None:
                        _keep_frames(frames, episode, record.episode_seed)
                    if final_states is not None:
                        final_states[record.episode_seed] = episode[-1].get(keys.NEXT_FAST_STATE).clone()
                    if on_episode is not None:
                        on_episode(record)
            if all(c >= q for c, q in zip(counted, quotas, strict=True)):
                break
    finally:
        collector.shutdown()
        if not env.is_closed:
            env.close()
    records.sort(key=lambda r: r.episode_seed)
    expected = list(range(seed, seed + episodes))
    if [r.episode_seed for r in records] != expected:
        raise RuntimeError(f"evaluated seeds {[r.episode_seed for r in records]}; expected {expected}")
    return records


def _episode_record(policy: RecastPolicy, calls: list[TensorDictBase], cfg: EnvConfig, *, task: str,
                    policy_label: str, condition: str, train_seed: int | None,
                    checkpoint: str | None) -> EpisodeRecord:
    first, last = calls[0], calls[-1]
    seeds = {int(c.get(keys.EPISODE_SEED)) for c in calls}
    if len(seeds) != 1:
        raise RuntimeError(f"one episode's calls carry several episode seeds {sorted(seeds)}")
    success = bool(last.get(("next", keys.SUCCESS)))
    length = int(last.get(("next", keys.STEP_COUNT)))
    flags = {}
    if ("next", keys.EVAL_INFO) in last.keys(True):
        flags = {k: bool(v) for k, v in last.get(("next", keys.EVAL_INFO)).items() if v.dtype == torch.bool}
    clipped = last.get(("next", *CLIPPED_KEY), None)  # the episode's running count (ManiSkillEnv)
    drift: list[float] = []
    if policy.state_keys:
        init = _flat_init_state(policy)  # [S]
        drift = [float((flat_state(c.get(keys.NEXT_FAST_STATE)) - init).norm()) for c in calls]
    return EpisodeRecord(
        policy=policy_label,
        condition=condition,
        task=task,
        episode_seed=seeds.pop(),
        success=success,
        length=length,
        step_limit=cfg.max_episode_steps,
        first_success_step=length if success else None,
        failure=failure_kind(success=success, truncated=bool(last.get(("next", keys.TRUNCATED))), flags=flags),
        calls=len(calls),
        instruction=_text(first.get(keys.INSTRUCTION)),
        drift=drift,
        train_seed=train_seed,
        checkpoint=checkpoint,
        clipped_actions=0 if clipped is None or clipped.dtype != torch.int64 else int(clipped.sum()),
    )


def _append_trace(trace: CallTrace, calls: list[TensorDictBase], task: str) -> None:
    progress_key = keys.PROGRESS
    for index, c in enumerate(calls):
        if keys.FAST_STATE not in c:
            raise ValueError("a call trace needs a policy with a fast state (Matched Base has none)")
        trace.states.append(flat_state(c.get(keys.FAST_STATE)).float())
        trace.progress.append(int(c.get(progress_key)) if progress_key in c.keys(True) else -1)
        trace.call.append(index)
        trace.episode.append(int(c.get(keys.EPISODE_SEED)))
        trace.task.append(task)


def _keep_frames(frames: dict[int, torch.Tensor], calls: list[TensorDictBase], episode_seed: int) -> None:
    if keys.IMAGES not in calls[0]:
        raise ValueError("frames were asked for but the env has no camera: use obs_mode 'rgb' or 'rgb+state'")
    camera = sorted(calls[0].get(keys.IMAGES).keys())[0]
    key = keys.camera_key(camera)
    frames[episode_seed] = torch.stack([calls[0].get(key)] + [c.get(("next", *key)) for c in calls])


def _text(value: object) -> str:
    """A NonTensorData instruction (one call of a collector batch) -> its str."""
    data = getattr(value, "data", value)
    if not isinstance(data, str):
        raise TypeError(f"instruction is {type(data).__name__}: expected one str per call")
    return data
