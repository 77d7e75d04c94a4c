"""SO101Env: one TorchRL env for the simulated and the real SO-101 (one or two arms).

The schema is the same for every backend (and the same keys as :class:`~recast_rl.envs.maniskill.ManiSkillEnv`,
so ``RecastPolicy.from_env`` and the chunk transforms work unchanged)::

    proprio          float32 [D]          joint positions, LeRobot units (D = n_arms * 6)
    images/<camera>  uint8 [3, H, W]      one per backend camera (a wrist camera per arm)
    task_state       float32 [S]          only when the backend has one (sim tasks)
    instruction      str (NonTensorData)
    success          bool [1]             task success (sim); always False on hardware
    safety/clipped   bool [D]             the step's target was changed by the joint limits or max_relative_target
    safety/held      bool [1]             the watchdog held the arm since the previous step
    action           float32 [D]          absolute joint targets, LeRobot units
    reward           float32 [1]          sparse: 1.0 on success
    done / terminated / truncated bool [1] (terminated = success; episode limits: a StepCounter)

Safety lives here, not in the policy: every command goes through :class:`~recast_rl.envs.so101.safety.SafetyFilter`
(non-finite refused with nothing sent, limits, ``max_relative_target``) and a watchdog holds the
arm when the next command is late. ``with SO101Env(...) as env:`` (or ``close()``, or interpreter
exit) releases torque and disconnects, also on exceptions and Ctrl-C.

Rendering (as :class:`~recast_rl.envs.maniskill.ManiSkillEnv`): resets and done steps always
render; a step whose ``"_render"`` entry (``keys.RENDER_MASK``) is False asks the backend for an
observation without images (``observe(render=False)``, when the backend's ``observe`` takes that
flag). :class:`~recast_rl.envs.transforms.ChunkedActions` writes ``"_render"=False`` on every step
of a chunk but the last, so a chunk renders once. On a step that does not render, ``images`` hold
the last rendered frame (MultiAction keeps only the chunk's last observation, which is rendered,
so a policy never sees those). A backend without the flag renders on every step.
"""

from __future__ import annotations

import atexit
import inspect
import logging
import threading
import weakref
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, NonTensor, Unbounded
from torchrl.envs import EnvBase

from recast_rl import keys
from recast_rl.envs.checks import check_reset_kwargs
from recast_rl.envs.so101.backend import BackendObservation, SO101Backend
from recast_rl.envs.so101.joints import JointTable
from recast_rl.envs.so101.safety import SafetyFilter, Watchdog

logger = logging.getLogger(__name__)

BACKENDS: tuple[str, ...] = ("sim", "lerobot")
SAFETY: str = "safety"
CLIPPED_KEY: tuple[str, str] = (SAFETY, "clipped")  # bool [D]
HELD_KEY: tuple[str, str] = (SAFETY, "held")        # bool [1]


def make_backend(backend: str | SO101Backend, **kwargs: Any) -> SO101Backend:
    """A backend by name (``"sim"``: :class:`SO101SimBackend`, ``"lerobot"``: :class:`LeRobotBackend`) or as given."""
    if isinstance(backend, str):
        if backend == "sim":
            from recast_rl.envs.so101.sim_backend import SO101SimBackend

            return SO101SimBackend(**kwargs)
        if backend == "lerobot":
            from recast_rl.envs.so101.lerobot_backend import LeRobotBackend

            return LeRobotBackend(**kwargs)
        raise ValueError(f"backend={backend!r}; expected one of {list(BACKENDS)} or an SO101Backend instance")
    if kwargs:
        raise TypeError(f"backend options {sorted(kwargs)} given with a backend instance; configure the instance")
    if not isinstance(backend, SO101Backend):
        raise TypeError(f"backend {type(backend).__name__} does not implement the SO101Backend protocol")
    return backend


class SO101Env(EnvBase):
    """One SO-101 setup (batch ``[]``) behind a simulator or LeRobot backend.

    Args:
        backend: ``"sim"`` (default), ``"lerobot"`` or an :class:`SO101Backend` instance.
        max_relative_target: largest change of a joint target per step relative to the last
            observed position (scalar or ``{joint: value}``), LeRobot units; ``None``: off.
        joint_limits: ``{joint: (lower, upper)}`` narrowing the URDF limits, LeRobot units.
        watchdog_s: hold the arm where it is when no step arrives within this many seconds;
            ``None``: no watchdog (the simulator waits for the policy anyway).
        instruction: the episode's instruction when the backend gives none.
        **backend_kwargs: passed to the named backend's constructor (``port=...`` for LeRobot).
    """

    def __init__(
        self,
        backend: str | SO101Backend = "sim",
        *,
        max_relative_target: float | Mapping[str, float] | None = None,
        joint_limits: Mapping[str, tuple[float, float]] | None = None,
        watchdog_s: float | None = None,
        instruction: str = "",
        **backend_kwargs: Any,
    ) -> None:
        if not isinstance(instruction, str):
            raise TypeError(f"instruction={instruction!r}; expected a str")
        robot = make_backend(backend, **backend_kwargs)
        super().__init__(device="cpu", batch_size=torch.Size([]))
        self.backend = robot
        self.joints = JointTable.for_arms(robot.arms)
        self.safety = SafetyFilter(self.joints, max_relative_target=max_relative_target, joint_limits=joint_limits)
        self.instruction = instruction
        self._lock = threading.RLock()  # one backend call at a time (the watchdog runs in its thread)
        self._present: np.ndarray | None = None  # float64 [D], last observed joints (max_relative_target's origin)
        self._held = False
        self._pending_seed: int | None = None
        self._instruction_now = instruction
        self._images: dict[str, torch.Tensor] = {}  # camera -> uint8 [3, H, W], the last rendered frame
        self.skips_renders = _observe_takes_render(robot)  # backend honours observe(render=False)
        try:
            robot.connect()
            self._make_specs(robot.reset(seed=0))  # sizes (task state, images) from a real observation
        except BaseException:
            robot.disconnect()  # a failed construction leaves no port open and no torque on
            raise
        self.is_closed = False  # EnvBase starts "closed"; this env now holds a connection (__del__ closes it)
        self._watchdog = Watchdog(watchdog_s, self._hold) if watchdog_s is not None else None
        self._atexit = _release_at_exit(self)
        atexit.register(self._atexit)

    # --- specs -----------------------------------------------------------------------------------
    def _make_specs(self, first: BackendObservation) -> None:
        D, backend = self.joints.dim, self.backend
        flag = Categorical(2, shape=(1,), dtype=torch.bool)
        obs = Composite()
        if backend.cameras:
            H, W = backend.image_size
            shapes = {cam: tuple(np.shape(first.images.get(cam))) for cam in backend.cameras}
            if any(shape != (3, H, W) for shape in shapes.values()):
                raise RuntimeError(f"backend images of shapes {shapes}; it declared (3, {H}, {W}) per camera")
            obs[keys.IMAGES] = Composite(
                {cam: Bounded(0, 255, shape=(3, H, W), dtype=torch.uint8) for cam in backend.cameras}
            )
        obs[keys.PROPRIO] = Unbounded(shape=(D,), dtype=torch.float32)
        self.task_state_dim = 0 if first.task_state is None else int(np.shape(first.task_state)[-1])
        if self.task_state_dim:
            obs[keys.TASK_STATE] = Unbounded(shape=(self.task_state_dim,), dtype=torch.float32)
        obs[keys.INSTRUCTION] = NonTensor(shape=(), example_data="press the buttons")
        obs[keys.SUCCESS] = flag.clone()
        obs[SAFETY] = Composite(
            clipped=Categorical(2, shape=(D,), dtype=torch.bool), held=flag.clone()
        )
        self.observation_spec = obs
        self.action_spec = Bounded(
            low=torch.as_tensor(self.safety.lower, dtype=torch.float32),
            high=torch.as_tensor(self.safety.upper, dtype=torch.float32),
            shape=(D,),
            dtype=torch.float32,
        )
        self.reward_spec = Unbounded(shape=(1,), dtype=torch.float32)
        self.done_spec = Composite({k: flag.clone() for k in (keys.DONE, keys.TERMINATED, keys.TRUNCATED)})

    # --- commands ----------------------------------------------------------------------------------
    def send_action(self, action: Mapping[str, float] | np.ndarray | torch.Tensor) -> dict[str, float]:
        """Command absolute joint targets, LeRobot-style: a ``{"shoulder_pan.pos": ...}`` dict
        (``left_`` / ``right_`` prefixes for two arms; unknown or missing keys refused) or a vector
        [D]. Returns what was really sent, as a dict. Does not observe."""
        vector = self.joints.vector(action) if isinstance(action, Mapping) else _as_vector(action)
        sent, _ = self._command(vector)
        return self.joints.mapping(sent)

    def _command(self, target: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Safety-filter ``target`` [D], send it; returns (sent [D], clipped bool [D])."""
        self._raise_watchdog_error()
        with self._lock:
            if self._present is None:
                raise RuntimeError("SO101Env has no observation yet; call reset() before sending actions")
            safe = self.safety.apply(target, self._present)  # raises before anything is sent
            if self._watchdog is not None:
                self._watchdog.kick()
            sent = np.asarray(self.backend.send_action(safe.joints), dtype=np.float64)
        return sent, safe.clipped | (sent != safe.joints)

    def _hold(self) -> None:
        """Watchdog callback: command the last observed position (the arm stops where it is)."""
        with self._lock:
            if self._watchdog is None or not self._watchdog.overdue() or self._present is None:
                return  # a step arrived while this waited for the lock
            if not self.backend.is_connected:
                return
            self.backend.send_action(self.safety.within_limits(self._present))
            self._held = True
            logger.warning("SO-101 watchdog: no action within %.3f s, holding position", self._watchdog.timeout_s)

    def _raise_watchdog_error(self) -> None:
        if self._watchdog is not None and self._watchdog.error is not None:
            err, self._watchdog.error = self._watchdog.error, None
            raise RuntimeError("the watchdog failed to hold the arm; see the chained error") from err

    # --- EnvBase API -------------------------------------------------------------------------------
    def _observation_td(self, obs: BackendObservation, clipped: np.ndarray, rendered: bool = True) -> TensorDict:
        """``rendered=False``: ``obs`` was asked without images; cameras it lacks keep their last frame."""
        source: dict[str, Any] = {keys.PROPRIO: torch.as_tensor(obs.joints, dtype=torch.float32)}
        if self.backend.cameras:
            missing = [c for c in self.backend.cameras if c not in obs.images and (rendered or c not in self._images)]
            if missing:
                raise RuntimeError(f"backend observation lacks cameras {missing}; it declared {self.backend.cameras}")
            for cam, image in obs.images.items():
                if cam in self.backend.cameras:
                    self._images[cam] = torch.as_tensor(image)  # uint8 [3, H, W]
            source[keys.IMAGES] = {c: self._images[c] for c in self.backend.cameras}
        if self.task_state_dim:
            source[keys.TASK_STATE] = torch.as_tensor(obs.task_state, dtype=torch.float32)
        success = bool(obs.success) if obs.success is not None else False
        source[keys.SUCCESS] = torch.tensor([success])
        source[SAFETY] = {"clipped": torch.as_tensor(clipped, dtype=torch.bool), "held": torch.tensor([self._held])}
        td = TensorDict(source, batch_size=())
        if obs.instruction is not None:
            self._instruction_now = obs.instruction
        td.set_non_tensor(keys.INSTRUCTION, self._instruction_now)
        return td

    def _observe(self, obs: BackendObservation) -> None:
        joints = np.asarray(obs.joints, dtype=np.float64)
        if joints.shape != (self.joints.dim,):
            raise RuntimeError(f"backend reported joints of shape {joints.shape}; expected ({self.joints.dim},)")
        self._present = joints

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs: Any) -> TensorDictBase:
        """Start an episode. ``reset(seed=...)`` and other keywords are refused (TypeError): seed with
        ``set_seed`` then ``reset()``, TorchRL's API (:data:`~recast_rl.envs.checks.SEED_IN_RESET`)."""
        check_reset_kwargs("SO101Env", kwargs)
        self._raise_watchdog_error()
        with self._lock:
            seed, self._pending_seed = self._pending_seed, None
            self._instruction_now = self.instruction
            obs = self.backend.reset(seed=seed)
            self._observe(obs)
            self._held = False
            if self._watchdog is not None:
                self._watchdog.kick()
            td = self._observation_td(obs, np.zeros(self.joints.dim, dtype=bool))
        false = torch.zeros(1, dtype=torch.bool)
        td.update({keys.DONE: false, keys.TERMINATED: false.clone(), keys.TRUNCATED: false.clone()})
        return td

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = tensordict.get(keys.ACTION)  # [D]
        render_mask = tensordict.get(keys.RENDER_MASK, None)  # bool [] or None (render)
        render = render_mask is None or bool(render_mask.any()) or not self.skips_renders
        _, clipped = self._command(_as_vector(action))
        with self._lock:
            obs = self.backend.observe(render=False) if not render else self.backend.observe()
            if not render and obs.success:  # a done step always renders: it may end the chunk
                obs, render = self.backend.observe(), True
            self._observe(obs)
            td = self._observation_td(obs, clipped, rendered=render)
            self._held = False
        success = td.get(keys.SUCCESS)  # [1]
        td.set(keys.REWARD, success.float())
        td.set(keys.DONE, success.clone())
        td.set(keys.TERMINATED, success.clone())
        td.set(keys.TRUNCATED, torch.zeros(1, dtype=torch.bool))
        return td

    def _set_seed(self, seed: int | None) -> None:
        """The next reset starts the backend's episode from ``seed`` (sim scenes; hardware ignores it)."""
        self._pending_seed = seed

    # --- lifecycle ---------------------------------------------------------------------------------
    def __enter__(self) -> SO101Env:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        self.close()

    def close(self, *, raise_if_closed: bool = True) -> None:
        """Stop the watchdog, release torque and disconnect (idempotent)."""
        watchdog = getattr(self, "_watchdog", None)
        if watchdog is not None:
            watchdog.stop()
        with self._lock:
            self.backend.disconnect()
        if getattr(self, "_atexit", None) is not None:
            atexit.unregister(self._atexit)
            self._atexit = None
        super().close(raise_if_closed=raise_if_closed)


def _observe_takes_render(backend: SO101Backend) -> bool:
    """Whether ``backend.observe`` takes the optional ``render`` flag of the SO101Backend contract."""
    try:
        return "render" in inspect.signature(backend.observe).parameters
    except (TypeError, ValueError):  # a builtin or C callable without a signature: the plain contract
        return False


def _as_vector(action: Sequence[float] | np.ndarray | torch.Tensor) -> np.ndarray:
    if isinstance(action, torch.Tensor):
        action = action.detach().cpu().double().numpy()
    return np.asarray(action, dtype=np.float64)


def _release_at_exit(env: SO101Env):
    """An atexit hook that closes ``env`` if it is still alive (a weak reference: no leak)."""
    ref = weakref.ref(env)

    def release() -> None:
        alive = ref()
        if alive is not None and not alive.is_closed:
            alive.close()

    return release
