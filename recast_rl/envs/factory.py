"""Build the TorchRL env stack from one :class:`~recast_rl.envs.config.EnvConfig`.

::

    TransformedEnv(
        ManiSkillEnv(task, obs_mode, control_mode, ...),    # one env step = one ManiSkill control step
        Compose(
            ChunkStepCounter(max_episode_steps),            # inside the chunk: counts env steps
            ChunkedActions(chunk_size=H),                   # MultiAction: actions [.., H, d_a] checked, reward summed
            InitTracker(),                                  # outside: once per policy call
            policy.make_tensordict_primer(),                # outside: fast state advances once per call
        ))

``cfg.backend == "so101_sim"`` puts :class:`~recast_rl.envs.so101.env.SO101Env` over
:class:`~recast_rl.envs.so101.sim_backend.SO101SimBackend` in ManiSkillEnv's place (same keys and
transforms; proprio/action in LeRobot units, as on the real arm). Its ``obs_mode``: ``state`` =
proprio + task_state, ``rgb`` = wrist camera + proprio, ``rgb+state`` = all three.

With ``num_workers > 0`` (CPU simulator: one env per process) the first three layers run in each
worker of a :class:`~torchrl.envs.ParallelEnv` and CheckActionChunks + InitTracker + primer wrap
the batch, so a chunk of H actions crosses the process boundary once per policy call (checked, and
detached, before it does).
"""

from __future__ import annotations

import importlib
import importlib.util
import logging
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

from torchrl.envs import Compose, EnvBase, InitTracker, ParallelEnv, TransformedEnv

from recast_rl.envs.config import SO101_SIM, EnvConfig
from recast_rl.envs.maniskill import ManiSkillEnv
from recast_rl.envs.transforms import CheckActionChunks, ChunkedActions, ChunkStepCounter, PadFeatures

if TYPE_CHECKING:
    from recast_rl.envs.so101.backend import SO101Backend
    from recast_rl.envs.so101.env import SO101Env
    from recast_rl.envs.so101.sim_backend import SO101SimBackend

logger = logging.getLogger(__name__)


TASK_PACKAGE = "recast_rl.envs.tasks"


def register_project_tasks() -> None:
    """Import recast-rl's own task suite (its ``@register_env`` and task hooks), once it exists."""
    if importlib.util.find_spec(TASK_PACKAGE) is not None:
        importlib.import_module(TASK_PACKAGE)


def make_base_env(cfg: EnvConfig) -> EnvBase:
    """The bare env of ``cfg`` (no step limit, one action per step): a ManiSkillEnv, or an
    SO101Env with ``backend: so101_sim``."""
    register_project_tasks()
    if cfg.backend == SO101_SIM:
        return make_so101_sim_env(cfg)
    return ManiSkillEnv(
        cfg.task_id,
        obs_mode=cfg.obs_mode,
        control_mode=cfg.control_mode,
        robot=cfg.robot,
        num_envs=cfg.num_envs,
        sim_backend=cfg.backend,
        camera_size=cfg.camera_size,
        instructions=cfg.instructions,
        reward_mode=cfg.reward_mode,
        task_kwargs=cfg.make_kwargs(),
    )


def make_so101_sim_backend(cfg: EnvConfig) -> SO101SimBackend:
    """The simulated SO-101 of an ``so101_sim`` config: the task of ``task_id`` with ``task_kwargs``,
    the wrist camera in the rgb modes (``camera_size``), the task state in the state modes."""
    from recast_rl.envs.so101.sim_backend import SO101SimBackend, sim_task_for

    return SO101SimBackend(
        task=sim_task_for(cfg.task_id),
        cameras=("wrist",) if cfg.obs_mode in ("rgb", "rgb+state") else (),
        image_size=cfg.camera_size,
        task_kwargs=cfg.task_kwargs,
        task_state=cfg.obs_mode in ("state", "rgb+state"),
    )


def make_so101_sim_env(
    cfg: EnvConfig, *, wrap_backend: Callable[[SO101Backend], SO101Backend] | None = None, **env_options: Any
) -> SO101Env:
    """``SO101Env`` over :func:`make_so101_sim_backend` for an ``so101_sim`` config.

    Args:
        cfg: the env config (its ``instructions[0]`` is SO101Env's fallback instruction).
        wrap_backend: called on the backend before SO101Env takes it (e.g. a recorder passing every call on).
        **env_options: SO101Env's safety options (``max_relative_target``, ``joint_limits``,
            ``watchdog_s``); none by default: the simulator's joint limits and the env's URDF clipping only.
    """
    from recast_rl.envs.so101.env import SO101Env

    backend = make_so101_sim_backend(cfg)
    return SO101Env(
        wrap_backend(backend) if wrap_backend is not None else backend,
        instruction=cfg.instructions[0],
        **env_options,
    )


def make_chunked_env(cfg: EnvConfig) -> TransformedEnv:
    """Base env [+ PadFeatures(cfg.pad_to)] + ChunkStepCounter (env steps) + ChunkedActions (H per call):
    one process's part."""
    pad = [PadFeatures(cfg.pad_to, cfg.pad_offset)] if cfg.pad_to else []
    return TransformedEnv(
        make_base_env(cfg),
        Compose(
            *pad,
            ChunkStepCounter(max_steps=cfg.max_episode_steps),
            # one reward per policy call, the sum over its steps: a chunk that ends early (done) then has the
            # same shape as a full one, which ParallelEnv's shared buffers need
            ChunkedActions(
                max_episode_steps=cfg.max_episode_steps, chunk_size=cfg.chunk_size, reward_aggregation="sum"
            ),
        ),
    )


class _ChunkedEnvFactory:
    """Picklable constructor for ParallelEnv workers."""

    def __init__(self, cfg: EnvConfig) -> None:
        self.cfg = cfg

    def __call__(self) -> TransformedEnv:
        return make_chunked_env(self.cfg)


def make_env(cfg: EnvConfig, policy: Any | None = None, *, num_workers: int = 0) -> TransformedEnv:
    """The full env stack of ``cfg``; ``policy`` (optional) adds its ``make_tensordict_primer()``.

    Args:
        cfg: the environment config.
        policy: a stateful policy; its primer registers its state so ``step_mdp`` carries it.
        num_workers: 0 builds one env in this process; ``n > 0`` runs ``n`` CPU simulators in a
            ParallelEnv (batch ``[n]``).
    """
    if not isinstance(num_workers, int) or num_workers < 0:
        raise ValueError(f"num_workers={num_workers!r}; expected an int >= 0")
    if num_workers == 0:
        env = make_chunked_env(cfg)
        outer = env
    else:
        env = ParallelEnv(num_workers, _ChunkedEnvFactory(cfg))
        # the workers check their chunks too, but only after ParallelEnv copied the batch into its buffers
        outer = TransformedEnv(env, CheckActionChunks(cfg.chunk_size))
    outer.append_transform(InitTracker())
    if policy is not None:
        attach_policy(outer, cfg, policy)
    return outer


def attach_policy(env: TransformedEnv, cfg: EnvConfig, policy: Any) -> TransformedEnv:
    """Append ``policy``'s primer to an env built by ``make_env(cfg)`` (in place; returns ``env``).

    Lets a policy be sized from the env's specs (``RecastPolicy.from_env``) without building a
    second env. Refuses a policy whose chunk size differs from ``cfg.chunk_size``.
    """
    if not hasattr(policy, "make_tensordict_primer"):
        raise TypeError(f"policy {type(policy).__name__} has no make_tensordict_primer(); expected a stateful policy")
    require_policy_chunk_size(cfg, policy)
    require_policy_observation_widths(env, policy)
    env.append_transform(policy.make_tensordict_primer())
    return env


def require_policy_observation_widths(env: EnvBase, policy: Any) -> None:
    """Refuse a policy whose encoder expects another ``proprio`` / ``task_state`` width than ``env``
    observes (a policy without an ``encoder`` is not checked). A policy trained on a padded
    multi-task store needs the env config's ``pad_to``."""
    encoder = getattr(policy, "encoder", None)
    if encoder is None:
        return
    spec = env.observation_spec
    widths = {"proprio": getattr(encoder, "proprio_dim", 0), "task_state": getattr(encoder, "task_state_dim", 0)}
    for key, width in widths.items():
        if not width:
            continue
        if key not in spec:
            raise ValueError(f"the policy reads {key!r} (width {width}) but the env does not observe it "
                             "(obs_mode 'state' or 'rgb+state' gives task_state)")
        have = spec[key].shape[-1]
        if have != width:
            hint = f"; set the env config's pad_to: {{{key}: {width}}}" if have < width else ""
            raise ValueError(f"the policy expects {key} of width {width}, the env observes width {have}{hint}")


def require_policy_chunk_size(cfg: EnvConfig, policy: Any) -> None:
    """Refuse a policy whose ``config.expert.chunk_size`` differs from ``cfg.chunk_size`` (a policy
    without that attribute is not checked)."""
    policy_chunk = getattr(getattr(getattr(policy, "config", None), "expert", None), "chunk_size", None)
    if policy_chunk is not None and policy_chunk != cfg.chunk_size:
        raise ValueError(
            f"policy chunk_size={policy_chunk} differs from the env config's chunk_size={cfg.chunk_size}: "
            "MultiAction runs as many steps as the policy emits, so the env's per-call timing "
            "(episode limits, the button tasks' hold) would silently change; build the policy with "
            f"chunk_size={cfg.chunk_size}"
        )


def env_batch_size(env: EnvBase) -> tuple[int, ...]:
    """Batch shape of an env built by :func:`make_env` (``()`` for one CPU env)."""
    return tuple(env.batch_size)
