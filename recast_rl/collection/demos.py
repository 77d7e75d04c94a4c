"""Collect scripted-expert demonstrations through the TorchRL env into a :class:`DemoStore`.

The expert runs on the *per-step* env: :func:`~recast_rl.envs.factory.make_env` with
``per_step=True``, the deployed stack (same base env, ``PadFeatures``, step counter and episode
limit) without ``ChunkedActions`` (one action per env step). Every env step becomes a stored frame,
so the trainer may pick windows of stride 1 or H from the same store; the observations are exactly
those the deployed policy sees (same builder), only not subsampled. Camera frames are rendered
only when the env's ``obs_mode`` has images, i.e. only when they are stored.

The experts read privileged state from the raw ManiSkill env under the TorchRL env
(:func:`expert_interface`) and act in the simulator's units; an ``so101_sim`` config
(:class:`~recast_rl.envs.so101.env.SO101Env`) converts their ``pd_joint_pos`` radians to LeRobot units
with the SO-101 joint table before the env sees them, so the stored ``action`` and ``proprio`` are
the units SO101Env and the real arm speak.

Resuming: the store's task table records, per env config, how many episodes were committed and
``next_seed``; :func:`collect_demos` continues from there until the target count is reached.
Episodes that failed after the last commit are re-run on resume (seeds are deterministic, so a
failed seed fails again and is skipped again).
"""

from __future__ import annotations

import dataclasses
import importlib
import json
import logging
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from mani_skill.utils.registration import REGISTERED_ENVS
from tensordict import TensorDict, TensorDictBase
from tensordict.utils import NestedKey
from torchrl.envs import TransformedEnv

from recast_rl import keys
from recast_rl.core.lock import DirectoryLock
from recast_rl.core.validation import is_count, is_positive_int, require
from recast_rl.data.demo_store import METADATA, DemoStore
from recast_rl.data.schema import schema_from_episode
from recast_rl.envs.config import SO101_BACKENDS, EnvConfig
from recast_rl.envs.experts import make_expert
from recast_rl.envs.factory import make_env, task_kwargs
from recast_rl.envs.maniskill import ManiSkillEnv
from recast_rl.envs.so101.env import SO101Env
from recast_rl.envs.tasks.button_base import ButtonTaskEnv

logger = logging.getLogger(__name__)

#: the observation fields a frame stores (those the env gives), plus the per-step action
STORED_FIELDS: tuple[NestedKey, ...] = (keys.IMAGES, keys.PROPRIO, keys.TASK_STATE, keys.ACTION)


@dataclass(frozen=True)
class Episode:
    frames: TensorDict  # [T] stored fields only
    instruction: str
    success: bool
    seed: int


@dataclass
class CollectStats:
    """Per env config: what one :func:`collect_demos` call did."""

    env: str
    committed: int = 0
    attempts: int = 0
    successes: int = 0
    failures_dropped: int = 0
    frames: int = 0
    seconds: float = 0.0

    @property
    def demos_per_s(self) -> float:
        return self.committed / self.seconds if self.seconds else 0.0


def make_collection_env(cfg: EnvConfig) -> TransformedEnv:
    """The per-step env an expert is run through: :func:`~recast_rl.envs.factory.make_env` with
    ``per_step=True`` (base env [+ PadFeatures] + ChunkStepCounter(cfg.max_episode_steps) + InitTracker)."""
    return make_env(cfg, per_step=True)


def load_expert(cfg: EnvConfig, spec: str | None = None) -> Any:
    """The scripted expert of ``cfg.task_id`` (:func:`recast_rl.envs.experts.make_expert`), or the
    class ``spec`` = ``"module:Class"`` constructed without arguments."""
    if spec is None:
        return make_expert(cfg.task_id)
    module, _, name = spec.partition(":")
    if not name:
        raise ValueError(f"expert spec {spec!r}: expected 'module:Class'")
    return getattr(importlib.import_module(module), name)()


def expert_interface(env: TransformedEnv) -> tuple[Any, Callable[[torch.Tensor], torch.Tensor]]:
    """``(sim, to_env_action)``: the raw ManiSkill env an expert reads (``expert.act(sim)``) and the
    conversion of its action ``[1, d_a]`` to the env's action ``env.action_spec.shape``.

    ManiSkillEnv: its simulator, actions unchanged. SO101Env: its sim backend's ``sim``, the expert's
    ``pd_joint_pos`` radians turned into LeRobot units by the env's joint table.
    """
    base, shape = env.base_env, env.action_spec.shape
    if isinstance(base, ManiSkillEnv):
        return base._sim, lambda action: action.reshape(shape)
    if isinstance(base, SO101Env):
        sim = getattr(base.backend, "sim", None)
        if sim is None:
            raise TypeError(
                f"SO101Env backend {type(base.backend).__name__} exposes no simulator (.sim); scripted experts "
                "need the simulated backend (EnvConfig.backend='so101_sim')"
            )
        table = base.joints

        def to_lerobot(action: torch.Tensor) -> torch.Tensor:
            radians = action.detach().cpu().double().numpy().reshape(shape)  # [D] pd_joint_pos radians
            return torch.as_tensor(table.from_sim(radians), dtype=torch.float32)  # [D] degrees, gripper 0-100

        return sim, to_lerobot
    raise TypeError(f"scripted experts run on ManiSkillEnv or SO101Env, got {type(base).__name__}")


def run_expert_episode(env: TransformedEnv, expert: Any, seed: int, max_steps: int,
                       labels: Sequence[NestedKey] = ()) -> Episode:
    """Reset ``env`` with ``seed``, run ``expert`` until done (success, failure or the step limit); the frames
    hold :data:`STORED_FIELDS` the env gives and the ``labels``."""
    if env.batch_size != torch.Size([]):
        raise ValueError(f"collection runs one env per process; env batch_size is {list(env.batch_size)}")
    sim, to_env_action = expert_interface(env)
    env.set_seed(seed)
    first = env.reset()
    expert.reset(sim, seed)

    def policy(td: TensorDictBase) -> TensorDictBase:
        return td.set(keys.ACTION, to_env_action(expert.act(sim)))

    rollout = env.rollout(max_steps, policy, tensordict=first, auto_reset=False, break_when_any_done=True)  # [T]
    instruction = rollout[0][keys.INSTRUCTION]
    present = [k for k in STORED_FIELDS if k in rollout] + list(labels)
    frames = rollout.select(*present).clone()
    success = bool(rollout.get(("next", keys.SUCCESS))[-1].item())
    return Episode(frames, instruction, success, seed)


def records_progress(cfg: EnvConfig) -> bool:
    """Whether ``cfg``'s collection env gives the progress: a button task (ButtonSequence, ButtonCount,
    RememberColor: ``ButtonTaskEnv.evaluate``) through ManiSkillEnv (SO101Env's schema has no eval entries)."""
    if cfg.backend in SO101_BACKENDS or cfg.task_id not in REGISTERED_ENVS:
        return False
    return issubclass(REGISTERED_ENVS[cfg.task_id].cls, ButtonTaskEnv)


def label_fields(env_cfgs: Sequence[EnvConfig], store: DemoStore | None) -> list[NestedKey]:
    """The training labels a collection stores beside :data:`STORED_FIELDS`, never a policy input: the progress
    (``keys.PROGRESS``, the next-press loss's label) when every env gives it (one store holds one schema) and
    the store, if it exists, holds it already (a store collected before it was recorded keeps its schema)."""
    if not all(records_progress(cfg) for cfg in env_cfgs):
        return []
    if store is not None and keys.PROGRESS not in [spec.key for spec in store.schema]:
        return []
    return [keys.PROGRESS]


#: EnvConfig fields that do not change what a collection stores, left out of the task table's record: a
#: collection env steps one action at a time whatever ``chunk_execution`` says (``make_env(per_step=True)``)
NOT_RECORDED: tuple[str, ...] = ("chunk_execution",)


def _task_info(cfg: EnvConfig) -> dict:
    """The task table's record of ``cfg``: its fields but :data:`NOT_RECORDED`, ``task_kwargs`` as the task
    receives them. A store resumes only with the same record."""
    info = dataclasses.asdict(cfg)
    for name in NOT_RECORDED:
        del info[name]
    info["camera_size"] = list(cfg.camera_size)
    info["instructions"] = list(cfg.instructions)
    info["task_kwargs"] = task_kwargs(cfg)
    return json.loads(json.dumps(info))  # as it reads back from the store (tuples -> lists)


def collect_demos(
    out: str | Path,
    env_cfgs: Sequence[EnvConfig],
    episodes: int,
    *,
    chunk_size: int | None = None,
    keep_failures: bool = False,
    seed: int = 0,
    max_attempts: int | None = None,
    pad_to: Mapping[NestedKey, int] | None = None,
    expert: str | None = None,
    durable: bool = True,
    progress: Callable[[str, int, int, CollectStats], Any] | None = None,
) -> list[CollectStats]:
    """Collect ``episodes`` expert demos per env config into the store at ``out`` (resuming).

    Args:
        out: store directory; an existing store is resumed (same H and schema required).
        env_cfgs: one or more env configs; each becomes a task (named by ``cfg.name``).
        episodes: target number of *stored* episodes per env config.
        chunk_size: H of the store's action chunks; ``None`` or the configs' ``chunk_size`` (which must
            agree): another H is refused before anything is opened.
        keep_failures: store failed episodes too (flagged ``episode_success=False``).
        seed: first reset seed of a task new to the store (later: the task's ``next_seed``).
        max_attempts: give up (RuntimeError) after this many episodes of one task in this call;
            default ``10 * episodes``.
        pad_to: zero-pad low-dim fields, e.g. ``{"task_state": 32}``, so tasks share a schema (over each
            config's own ``pad_to``; the env's ``PadFeatures`` pads them, as in deployment).
        expert: ``"module:Class"`` overriding the expert table (same expert for every config).
        durable: fsync every committed episode (leave on outside tests).
        progress: called as ``progress(env_name, committed_total, target, stats)`` after each episode.
    """
    # 0 would log a store "holding 0/0 episodes" and write none: refused before anything is opened
    require(is_positive_int(episodes), "episodes", episodes, "an int >= 1 (stored episodes per env config)")
    names = [c.name for c in env_cfgs]
    if len(set(names)) != len(names) or not all(names):
        raise ValueError(f"env configs need distinct non-empty names (task names in the store); got {names}")
    sizes = {c.chunk_size for c in env_cfgs}
    env_sizes = {c.name: c.chunk_size for c in env_cfgs}
    if len(sizes) != 1:  # one store holds one H: its chunks must be what every env runs per policy call
        raise ValueError(f"env configs disagree on chunk_size {env_sizes}; expected one H for the store: set the "
                         "same chunk_size (and task_kwargs.chunk_size) in every env config")
    # a store whose H differs from its env's would disagree with its own task info
    require(chunk_size is None or chunk_size == next(iter(sizes)), "chunk_size", chunk_size,
            f"null or the env configs' chunk_size {next(iter(sizes))} ({env_sizes}): the store's action chunks are "
            "the env's policy calls; to collect with another H set chunk_size and task_kwargs.chunk_size in the "
            "env config")
    (chunk_size,) = sizes
    # known before any episode is simulated: each refused naming the option
    require(isinstance(keep_failures, bool), "keep_failures", keep_failures, "true or false")
    require(is_count(seed), "seed", seed,
            "an int >= 0 (the first reset seed of a task new to the store)")
    require(max_attempts is None or is_positive_int(max_attempts), "max_attempts", max_attempts,
            "an int >= 1 (expert episodes per env config in this call) or null (10 x episodes)")
    out = Path(out)
    require(not out.exists() or out.is_dir(), "out_dir", str(out), "a directory (the demo store), not a file")
    pad_to = dict(pad_to or {})
    max_attempts = 10 * episodes if max_attempts is None else max_attempts
    store, lock = _open_or_lock(out, chunk_size)
    results = []
    try:
        labels = label_fields(env_cfgs, store)
        for cfg in env_cfgs:
            stats = CollectStats(cfg.name)
            results.append(stats)
            cfg = dataclasses.replace(cfg, pad_to={**cfg.pad_to, **pad_to})  # PadFeatures in the collection env
            task_info = _task_info(cfg)
            done_before, next_seed = 0, seed
            if store is not None and cfg.name in [t.name for t in store.tasks]:
                task = store.tasks[store.task_id(cfg.name)]
                if task.info != task_info:
                    raise ValueError(
                        f"env {cfg.name!r}: the store collected it with config {task.info}, now {task_info}; "
                        "resume with the same config or use another store"
                    )
                done_before, next_seed = task.num_episodes, max(seed, task.next_seed)
            if done_before >= episodes:
                logger.info("env %s: store already holds %d/%d episodes", cfg.name, done_before, episodes)
                continue
            logger.info("env %s: collecting %d episodes from seed %d", cfg.name, episodes - done_before, next_seed)
            env = make_collection_env(cfg)
            scripted = load_expert(cfg, expert)
            start = time.perf_counter()
            try:
                while done_before + stats.committed < episodes:
                    if stats.attempts >= max_attempts:
                        raise RuntimeError(
                            f"env {cfg.name}: {stats.attempts} attempts gave {stats.committed} stored episodes "
                            f"({stats.failures_dropped} failures dropped); the expert's success rate is too low "
                            f"for episodes={episodes} (raise max_attempts or fix the expert)"
                        )
                    ep = run_expert_episode(env, scripted, next_seed, cfg.max_episode_steps, labels)
                    next_seed += 1
                    stats.attempts += 1
                    stats.successes += ep.success
                    if not ep.success and not keep_failures:
                        stats.failures_dropped += 1
                        logger.debug("env %s seed %d failed; dropped", cfg.name, ep.seed)
                        continue
                    frames = ep.frames
                    if store is None:
                        store = DemoStore.create(out, chunk_size, schema_from_episode(frames), lock=lock)
                    store.add_episode(
                        frames,
                        task=cfg.name,
                        instruction=ep.instruction,
                        success=ep.success,
                        seed=ep.seed,
                        task_info=task_info,
                        durable=durable,
                    )
                    stats.committed += 1
                    stats.frames += frames.batch_size[0]
                    stats.seconds = time.perf_counter() - start
                    if progress is not None:
                        progress(cfg.name, done_before + stats.committed, episodes, stats)
            finally:
                env.close()
            logger.info(
                "env %s: %d episodes (%d frames) in %.1f s, %.2f demos/s; %d/%d attempts succeeded",
                cfg.name,
                stats.committed,
                stats.frames,
                stats.seconds,
                stats.demos_per_s,
                stats.successes,
                stats.attempts,
            )
    finally:
        if store is not None:
            store.close()
        if lock is not None:
            lock.release()  # a no-op once the store created under it was closed
    return results


def _open_or_lock(out: Path, chunk_size: int) -> tuple[DemoStore | None, DirectoryLock | None]:
    """The store at ``out`` opened for writing, or (no store yet) None with the store directory's writer lock
    taken, so a second collection into the same new ``out`` is refused before it simulates an episode, and
    the store is created under the lock this one holds."""
    if (out / METADATA).exists():
        return DemoStore.open(out, chunk_size, writable=True), None
    lock = DirectoryLock(out, "the demo store").acquire()
    if (out / METADATA).exists():  # created by a collection that finished between the two looks
        lock.release()
        return DemoStore.open(out, chunk_size, writable=True), None
    return None, lock
