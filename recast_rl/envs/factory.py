"""Build the TorchRL env stack from one :class:`~recast_rl.envs.config.EnvConfig`: :func:`make_env`
is the one builder (the training default, evaluation, demo collection and the SO-101 rollout all call it).

::

    TransformedEnv(
        ManiSkillEnv(task, obs_mode, control_mode, ...),    # one env step = one ManiSkill control step
        Compose(
            PadFeatures(pad_to, pad_offset),                # only with cfg.pad_to
            ChunkStepCounter(max_episode_steps),            # inside the chunk: counts env steps
            ChunkedActions(chunk_size=H, reward_aggregation="sum"),  # [.., H, d_a] checked; absent with per_step
            *worker_transforms(w, n),                       # e.g. EpisodeSeeds (evaluation)
            InitTracker(),                                  # outside: once per policy call
            *outer_transforms,                              # e.g. Resize for the policy (SO-101 rollout)
            policy.make_tensordict_primer(),                # outside: fast state advances once per call
        ))

``cfg.chunk_execution == "env"`` replaces ManiSkillEnv + ChunkStepCounter + ChunkedActions by
:class:`~recast_rl.envs.chunked_maniskill.ChunkedManiSkillEnv`, which runs the chunk itself (same
outputs; TorchRL's per-step machinery once per call)::

    TransformedEnv(ChunkedManiSkillEnv(task, chunk_size=H, max_episode_steps, ...),
                   Compose(PadFeatures, *worker_transforms, InitTracker(), *outer_transforms, primer))

``cfg.backend == "so101_sim"`` puts :class:`~recast_rl.envs.so101.env.SO101Env` over
:class:`~recast_rl.envs.so101.sim_backend.SO101SimBackend` in ManiSkillEnv's place (same keys and
transforms; proprio/action in LeRobot units, as on the real arm). Its ``obs_mode``: ``state`` =
proprio + task_state, ``rgb`` = wrist camera + proprio, ``rgb+state`` = all three. ``base_env=``
replaces the bare env (the SO-101 rollout's safety options, recorder and real arm).

With ``num_workers > 0`` (CPU simulator: one env per process) everything up to the worker
transforms runs in each worker of a :class:`~torchrl.envs.ParallelEnv` and CheckActionChunks +
InitTracker + the outer transforms + primer wrap the batch, so a chunk of H actions crosses the
process boundary once per policy call (checked, and detached, before it does).
"""

from __future__ import annotations

import functools
import inspect
import logging
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Any

import torch
from torchrl.envs import Compose, EnvBase, InitTracker, ParallelEnv, Transform, TransformedEnv

from recast_rl import keys
from recast_rl.core.validation import require
from recast_rl.envs.chunked_maniskill import ChunkedManiSkillEnv
from recast_rl.envs.config import CHUNKS_IN_ENV, SO101_REAL, SO101_SIM, EnvConfig
from recast_rl.envs.maniskill import ManiSkillEnv
from recast_rl.envs.transforms import CheckActionChunks, ChunkedActions, ChunkStepCounter, PadFeatures

if TYPE_CHECKING:
    from recast_rl.envs.so101.backend import SO101Backend
    from recast_rl.envs.so101.env import SO101Env
    from recast_rl.envs.so101.sim_backend import SO101SimBackend

logger = logging.getLogger(__name__)

#: ``base_env(cfg)``: the bare env of a config (picklable when ``num_workers > 0``)
BaseEnvFn = Callable[[EnvConfig], EnvBase]
#: ``worker_transforms(worker, num_workers)``: transforms appended in each worker, after the chunking
#: (``num_workers=0``: called once with ``(0, 1)``); picklable when ``num_workers > 0``
WorkerTransformsFn = Callable[[int, int], Sequence[Transform]]


def register_project_tasks() -> None:
    """Import recast-rl's own task suite (its ``@register_env`` and task hooks)."""
    import recast_rl.envs.tasks  # noqa: F401


def task_kwargs(cfg: EnvConfig) -> dict[str, Any]:
    """The task constructor's keyword arguments: ``cfg.task_kwargs``, plus ``chunk_size=cfg.chunk_size``
    for a task whose timings are counted in policy calls (``TIMED_IN_POLICY_CALLS``: the button tasks'
    success hold and cue). A config that still sets ``task_kwargs.chunk_size`` must agree
    (:class:`EnvConfig` refuses another value)."""
    from mani_skill.utils.registration import REGISTERED_ENVS

    register_project_tasks()
    check_task_kwargs(cfg)
    kwargs = dict(cfg.task_kwargs)
    task = REGISTERED_ENVS.get(cfg.task_id)
    if task is not None and getattr(task.cls, "TIMED_IN_POLICY_CALLS", False):
        kwargs["chunk_size"] = cfg.chunk_size
    return kwargs


#: the task constructor's keywords the env factory sets from other EnvConfig fields (or fixes itself)
FACTORY_KEYWORDS: dict[str, str] = {
    "obs_mode": "EnvConfig.obs_mode", "control_mode": "EnvConfig.control_mode", "num_envs": "EnvConfig.num_envs",
    "sim_backend": "EnvConfig.backend", "reward_mode": "EnvConfig.reward_mode",
    "sensor_configs": "EnvConfig.camera_size", "robot_uids": "EnvConfig.robot",
    "enhanced_determinism": "the env factory (always on)", "sim_config": "the env factory",
    "privileged_progress": "EnvConfig.privileged_progress",
}


def task_keywords(task_cls: type) -> list[str] | None:
    """The keyword arguments ``task_cls(...)`` accepts, read from the ``__init__`` signatures along its MRO: a
    constructor that takes ``**kwargs`` passes them on to the next one (ManiSkill's tasks end at ``BaseEnv``).
    None when every constructor takes ``**kwargs`` (the accepted names cannot be read)."""
    names: list[str] = []
    for klass in task_cls.__mro__:
        init = klass.__dict__.get("__init__")
        if init is None or klass is object:
            continue
        try:
            params = list(inspect.signature(init).parameters.values())[1:]  # without self
        except (TypeError, ValueError):
            return None
        names += [p.name for p in params if p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY)]
        if not any(p.kind is p.VAR_KEYWORD for p in params):
            return sorted(set(names))
    return None


def check_task_kwargs(cfg: EnvConfig) -> None:
    """Refuse a ``cfg.task_kwargs`` key the task's constructor does not take (read from its signature), or one
    the factory sets from another field, before any env is built (ManiSkill's own error names neither the
    config field nor what the task takes)."""
    from mani_skill.utils.registration import REGISTERED_ENVS

    task = REGISTERED_ENVS.get(cfg.task_id)
    if task is None:  # an unknown task id: the base env names it with the registered ones
        return
    accepted = task_keywords(task.cls)
    own = [k for k in accepted if k not in FACTORY_KEYWORDS] if accepted is not None else None
    for key in cfg.task_kwargs:
        if key not in FACTORY_KEYWORDS and (own is None or key in own):
            continue
        setter = f"; {key!r} is set by {FACTORY_KEYWORDS[key]}" if key in FACTORY_KEYWORDS else ""
        require(False, f"EnvConfig.task_kwargs[{key!r}]", cfg.task_kwargs[key],
                f"a keyword of {task.cls.__name__}.__init__ ({cfg.task_id}): one of {own}{setter}")


def make_base_env(cfg: EnvConfig) -> EnvBase:
    """The bare env of ``cfg`` (no step limit, one action per step): a ManiSkillEnv, or an
    SO101Env with ``backend: so101_sim`` (``lerobot`` is refused: the caller builds the real arm)."""
    register_project_tasks()
    if cfg.backend == SO101_SIM:
        return make_so101_sim_env(cfg)
    if cfg.backend == SO101_REAL:
        raise ValueError(f"EnvConfig.backend={SO101_REAL!r} is the real arm, whose connection (port, cameras) no env "
                         "config holds: build its SO101Env and pass make_env(cfg, base_env=...), as "
                         "recipes/so101_rollout.py does")
    return ManiSkillEnv(cfg.task_id, **_maniskill_kwargs(cfg))


def make_chunked_base_env(cfg: EnvConfig) -> ChunkedManiSkillEnv:
    """The bare env of a ``chunk_execution: env`` config: one step runs a chunk of ``cfg.chunk_size``
    actions and truncates at ``cfg.max_episode_steps`` (ManiSkill backends, ``num_envs`` 1)."""
    register_project_tasks()
    return ChunkedManiSkillEnv(cfg.task_id, chunk_size=cfg.chunk_size, max_episode_steps=cfg.max_episode_steps,
                               **_maniskill_kwargs(cfg))


def _maniskill_kwargs(cfg: EnvConfig) -> dict[str, Any]:
    """ManiSkillEnv's keyword arguments from ``cfg`` (everything but the task id)."""
    return dict(
        obs_mode=cfg.obs_mode,
        control_mode=cfg.control_mode,
        robot=cfg.robot,
        num_envs=cfg.num_envs,
        sim_backend=cfg.backend,
        camera_size=cfg.camera_size,
        instructions=cfg.instructions,
        reward_mode=cfg.reward_mode,
        task_kwargs={**task_kwargs(cfg), **({"privileged_progress": True} if cfg.privileged_progress else {})},
    )


def make_so101_sim_backend(cfg: EnvConfig) -> SO101SimBackend:
    """The simulated SO-101 of an ``so101_sim`` config: the task of ``task_id`` with :func:`task_kwargs`,
    the wrist camera in the rgb modes (``camera_size``), the task state in the state modes."""
    from recast_rl.envs.so101.sim_backend import SO101SimBackend, sim_task_for

    return SO101SimBackend(
        task=sim_task_for(cfg.task_id),
        cameras=("wrist",) if cfg.obs_mode in ("rgb", "rgb+state") else (),
        image_size=cfg.camera_size,
        task_kwargs=task_kwargs(cfg),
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


def make_worker_env(cfg: EnvConfig, *, per_step: bool = False, base_env: BaseEnvFn = make_base_env,
                    extra: Sequence[Transform] = ()) -> TransformedEnv:
    """One process's part of :func:`make_env`: base env [+ PadFeatures(cfg.pad_to)] + ChunkStepCounter
    (env steps) + ChunkedActions (H per call; not with ``per_step``) + ``extra``. With
    ``cfg.chunk_execution == "env"`` (and not ``per_step``): ChunkedManiSkillEnv [+ PadFeatures] + ``extra``."""
    pad = [PadFeatures(cfg.pad_to, cfg.pad_offset)] if cfg.pad_to else []
    if cfg.chunk_execution == CHUNKS_IN_ENV and not per_step:
        if base_env is not make_base_env:
            raise ValueError(f"EnvConfig.chunk_execution={CHUNKS_IN_ENV!r} runs the chunk inside recast-rl's "
                             f"ChunkedManiSkillEnv, but make_env got base_env={base_env!r}; a custom base env "
                             "steps one action at a time: use chunk_execution='transform'")
        return TransformedEnv(make_chunked_base_env(cfg), Compose(*pad, *extra))
    # one reward per policy call, the sum over its steps: a chunk that ends early (done) then has the
    # same shape as a full one, which ParallelEnv's shared buffers need
    chunk = [] if per_step else [ChunkedActions(max_episode_steps=cfg.max_episode_steps, chunk_size=cfg.chunk_size,
                                                reward_aggregation="sum")]
    return TransformedEnv(base_env(cfg), Compose(*pad, ChunkStepCounter(max_steps=cfg.max_episode_steps), *chunk,
                                                 *extra))


class _WorkerEnv:
    """Picklable constructor of worker ``worker`` of ``num_workers`` (a ParallelEnv's env functions)."""

    def __init__(self, cfg: EnvConfig, worker: int, num_workers: int, per_step: bool, base_env: BaseEnvFn,
                 worker_transforms: WorkerTransformsFn | None) -> None:
        self.cfg, self.worker, self.num_workers, self.per_step = cfg, worker, num_workers, per_step
        self.base_env, self.worker_transforms = base_env, worker_transforms

    def __call__(self) -> TransformedEnv:
        extra = self.worker_transforms(self.worker, self.num_workers) if self.worker_transforms is not None else ()
        return make_worker_env(self.cfg, per_step=self.per_step, base_env=self.base_env, extra=extra)


def _in_worker(make: _WorkerEnv) -> TransformedEnv:
    torch.set_num_threads(1)  # a simulator worker: one thread, so n workers and the policy share the cores
    return make()


def make_env(
    cfg: EnvConfig,
    policy: Any | None = None,
    *,
    num_workers: int = 0,
    per_step: bool = False,
    base_env: BaseEnvFn = make_base_env,
    worker_transforms: WorkerTransformsFn | None = None,
    outer_transforms: Sequence[Transform] = (),
) -> TransformedEnv:
    """The full env stack of ``cfg`` (module doc); ``policy`` (optional) adds its ``make_tensordict_primer()``.

    Args:
        cfg: the environment config.
        policy: a stateful policy; its primer registers its state so ``step_mdp`` carries it (its chunk
            size and observation widths are checked against the env: :func:`attach_policy`).
        num_workers: 0 builds one env in this process; ``n > 0`` runs ``n`` CPU simulators in a
            ParallelEnv (batch ``[n]``).
        per_step: one action per env step, no ChunkedActions (the scripted experts' env: demo collection).
        base_env: builds the bare env from ``cfg`` (default :func:`make_base_env`).
        worker_transforms: ``(worker, num_workers) -> transforms`` appended in each worker after the
            chunking, e.g. :class:`~recast_rl.evaluation.seeding.EpisodeSeeds` with per-worker seeds.
        outer_transforms: appended after InitTracker, once per policy call in this process.

    Examples:
        >>> from recast_rl.envs.config import EnvConfig
        >>> env = make_env(EnvConfig(task_id="PushCube-v1", chunk_size=4, max_episode_steps=10))
        >>> [type(t).__name__ for t in env.transform]
        ['ChunkStepCounter', 'ChunkedActions', 'InitTracker']
        >>> tuple(env.action_spec.shape)  # one policy call: H actions of the controller's width
        (4, 4)
        >>> env.close()
    """
    if not isinstance(num_workers, int) or isinstance(num_workers, bool) or num_workers < 0:
        raise ValueError(f"num_workers={num_workers!r} is invalid: expected an int >= 0")
    if base_env is make_base_env and cfg.backend != SO101_REAL:
        register_project_tasks()
        check_task_kwargs(cfg)  # here, not in a worker process, and before a simulator starts
    if num_workers == 0:
        env = _WorkerEnv(cfg, 0, 1, per_step, base_env, worker_transforms)()
    else:
        # consolidate=False: with it torchrl 0.15's worker failed mid-evaluation ("Cannot modify locked
        # TensorDict" in next_td.consolidate, make demo's memory-task evaluation after 84 episodes)
        workers = [functools.partial(_in_worker, _WorkerEnv(cfg, w, num_workers, per_step, base_env, worker_transforms))
                   for w in range(num_workers)]
        env = ParallelEnv(num_workers, workers, consolidate=False)
        # the workers check their chunks too, but only after ParallelEnv copied the batch into its buffers
        env = TransformedEnv(env, CheckActionChunks(cfg.chunk_size)) if not per_step else TransformedEnv(env)
    env.append_transform(InitTracker())
    for transform in outer_transforms:
        env.append_transform(transform)
    if policy is not None:
        attach_policy(env, cfg, policy)
    return env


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
    """Refuse a policy whose encoder reads other cameras (:func:`require_policy_cameras`) or expects another
    ``proprio`` / ``task_state`` width than ``env`` observes (a policy without an ``encoder`` is not checked).
    A policy trained on a padded multi-task store needs the env config's ``pad_to``."""
    encoder = getattr(policy, "encoder", None)
    if encoder is None:
        return
    spec = env.observation_spec
    require_policy_cameras(spec, encoder)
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


def env_cameras(spec: Any) -> dict[str, tuple[int, int]]:
    """``{camera: (height, width)}`` of the ``images/<camera>`` entries of an observation spec."""
    if keys.IMAGES not in spec:
        return {}
    images = spec[keys.IMAGES]
    return {str(name): tuple(images[name].shape[-2:]) for name in sorted(images.keys())}


def require_policy_cameras(spec: Any, encoder: Any) -> None:
    """Refuse an encoder whose ``cameras`` the env does not all observe, or observes at another size than the
    encoder's ``image_size``, naming the env's cameras (the first policy call would otherwise fail on a
    missing image)."""
    cameras = tuple(getattr(encoder, "cameras", ()) or ())
    if not cameras:
        return
    have = env_cameras(spec)
    missing = [c for c in cameras if c not in have]
    if missing:
        raise ValueError(f"the policy reads cameras {list(cameras)}, the env observes {sorted(have) or 'none'}: "
                         f"{missing} missing; expected a policy trained on the env's cameras, or an env config "
                         "whose obs_mode and cameras give them ('rgb' or 'rgb+state')")
    size = tuple(getattr(encoder, "image_size", ()) or ())
    other = {c: list(have[c]) for c in cameras if size and have[c] != size}
    if other:
        raise ValueError(f"the policy reads images of {list(size)} (height, width), the env's cameras give {other}; "
                         f"expected the env config's camera_size: {list(size)}")
