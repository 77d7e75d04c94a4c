"""Environment configs: one dataclass, one YAML per environment in the top-level ``envs/`` folder.

``load_env_config("PickCube")`` reads ``envs/PickCube.yaml``; recipes select it with ``env=PickCube``
(``envs=[PickCube,PushCube]`` for several), a Hydra config group (:mod:`recast_rl.envs.config_groups`).
The package reads the folder as ``recast_rl/configs/env`` (a link in the source tree, a copy in the wheel).
Every length is in env steps (one ManiSkill control step); a policy call runs ``chunk_size`` of them.

``backend`` picks the TorchRL env: ``physx_cpu`` / ``physx_cuda`` build a
:class:`~recast_rl.envs.maniskill.ManiSkillEnv`; ``so101_sim`` builds an
:class:`~recast_rl.envs.so101.env.SO101Env` over the simulated SO-101 (LeRobot units, as the real arm);
``lerobot`` names the real arm, whose connection (port, cameras) no env config holds: its env is built
by the caller and handed to ``make_env(cfg, base_env=...)`` (``recipes/so101_rollout.py``).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from recast_rl.core.validation import is_positive_int, require

#: the recipes' Hydra search path (``pkg://recast_rl.configs``): ``env/`` (the env configs) and ``recipes/``
#: (the recipe configs); in the source tree both are links to the top-level ``envs/`` and ``recipes/configs/``
CONFIGS_DIR = Path(__file__).resolve().parents[1] / "configs"
ENVS_DIR = CONFIGS_DIR / "env"
OBS_MODES: tuple[str, ...] = ("state", "rgb", "rgb+state")
SO101_SIM = "so101_sim"
SO101_REAL = "lerobot"
#: the backends that put SO101Env at the base of the stack
SO101_BACKENDS: tuple[str, ...] = (SO101_SIM, SO101_REAL)
#: low-dim observations ``pad_to`` may widen
PADDABLE: tuple[str, ...] = ("proprio", "task_state")
BACKENDS: tuple[str, ...] = ("physx_cpu", "physx_cuda", *SO101_BACKENDS)
#: what an SO-101 config must say (SO101Env's fixed robot, controller and reward)
SO101_SIM_FIXED: dict[str, str] = {"robot": "so101", "control_mode": "pd_joint_pos", "reward_mode": "sparse"}
#: list-typed fields and what their entries are (a str in their place is refused, not split into letters)
LIST_FIELDS: dict[str, str] = {"camera_size": "[height, width]", "instructions": "of str, e.g. ['push the cube']"}
#: mapping-typed fields
MAPPING_FIELDS: tuple[str, ...] = ("task_kwargs", "pad_to", "pad_offset")
#: how a policy call's H actions run: TorchRL's MultiAction over the one-step env, or inside the env
CHUNKS_IN_TRANSFORM, CHUNKS_IN_ENV = "transform", "env"
CHUNK_EXECUTIONS: tuple[str, ...] = (CHUNKS_IN_TRANSFORM, CHUNKS_IN_ENV)


@dataclass
class EnvConfig:
    """One environment: what to simulate, how the policy sees and drives it."""

    task_id: str
    """Registered ManiSkill env id, e.g. ``"PickCube-v1"`` or ``"ButtonSequence-v1"``."""
    name: str = ""
    """Config name (the YAML's file stem); informational."""
    robot: str = "panda"
    """ManiSkill robot uid (``"panda"``, ``"so100"``)."""
    backend: str = "physx_cpu"
    """``"physx_cpu"`` (ManiSkillEnv, one env per process), ``"physx_cuda"`` (ManiSkillEnv, ``num_envs``
    per GPU) or ``"so101_sim"`` (SO101Env over SO101SimBackend on the CPU simulator: proprio and
    action in LeRobot units [6], camera ``wrist``, the task's own instruction) or ``"lerobot"`` (SO101Env
    over the real arm; built by the caller: ``make_env(cfg, base_env=...)``)."""
    num_envs: int = 1
    """Parallel envs inside one simulator; > 1 only with ``physx_cuda``."""
    obs_mode: str = "state"
    """``"state"``, ``"rgb"`` or ``"rgb+state"``."""
    control_mode: str = "pd_ee_delta_pos"
    """ManiSkill controller of the robot."""
    chunk_size: int = 8
    """H: env steps per policy call (actions ``[.., H, d_a]``)."""
    chunk_execution: str = CHUNKS_IN_TRANSFORM
    """How one policy call's H actions run. ``"transform"``: TorchRL's MultiAction over the one-step env
    (``ChunkStepCounter`` + ``ChunkedActions``), every backend. ``"env"``: inside the env
    (:class:`~recast_rl.envs.chunked_maniskill.ChunkedManiSkillEnv`, the same outputs with TorchRL's
    per-step machinery paid once per call instead of once per env step); ``physx_cpu`` / ``physx_cuda``
    with ``num_envs: 1`` only."""
    max_episode_steps: int = 100
    """Episode limit in env steps (ChunkStepCounter truncates, or ChunkedManiSkillEnv with ``chunk_execution: env``)."""
    camera_size: tuple[int, int] = (64, 64)
    """(height, width) of every camera."""
    instructions: tuple[str, ...] = ("",)
    """Texts an episode's instruction is drawn from (tasks may give their own)."""
    reward_mode: str = "sparse"
    """ManiSkill reward mode."""
    task_kwargs: dict[str, Any] = field(default_factory=dict)
    """Extra keyword arguments of the task constructor."""
    pad_to: dict[str, int] = field(default_factory=dict)
    """Zero-pad low-dim observations to these widths, e.g. ``{"task_state": 32}``: what
    ``collect_demos pad_to=...`` did to a multi-task store, so a policy trained on it sees the same widths."""
    privileged_progress: bool = False
    """Button tasks only: the task state also holds the task's progress (one-hot of the correct presses
    so far, and whether the arm is on its way back from the last of them: ``ButtonTaskEnv.returning``). The
    privileged "oracle" arm's env; a leak the whitelist forbids, so off everywhere else."""
    pad_offset: dict[str, int] = field(default_factory=dict)
    """First padded column of each ``pad_to`` field (default 0). Tasks whose ``task_state`` means different
    things (PushCube's poses, the button tasks' layout) take disjoint columns, so no column mixes meanings
    and the normalisation statistics of one task do not squash another's."""

    def __post_init__(self) -> None:
        for name, expected in LIST_FIELDS.items():  # a str is iterable: "push the cube" became one-letter texts
            value = getattr(self, name)
            is_list = isinstance(value, Sequence) and not isinstance(value, (str, bytes))
            _expect(is_list, name, value, f"a list ({expected}), not a {type(value).__name__}")
        for name in MAPPING_FIELDS:
            value = getattr(self, name)
            _expect(isinstance(value, Mapping), name, value, f"a mapping, not a {type(value).__name__}")
        self.camera_size = tuple(self.camera_size)
        self.instructions = tuple(self.instructions)
        _expect(isinstance(self.task_id, str) and bool(self.task_id), "task_id", self.task_id, "a non-empty env id")
        _expect(self.backend in BACKENDS, "backend", self.backend, f"one of {list(BACKENDS)}")
        _expect(self.obs_mode in OBS_MODES, "obs_mode", self.obs_mode, f"one of {list(OBS_MODES)}")
        _expect(is_positive_int(self.num_envs), "num_envs", self.num_envs, "an int >= 1")
        _expect(
            self.num_envs == 1 or self.backend == "physx_cuda",
            "num_envs",
            self.num_envs,
            "1 with backend 'physx_cpu' (use parallel workers instead) or backend 'physx_cuda'",
        )
        _expect(is_positive_int(self.chunk_size), "chunk_size", self.chunk_size, "an int >= 1")
        _expect(self.chunk_execution in CHUNK_EXECUTIONS, "chunk_execution", self.chunk_execution,
                f"one of {list(CHUNK_EXECUTIONS)}")
        if self.chunk_execution == CHUNKS_IN_ENV:
            _expect(self.backend not in SO101_BACKENDS and self.num_envs == 1, "chunk_execution",
                    self.chunk_execution, f"{CHUNKS_IN_TRANSFORM!r} with backend {self.backend!r} and num_envs="
                    f"{self.num_envs} (chunks inside the env need a ManiSkill backend with num_envs 1)")
        _expect(is_positive_int(self.max_episode_steps), "max_episode_steps", self.max_episode_steps, "an int >= 1")
        _expect(
            len(self.camera_size) == 2 and all(is_positive_int(s) for s in self.camera_size),
            "camera_size",
            self.camera_size,
            "two ints >= 1 (height, width)",
        )
        _expect(
            len(self.instructions) > 0 and all(isinstance(s, str) for s in self.instructions),
            "instructions",
            self.instructions,
            "a non-empty list of str",
        )
        _expect(isinstance(self.control_mode, str), "control_mode", self.control_mode, "a str")
        _expect(isinstance(self.task_kwargs, dict), "task_kwargs", self.task_kwargs, "a mapping")
        task_chunk = self.task_kwargs.get("chunk_size", self.chunk_size)
        _expect(  # the factory passes chunk_size to the tasks timed in policy calls; an old YAML's copy must agree
            task_chunk == self.chunk_size,
            "task_kwargs['chunk_size']",
            task_chunk,
            f"EnvConfig.chunk_size={self.chunk_size} (the task's success hold is counted in the policy's calls "
            "of chunk_size env steps; drop task_kwargs['chunk_size']: the env factory passes chunk_size to the task)",
        )
        _expect(isinstance(self.privileged_progress, bool), "privileged_progress", self.privileged_progress,
                "true or false")
        if self.privileged_progress:
            _expect("privileged_progress" not in self.task_kwargs, "task_kwargs", self.task_kwargs,
                    "no 'privileged_progress' key (set EnvConfig.privileged_progress instead)")
            _expect(self.backend not in SO101_BACKENDS, "privileged_progress", self.privileged_progress,
                    f"false with backend {self.backend!r} (the oracle arm runs the Panda button tasks)")
        self.pad_to = dict(self.pad_to)
        _expect(
            set(self.pad_to) <= set(PADDABLE) and all(is_positive_int(w) for w in self.pad_to.values()),
            "pad_to",
            self.pad_to,
            f"a mapping from {list(PADDABLE)} to ints >= 1",
        )
        self.pad_offset = dict(self.pad_offset)
        _expect(
            set(self.pad_offset) <= set(self.pad_to)
            and all(type(o) is int and 0 <= o < self.pad_to[k] for k, o in self.pad_offset.items()),
            "pad_offset",
            self.pad_offset,
            f"a mapping from fields of pad_to ({sorted(self.pad_to)}) to ints in [0, width)",
        )
        if self.backend in SO101_BACKENDS:
            for name, fixed in SO101_SIM_FIXED.items():
                value = getattr(self, name)
                _expect(value == fixed, name, value, f"{fixed!r} with backend {self.backend!r}")
            _expect(
                len(self.instructions) == 1,
                "instructions",
                self.instructions,
                f"one text with backend {self.backend!r} (SO101Env's fallback; the SO-101 tasks write their own)",
            )

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> EnvConfig:
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - names)
        if unknown:
            raise ValueError(f"unknown EnvConfig fields {unknown}; expected fields among {sorted(names)}")
        return cls(**data)


def _expect(ok: bool, name: str, value: Any, expected: str) -> None:
    require(ok, f"EnvConfig.{name}", value, expected)


def available_env_configs(envs_dir: Path = ENVS_DIR) -> list[str]:
    """Names of the shipped env configs (``envs/*.yaml`` stems)."""
    return sorted(p.stem for p in envs_dir.glob("*.yaml"))


def read_env_fields(name: str | Path, envs_dir: Path = ENVS_DIR) -> dict[str, Any]:
    """The fields of ``envs/<name>.yaml`` (or of a path to a YAML file), ``name`` set to the file stem."""
    path = Path(name)
    if path.suffix not in (".yaml", ".yml"):
        path = envs_dir / f"{name}.yaml"
    if not path.is_file():
        raise FileNotFoundError(
            f"env config {name!r} not found at {path}; available: {available_env_configs(envs_dir)}"
        )
    data = yaml.safe_load(path.read_text()) or {}
    if not isinstance(data, dict):
        raise ValueError(f"{path} holds a {type(data).__name__}; expected a mapping of EnvConfig fields")
    return {"name": path.stem, **data}


def load_env_config(name: str | Path, overrides: dict[str, Any] | None = None, envs_dir: Path = ENVS_DIR) -> EnvConfig:
    """Load ``envs/<name>.yaml`` (or a path to a YAML file), then apply ``overrides``."""
    return EnvConfig.from_dict({**read_env_fields(name, envs_dir), **(overrides or {})})


def env_configs_from_fields(fields: Mapping[str, Mapping[str, Any]], overrides: Mapping[str, Any] | None = None,
                            task_overrides: Mapping[str, Mapping[str, Any]] | None = None) -> dict[str, EnvConfig]:
    """``{name: config}`` from each env's fields, with ``overrides`` (every env), then
    ``task_overrides[name]`` (that env only, e.g. its ``pad_offset``) on top. A mapping field is merged key by
    key into the env's own (``{"task_kwargs": {"program_in_state": False}}`` keeps T1's ``sequence``), as a
    Hydra override ``++envs.T1.task_kwargs.program_in_state=false`` does."""
    task_overrides = dict(task_overrides or {})
    unknown = sorted(set(task_overrides) - set(fields))
    if unknown:
        raise ValueError(f"task_overrides names {unknown}, which are not among the tasks {list(fields)}")
    return {str(n): EnvConfig.from_dict(_merged(_merged(dict(f), overrides or {}), task_overrides.get(n) or {}))
            for n, f in fields.items()}


def _merged(base: Mapping[str, Any], top: Mapping[str, Any]) -> dict[str, Any]:
    """``base`` with ``top``'s entries on top, mappings merged recursively."""
    out = dict(base)
    for key, value in top.items():
        out[key] = _merged(out[key], value) if isinstance(value, Mapping) and isinstance(out.get(key), Mapping) \
            else value
    return out


def load_env_configs(names: Iterable[str], overrides: Mapping[str, Any] | None = None,
                     task_overrides: Mapping[str, Mapping[str, Any]] | None = None) -> dict[str, EnvConfig]:
    """``{name: config}``: each ``envs/<name>.yaml`` with ``overrides`` (every task), then
    ``task_overrides[name]`` (that task only, e.g. its ``pad_offset``) on top."""
    return env_configs_from_fields({str(n): read_env_fields(str(n)) for n in names}, overrides, task_overrides)
