"""A torch-native TorchRL env around one ManiSkill3 task (CPU or GPU simulator).

Why not gymnasium's vector wrappers: they ignore TorchRL's ``"_step"`` mask, so
:class:`~torchrl.envs.transforms.MultiAction` could not stop a chunk at a mid-chunk done.

- Batch: ``num_envs == 1`` (CPU simulator, one env per process) gives ``batch_size == ()``;
  ``num_envs > 1`` (GPU simulator, ``sim_backend="physx_cuda"``) gives ``batch_size == (N,)``.
  Internally every tensor is ``[N, ...]`` as ManiSkill returns it; ``_out`` reshapes to the batch.
- Partial resets: ``"_reset"`` selects the envs, passed to ManiSkill as ``options["env_idx"]``.
- Partial steps (``num_envs > 1``): ManiSkill steps all envs at once, so envs whose ``"_step"`` is
  False have their simulator state restored after the step and get their previous outputs back.
- Rendering: ManiSkill runs with ``obs_mode="state_dict"`` (it never renders on its own) and this
  env renders the cameras itself at reset, on done steps, and on steps whose ``"_render"`` entry is
  absent or True. :class:`~recast_rl.envs.transforms.ChunkedActions` writes ``"_render"=False`` on
  every step of a chunk but the last, so a chunk of H steps renders once. On a step that does not
  render, ``images`` hold the last rendered frame (MultiAction keeps only the chunk's last
  observation, so those are never seen by a policy).
- Episode length is not ManiSkill's: the TorchRL ``StepCounter`` truncates (in env steps), or
  :class:`~recast_rl.envs.chunked_maniskill.ChunkedManiSkillEnv`, which runs a whole chunk per step.
- Evaluation entries: every bool tensor the task's ``evaluate()`` returns besides ``success`` becomes a
  flag ``("eval", <name>)`` bool ``[*B, 1]``, every integer tensor an entry ``("eval", <name>)`` int64
  ``[*B, 1]`` (e.g. the button tasks' ``progress``), at reset and under ``"next"`` on every step. They
  are for evaluators only: a policy reads images, proprio, task_state and instruction, never ``eval``.
- Actions (:func:`~recast_rl.envs.checks.check_action`): an action of another shape than the action
  spec's, or with a non-finite entry, is a ValueError before the simulator steps; actions are
  detached (a policy called outside ``torch.no_grad()`` is fine). Entries outside the action
  bounds are clipped to them (what ManiSkill's normalised controllers do anyway) and counted:
  ``("safety", "clipped")`` int64 ``[*B, 1]`` holds the clipped entries since the episode began
  (at reset and under ``"next"``); the first clip of an episode is logged at DEBUG level, and an
  evaluation warns once with the episodes' total (``EpisodeRecord.clipped_actions``).
- Reset keywords: ``reset(options={...})`` passes the task's reset options on (e.g. a button
  program, ``{"sequence": "T1"}``); ``reset(seed=...)`` is refused: seed with ``set_seed``
  (:data:`~recast_rl.envs.checks.SEED_IN_RESET` says why).
"""

from __future__ import annotations

import inspect
import logging
from collections.abc import Mapping, Sequence
from typing import Any

import gymnasium as gym
import mani_skill.envs  # noqa: F401  (registers ManiSkill's tasks)
import numpy as np
import torch
from mani_skill.utils.registration import REGISTERED_ENVS
from tensordict import NonTensorData, NonTensorStack, TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, NonTensor, Unbounded
from torchrl.envs import EnvBase

from recast_rl import keys
from recast_rl.envs.checks import check_action, check_reset_kwargs
from recast_rl.envs.hooks import TaskHooks, task_hooks
from recast_rl.envs.render_context import hold_render_context

logger = logging.getLogger(__name__)

OBS_MODES: tuple[str, ...] = ("state", "rgb", "rgb+state")
#: info entries ManiSkill's ``get_info()`` adds itself (not the task's ``evaluate()``): never eval entries
MANISKILL_INFO_KEYS: frozenset[str] = frozenset({"elapsed_steps"})
SIM_BACKENDS: tuple[str, ...] = ("physx_cpu", "physx_cuda")
SAFETY: str = "safety"
#: int64 [*B, 1]: action entries clipped to the action bounds since the episode began
CLIPPED_KEY: tuple[str, str] = (SAFETY, "clipped")


def _index_state(state: Any, idx: torch.Tensor) -> Any:
    """Rows ``idx`` of every tensor in a nested ManiSkill state dict."""
    if isinstance(state, Mapping):
        return {k: _index_state(v, idx) for k, v in state.items()}
    return state[idx]


class ManiSkillEnv(EnvBase):
    """TorchRL env around ``gym.make(task_id, ...)`` of ManiSkill3.

    Args:
        task_id: a registered ManiSkill env id (``"PickCube-v1"``, or a recast-rl task).
        obs_mode: ``"state"`` (proprio + task_state), ``"rgb"`` (images + proprio) or
            ``"rgb+state"`` (all three). Every mode also gives instruction, success and eval entries.
        control_mode: ManiSkill controller, e.g. ``"pd_ee_delta_pos"``.
        robot: ManiSkill robot uid (``"panda"``, ``"so100"``); ``None`` keeps the task's default.
        num_envs: parallel envs in one simulator; > 1 needs ``sim_backend="physx_cuda"``.
        sim_backend: ``"physx_cpu"`` (default) or ``"physx_cuda"``.
        camera_size: ``(height, width)`` of every task camera.
        instructions: texts drawn per episode (seeded) unless the task's hooks give one.
        reward_mode: ManiSkill reward mode (``"sparse"``, ``"dense"``, ``"normalized_dense"``, ...).
        task_kwargs: extra keyword arguments for the task's constructor.
        hooks: how ``task_state`` and instructions are made; default: the registry for ``task_id``.
    """

    def __init__(
        self,
        task_id: str,
        *,
        obs_mode: str = "state",
        control_mode: str = "pd_ee_delta_pos",
        robot: str | None = None,
        num_envs: int = 1,
        sim_backend: str = "physx_cpu",
        camera_size: tuple[int, int] = (64, 64),
        instructions: Sequence[str] = ("",),
        reward_mode: str = "sparse",
        task_kwargs: Mapping[str, Any] | None = None,
        hooks: TaskHooks | None = None,
    ) -> None:
        if task_id not in REGISTERED_ENVS:
            raise ValueError(
                f"task_id={task_id!r} is not a registered ManiSkill env; expected one of {sorted(REGISTERED_ENVS)}"
            )
        if obs_mode not in OBS_MODES:
            raise ValueError(f"obs_mode={obs_mode!r}; expected one of {list(OBS_MODES)}")
        if sim_backend not in SIM_BACKENDS:
            raise ValueError(f"sim_backend={sim_backend!r}; expected one of {list(SIM_BACKENDS)}")
        if num_envs < 1 or (num_envs > 1 and sim_backend != "physx_cuda"):
            raise ValueError(
                f"num_envs={num_envs} with sim_backend={sim_backend!r}; expected num_envs=1 on the CPU "
                "simulator (use ParallelEnv for more) or num_envs>=1 with 'physx_cuda'"
            )
        if not instructions or not all(isinstance(s, str) for s in instructions):
            raise ValueError(f"instructions={instructions!r}; expected a non-empty sequence of str")
        self.task_id = task_id
        self.obs_mode = obs_mode
        self.control_mode = control_mode
        self.num_envs = num_envs
        self.camera_size = tuple(camera_size)
        self.instructions = tuple(instructions)
        self.hooks = hooks if hooks is not None else task_hooks(task_id)
        self.use_images = obs_mode in ("rgb", "rgb+state")
        self.use_task_state = obs_mode in ("state", "rgb+state")

        make_kwargs: dict[str, Any] = dict(
            obs_mode="state_dict",
            control_mode=control_mode,
            num_envs=num_envs,
            sim_backend=sim_backend,
            reward_mode=reward_mode,
            # unseeded resets draw their episode seed from the (seeded) main RNG; without this ManiSkill
            # samples them from torch's global RNG and episodes after the first are not reproducible
            enhanced_determinism=True,
            sensor_configs=dict(height=self.camera_size[0], width=self.camera_size[1]),
            **dict(task_kwargs or {}),
        )
        task_cls = REGISTERED_ENVS[task_id].cls
        # tasks with a fixed robot (PickCubeSO100-v1) take no robot_uids: check the robot afterwards
        if robot is not None and "robot_uids" in inspect.signature(task_cls.__init__).parameters:
            make_kwargs["robot_uids"] = robot
        try:
            self._gym_env = gym.make(task_id, **make_kwargs)
        except AssertionError as err:  # ManiSkill asserts on an unknown controller, listing the valid ones
            if "not in supported modes" in str(err):
                raise ValueError(f"control_mode={control_mode!r} for task {task_id}; expected: {err}") from err
            raise
        self._sim = self._gym_env.unwrapped  # ManiSkill BaseEnv: no TimeLimit / auto-reset wrappers
        if self.use_images and self._sim.backend.render_device is not None:
            # the next camera env of this process reuses the renderer instead of rebuilding it (~11 s on lavapipe)
            hold_render_context(self._sim.backend.render_device)
        if robot is not None and self._sim.agent.uid != robot:
            raise ValueError(f"robot={robot!r} for task {task_id}; this task's robot is {self._sim.agent.uid!r}")
        if not hasattr(type(self._sim.agent), "tcp_pose"):
            raise AttributeError(f"robot {type(self._sim.agent).__name__} has no tcp_pose; proprio needs it")
        batch_size = torch.Size([]) if num_envs == 1 else torch.Size([num_envs])
        super().__init__(device=self._sim.device, batch_size=batch_size)

        self._pending_seed: int | None = None
        self._instruction_rng = np.random.default_rng(0)
        self._instruction_now: list[str] = [self.instructions[0]] * num_envs
        self._images: dict[str, torch.Tensor] = {}  # camera -> uint8 [N, C, H, W], last rendered
        self._last_out: TensorDictBase | None = None  # num_envs > 1: previous output (masked envs reuse it)
        self._clipped = torch.zeros(num_envs, dtype=torch.int64, device=self.device)  # [N] this episode
        self.cameras: tuple[str, ...] = ()
        if self.use_images:
            self.cameras = tuple(self._sim.scene.sensors.keys())
            if not self.cameras:
                raise ValueError(f"obs_mode={obs_mode!r} but task {task_id} has no sensor cameras")

        obs, info = self._sim.reset(seed=0)
        self.eval_flags: tuple[str, ...] = self._eval_flags(info)
        self.eval_integers: tuple[str, ...] = self._eval_integers(info)
        self._tcp_in_extra = False  # set below, once the specs are made with the live tcp pose
        self._make_specs(obs, info)
        self._tcp_in_extra = self._extra_holds_tcp_pose(obs)
        # per-step constants (the action spec property walks the spec tree on every read)
        self._action_shape: tuple[int, ...] = tuple(self.action_spec.shape)
        self._where = f"ManiSkillEnv({task_id})"

    # --- specs -----------------------------------------------------------------------------------
    @staticmethod
    def _eval_flags(info: Mapping[str, Any]) -> tuple[str, ...]:
        """Names of the bool tensors of ``evaluate()`` other than ``success`` (published as bool flags)."""
        return tuple(
            sorted(
                k for k, v in info.items() if k != "success" and isinstance(v, torch.Tensor) and v.dtype == torch.bool
            )
        )

    @staticmethod
    def _eval_integers(info: Mapping[str, Any]) -> tuple[str, ...]:
        """Names of the integer tensors of ``evaluate()`` (published as int64 entries; ManiSkill's own
        ``elapsed_steps`` excluded)."""
        return tuple(
            sorted(
                k
                for k, v in info.items()
                if k not in MANISKILL_INFO_KEYS
                and isinstance(v, torch.Tensor)
                and v.dtype != torch.bool
                and not v.dtype.is_floating_point
                and not v.dtype.is_complex
            )
        )

    def _make_specs(self, obs: Mapping[str, Any], info: Mapping[str, Any]) -> None:
        B, dev = self.batch_size, self.device
        flag = Categorical(2, shape=(*B, 1), dtype=torch.bool, device=dev)
        obs_spec = Composite(shape=B, device=dev)
        if self.use_images:
            images = self._render()
            obs_spec[keys.IMAGES] = Composite(
                {
                    cam: Bounded(0, 255, shape=(*B, *img.shape[1:]), dtype=torch.uint8, device=dev)
                    for cam, img in images.items()
                },
                shape=B,
                device=dev,
            )
        obs_spec[keys.PROPRIO] = Unbounded(shape=(*B, self._proprio(obs).shape[-1]), device=dev)
        if self.use_task_state:
            S = self.hooks.task_state(self._sim, obs, info).shape[-1]
            obs_spec[keys.TASK_STATE] = Unbounded(shape=(*B, S), device=dev)
        obs_spec[keys.INSTRUCTION] = NonTensor(shape=B, device=dev, example_data="pick up the cube")
        obs_spec[keys.SUCCESS] = flag.clone()
        if self.eval_flags or self.eval_integers:  # omitted when the task has none (empty Composites break ParallelEnv)
            integer = Unbounded(shape=(*B, 1), dtype=torch.int64, device=dev)
            obs_spec[keys.EVAL_INFO] = Composite(
                {**{f: flag.clone() for f in self.eval_flags}, **{n: integer.clone() for n in self.eval_integers}},
                shape=B,
                device=dev,
            )
        self.observation_spec = obs_spec
        space = self._sim.single_action_space
        self.action_spec = Bounded(
            low=torch.as_tensor(space.low, dtype=torch.float32, device=dev).expand(*B, *space.shape),
            high=torch.as_tensor(space.high, dtype=torch.float32, device=dev).expand(*B, *space.shape),
            shape=(*B, *space.shape),
            dtype=torch.float32,
            device=dev,
        )
        obs_spec[SAFETY] = Composite(
            {CLIPPED_KEY[1]: Unbounded(shape=(*B, 1), dtype=torch.int64, device=dev)}, shape=B, device=dev
        )
        self._action_low = self.action_spec.space.low.reshape(-1, space.shape[-1])[0]  # [d_a]
        self._action_high = self.action_spec.space.high.reshape(-1, space.shape[-1])[0]  # [d_a]
        self.reward_spec = Unbounded(shape=(*B, 1), device=dev)
        self.done_spec = Composite(
            {k: flag.clone() for k in (keys.DONE, keys.TERMINATED, keys.TRUNCATED)}, shape=B, device=dev
        )

    # --- observation pieces ------------------------------------------------------------------------
    def _extra_holds_tcp_pose(self, obs: Mapping[str, Any]) -> bool:
        """Whether the task's ``extra`` observation carries the agent's TCP pose (``tcp_pose``, raw
        ``[N, 7]``: position then quaternion, as ManiSkill's tasks write it), checked against the live
        pose. Then :meth:`_proprio` reads the position from it instead of asking the simulator for the
        pose a second time in the same step (the same numbers; ~40 us a step on CPU)."""
        tcp = obs.get("extra", {}).get("tcp_pose")
        if not isinstance(tcp, torch.Tensor) or tcp.shape != (self.num_envs, 7):
            return False
        return bool(torch.equal(tcp[:, :3], self._sim.agent.tcp_pose.p))

    def _proprio(self, obs: Mapping[str, Any]) -> torch.Tensor:
        """Robot joint positions (gripper fingers included) and TCP position, float ``[N, dq + 3]``."""
        qpos = obs["agent"]["qpos"]  # [N, dq]
        tcp = obs["extra"]["tcp_pose"][:, :3] if self._tcp_in_extra else self._sim.agent.tcp_pose.p  # [N, 3]
        return torch.cat([qpos, tcp], dim=-1).float()

    def _render(self) -> dict[str, torch.Tensor]:
        """Render every camera, uint8 ``[N, 3, H, W]`` each (rgb only: no depth/segmentation)."""
        sim = self._sim
        for obj in sim._hidden_objects:  # e.g. goal markers, hidden from sensors as ManiSkill does
            obj.hide_visual()
        sim.scene.update_render(update_sensors=True, update_human_render_cameras=False)
        images = {}
        for cam in self.cameras:
            sensor = sim.scene.sensors[cam]
            sensor.capture()
            rgb = sensor.get_obs(rgb=True, depth=False, position=False, segmentation=False)["rgb"]
            images[cam] = rgb[..., :3].permute(0, 3, 1, 2).contiguous()  # [N, H, W, 3] -> [N, 3, H, W]
        self._images = images
        return images

    def _draw_instructions(self, env_idx: torch.Tensor | None) -> None:
        if self.hooks.instruction is not None:
            self._instruction_now = list(self.hooks.instruction(self._sim))
            return
        idx = range(self.num_envs) if env_idx is None else env_idx.tolist()
        for i in idx:
            self._instruction_now[i] = self.instructions[self._instruction_rng.integers(len(self.instructions))]

    def _out(self, tensors: dict[Any, torch.Tensor]) -> TensorDict:
        """TensorDict of batch ``self.batch_size`` from ``[N, ...]`` tensors, plus the instruction."""
        B = self.batch_size
        source: dict[str, Any] = {}
        for key, value in tensors.items():
            if not B:  # num_envs == 1: drop the env dimension (a view); with B == (N,) the shape is already right
                value = value[0]
            if isinstance(key, tuple):  # one level of nesting: images/<camera>, eval/<flag>
                source.setdefault(key[0], {})[key[1]] = value
            else:
                source[key] = value
        td = TensorDict(source, batch_size=B, device=self.device)
        if B:
            td.set(keys.INSTRUCTION, NonTensorStack(*(NonTensorData(s) for s in self._instruction_now)))
        else:  # set_non_tensor: ~2x faster than a NonTensorData in the source dict (measured)
            td.set_non_tensor(keys.INSTRUCTION, self._instruction_now[0])
        return td

    def _observe(self, obs: Mapping[str, Any], info: Mapping[str, Any], render: bool) -> dict[Any, torch.Tensor]:
        out: dict[Any, torch.Tensor] = {keys.PROPRIO: self._proprio(obs)}
        if self.use_images:
            images = self._render() if render else self._images
            for cam, img in images.items():
                out[keys.camera_key(cam)] = img
        if self.use_task_state:
            out[keys.TASK_STATE] = self.hooks.task_state(self._sim, obs, info)
        out[keys.SUCCESS] = info["success"].reshape(-1, 1).bool()
        missing = [k for k in (*self.eval_flags, *self.eval_integers) if k not in info]
        if missing:
            raise RuntimeError(
                f"task {self.task_id} evaluate() returned {sorted(info)}, without {missing}; expected the bool "
                f"flags {self.eval_flags} and integer entries {self.eval_integers} it returned at construction"
            )
        for f in self.eval_flags:
            out[keys.eval_info_key(f)] = info[f].reshape(-1, 1)
        for n in self.eval_integers:
            out[keys.eval_info_key(n)] = info[n].reshape(-1, 1).to(torch.int64)
        out[CLIPPED_KEY] = self._clipped.reshape(-1, 1).clone()
        return out

    def _clip(self, action: torch.Tensor, active: torch.Tensor | None) -> torch.Tensor:
        """``action`` [N, d_a] clipped to the action bounds; entries clipped in envs that step (``active``
        [N] bool, ``None``: all) are added to the episode's count, the first clip of an episode logged at
        DEBUG level (an evaluation warns once, with the count:
        :func:`~recast_rl.evaluation.metrics.warn_clipped_actions`)."""
        low, high = self._action_low.to(action), self._action_high.to(action)  # [d_a]
        outside = (action < low) | (action > high)  # [N, d_a]
        if active is not None:
            outside &= active.reshape(-1, 1)
        if not outside.any():
            return action
        count = outside.sum(-1)  # [N]
        first = (self._clipped == 0) & (count > 0)  # [N]
        self._clipped += count
        for i in first.nonzero().reshape(-1).tolist():
            logger.debug(
                "%s env %d: action %s is outside the action bounds low=%s high=%s: %d entries clipped (counted in "
                "%s for the episode)", self.task_id, i, action[i].tolist(),
                low.tolist(), high.tolist(), int(count[i]), CLIPPED_KEY,
            )
        return torch.maximum(torch.minimum(action, high), low)

    # --- EnvBase API -------------------------------------------------------------------------------
    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs: Any) -> TensorDictBase:
        """Reset the envs ``"_reset"`` selects (all without it).

        Keyword Args:
            options: the task's reset options, passed to ManiSkill (e.g. ``{"sequence": "T1"}``).

        ``seed=`` is refused (TypeError naming ``set_seed``), not honoured: in TorchRL seeding is
        ``env.set_seed(seed)`` then ``env.reset()``; ``set_seed`` also seeds the transforms and gives
        each ParallelEnv worker its own seed, where a reset keyword would reach every worker unchanged.
        """
        where = f"ManiSkillEnv({self.task_id})"
        check_reset_kwargs(where, kwargs, accepted=("options",))
        task_options = kwargs.get("options") or {}
        if not isinstance(task_options, Mapping) or "env_idx" in task_options:
            raise ValueError(f"{where}: reset(options={task_options!r}) is invalid: expected a dict of the task's "
                             "reset options (env_idx comes from the '_reset' mask)")
        mask = None if tensordict is None else tensordict.get(keys.RESET_MASK, None)
        mask = None if mask is None else mask.reshape(self.num_envs)  # [N]
        if mask is not None and not mask.any():  # nothing to reset: observe the current state
            info = self._sim.get_info()
            out = self._observe(self._sim.get_obs(info, unflattened=True), info, render=True)
            return self._out(out)
        env_idx = None if mask is None or mask.all() else mask.nonzero().squeeze(-1)
        options = {**task_options} if env_idx is None else {**task_options, "env_idx": env_idx}
        seed = None
        if env_idx is None:
            seed, self._pending_seed = self._pending_seed, None
        obs, info = self._sim.reset(seed=seed, options=options)
        if env_idx is None:
            self._clipped.zero_()
        else:
            self._clipped[env_idx] = 0
        self._draw_instructions(env_idx)
        out = self._observe(obs, info, render=True)
        false = torch.zeros(self.num_envs, 1, dtype=torch.bool, device=self.device)
        out.update({keys.DONE: false, keys.TERMINATED: false, keys.TRUNCATED: false})
        td = self._out(out)
        if self.num_envs > 1:
            self._last_out = td.clone()
            self._last_out.set(keys.REWARD, torch.zeros(*self.batch_size, 1, device=self.device))
        return td

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = check_action(tensordict.get(keys.ACTION, None), self._action_shape,
                              where=self._where)  # [*B, d_a], detached, finite
        action = action.reshape(self.num_envs, -1)  # [N, d_a]
        step_mask = tensordict.get(keys.STEP_MASK, None)  # bool [*B] or None (all step)
        action = self._clip(action, None if step_mask is None else step_mask.reshape(self.num_envs))
        frozen = None
        if step_mask is not None and not step_mask.all():
            frozen = (~step_mask.reshape(self.num_envs)).nonzero().squeeze(-1)  # envs that must not move
            saved = _index_state(self._sim.get_state_dict(), frozen)
        render_flag = tensordict.get(keys.RENDER_MASK, None)
        obs, reward, terminated, truncated, info = self._sim.step(action)
        if frozen is not None:
            self._sim.set_state_dict(saved, env_idx=frozen)
        done = (terminated | truncated).reshape(-1, 1)  # [N, 1]
        newly_done = done if frozen is None else done & step_mask.reshape(-1, 1)  # frozen envs stay done
        render = render_flag is None or bool(render_flag.any()) or bool(newly_done.any())
        out = self._observe(obs, info, render=self.use_images and render)
        out[keys.REWARD] = reward.reshape(-1, 1).float()
        out[keys.DONE] = done
        out[keys.TERMINATED] = terminated.reshape(-1, 1)
        out[keys.TRUNCATED] = truncated.reshape(-1, 1)
        td = self._out(out)
        if frozen is not None:  # envs that did not step report exactly what they reported before
            keep = ~step_mask.reshape(*self.batch_size)  # [*B]
            for key, old in self._last_out.exclude(keys.INSTRUCTION).items(True, True):
                new = td.get(key)
                td.set(key, torch.where(keep.reshape(*keep.shape, *([1] * (new.ndim - keep.ndim))), old, new))
            # a skipped step earns nothing (TorchRL's skip convention), not a repeat of the last reward
            td.set(keys.REWARD, torch.where(keep.reshape(*keep.shape, 1), 0.0, td.get(keys.REWARD)))
        if self.num_envs > 1:
            self._last_out = td.copy()
        return td

    def _set_seed(self, seed: int | None) -> None:
        """The next full reset reseeds ManiSkill (episode RNG) and the instruction draw with ``seed``."""
        self._pending_seed = seed
        self._instruction_rng = np.random.default_rng(seed)

    def render_frames(self) -> dict[str, torch.Tensor]:
        """Render now (e.g. for video), uint8 ``[*B, 3, H, W]`` per camera."""
        if not self.use_images:
            raise RuntimeError(f"obs_mode={self.obs_mode!r} has no cameras to render; use 'rgb' or 'rgb+state'")
        return {cam: img.reshape(*self.batch_size, *img.shape[1:]) for cam, img in self._render().items()}

    def close(self, *, raise_if_closed: bool = True) -> None:
        self._gym_env.close()
        super().close(raise_if_closed=raise_if_closed)
