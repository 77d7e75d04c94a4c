"""Roll out a checkpoint on the SO-101 (simulated or real) as in the paper's 20-trial protocol.

    python recipes/so101_rollout.py checkpoint=ckpt/buttons out=rollouts/b         # sim, 20 trials
    python recipes/so101_rollout.py checkpoint=ckpt/buttons out=rollouts/b1 env.max_episode_steps=400
    python recipes/so101_rollout.py checkpoint=ckpt/buttons out=rollouts/real backend=lerobot \\
        '+backend_kwargs={port: /dev/ttyACM0, robot_id: so101, cameras: {wrist: {index_or_path: 0}}}' \\
        instruction="press the red button" max_episode_steps=600 max_relative_target=10 watchdog_s=0.5

In sim the env is built from the env config ``env=`` (default ``SO101ButtonSequence``, the config
the SO-101 demos are collected with) through the env factory, so a checkpoint is evaluated on the
task it was trained on: task kwargs, obs_mode, camera size and (unless ``max_episode_steps=`` is given) the episode
limit come from that config, and a policy whose chunk size differs from the config's is refused.

Each trial: (hardware) the operator resets the scene and confirms; the env is reset (sim: from the
trial's seed); a TorchRL ``Collector`` runs the policy on ``SO101Env`` until the episode ends
(success in sim, the step limit, or a done from the env), one policy call per action chunk
(``ChunkedActions``), the fast state carried between calls by the policy's primer and reset to
W_0 at the trial's first call (``InitTracker``); success comes from the sim's flag or from the
operator. Every trial is appended to ``<out>/trials.jsonl`` and ``<out>/trials.csv`` (trial, seed,
success, env steps, policy calls, wall time, policy-call latency); ``video=true`` writes the camera
frames the policy saw to ``<out>/videos/trial_<k>.mp4``. See docs/so101.md ("Rollouts").
"""

from __future__ import annotations

import csv
import json
import logging
import os
import statistics
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any

import hydra
import numpy as np
import torch
from omegaconf import DictConfig, OmegaConf
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.collectors import Collector
from torchrl.envs import Compose, InitTracker, Resize, TransformedEnv

from recast_rl import keys, recipe_help
from recast_rl.envs.config import SO101_SIM, EnvConfig
from recast_rl.envs.config_groups import selected_env_config, selected_env_name
from recast_rl.envs.transforms import ChunkedActions, ChunkStepCounter
from recast_rl.sweep import check_sweep_output

logger = logging.getLogger("so101_rollout")
recipe_help.register()

#: ``success_fn(trial, rollout) -> bool``: the outcome of one trial (rollout ``[calls]``).
SuccessFn = Callable[[int, TensorDictBase], bool]
#: ``ready_fn(trial)``: returns once the scene is set up for the trial (hardware: the operator).
ReadyFn = Callable[[int], None]


@dataclass
class TrialRecord:
    """One row of the trial log."""

    trial: int
    seed: int
    instruction: str
    success: bool
    sim_success: bool | None  # the simulator's flag (None on hardware)
    env_steps: int
    policy_calls: int
    wall_s: float  # first policy call to the episode's end (the operator's time excluded)
    latency_ms_mean: float  # policy call (one chunk + the fast-state update), wall-clock
    latency_ms_p50: float
    latency_ms_max: float
    video: str | None


class TimedPolicy(TensorDictModuleBase):
    """The policy as the collector calls it, timing every call (``latencies_s``)."""

    def __init__(self, policy: TensorDictModuleBase) -> None:
        super().__init__()
        self.policy = policy
        self.in_keys = list(policy.in_keys)
        self.out_keys = list(policy.out_keys)
        self.latencies_s: list[float] = []

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        started = time.perf_counter()
        out = self.policy(tensordict)
        self.latencies_s.append(time.perf_counter() - started)
        return out


class StepRecorder:
    """An :class:`~recast_rl.envs.so101.backend.SO101Backend` that passes every call through to
    ``backend`` and records one frame per command, as LeRobot records: the observation the command
    was sent from (``proprio``, ``images/<cam>``) and the joint targets really sent (``action``,
    after the env's safety filter). Watchdog holds are commands too and are recorded.

    The collector resets the env right after an episode ends, so a reset moves the frames recorded
    so far to :meth:`pop_episode` (an empty episode, such as the one after that reset, keeps nothing).
    Its ``observe`` takes no ``render`` flag, so ``SO101Env`` renders every step: each frame has images.
    """

    def __init__(self, backend: Any) -> None:
        self.backend = backend
        self._last: Any = None  # BackendObservation the next command is sent from
        self._frames: list[tuple[Any, np.ndarray]] = []
        self._finished: list[tuple[Any, np.ndarray]] = []

    arms = property(lambda self: self.backend.arms)
    cameras = property(lambda self: self.backend.cameras)
    image_size = property(lambda self: self.backend.image_size)
    task_state_dim = property(lambda self: self.backend.task_state_dim)
    control_hz = property(lambda self: self.backend.control_hz)
    is_connected = property(lambda self: self.backend.is_connected)

    def connect(self) -> None:
        self.backend.connect()

    def disconnect(self) -> None:
        self.backend.disconnect()

    def reset(self, seed: int | None = None) -> Any:
        obs = self.backend.reset(seed=seed)
        if self._frames:
            self._finished, self._frames = self._frames, []
        self._last = obs
        return obs

    def send_action(self, joints: np.ndarray) -> np.ndarray:
        sent = self.backend.send_action(joints)
        if self._last is not None:
            self._frames.append((self._last, np.asarray(sent, dtype=np.float32).copy()))
        return sent

    def observe(self) -> Any:
        self._last = self.backend.observe()
        return self._last

    def pop_episode(self) -> TensorDict:
        """The last finished episode's frames ``[T]`` (proprio, images, action); clears it."""
        frames, self._finished = self._finished, []
        if not frames:
            raise RuntimeError("no finished episode recorded (did the trial send any command?)")
        td = TensorDict(
            {
                keys.PROPRIO: torch.as_tensor(np.stack([o.joints for o, _ in frames]), dtype=torch.float32),  # [T, D]
                keys.ACTION: torch.from_numpy(np.stack([a for _, a in frames])),  # [T, D]
            },
            batch_size=[len(frames)],
        )
        for cam in self.cameras:
            td.set(keys.camera_key(cam), torch.from_numpy(np.stack([o.images[cam] for o, _ in frames])))  # [T, 3, H, W]
        return td


def make_env(cfg: DictConfig, policy: TensorDictModuleBase) -> TransformedEnv:
    """``SO101Env`` + the deployment stack: env-step limit, chunks, InitTracker, the policy's primer.

    ``backend=sim``: the env config ``cfg.env`` (:func:`sim_env_config`) builds the simulated task
    through the env factory, as the demos were collected (``make_so101_sim_env``); ``backend=lerobot``:
    the real arm from ``cfg.backend_kwargs``. The recipe's safety options apply to both. With
    ``cfg.record_lerobot`` the backend is wrapped in a :class:`StepRecorder` (``env.base_env.backend``)."""
    limits = OmegaConf.to_container(cfg.joint_limits, resolve=True) if cfg.joint_limits else None
    relative = cfg.max_relative_target
    if isinstance(relative, DictConfig):
        relative = OmegaConf.to_container(relative, resolve=True)
    safety = {
        "max_relative_target": relative,
        "joint_limits": {k: tuple(v) for k, v in limits.items()} if limits else None,
        "watchdog_s": cfg.watchdog_s,
    }
    wrap = StepRecorder if cfg.record_lerobot else None
    from recast_rl.envs.factory import require_policy_observation_widths

    env_cfg = sim_env_config(cfg, policy) if cfg.backend == "sim" else None
    max_steps = episode_steps(cfg, env_cfg)  # checked before a real arm is connected
    if env_cfg is not None:
        from recast_rl.envs.factory import make_so101_sim_env

        base = make_so101_sim_env(env_cfg, wrap_backend=wrap, **safety)
    else:
        base = make_hardware_env(cfg, wrap, safety)
    transforms = [ChunkStepCounter(max_steps=max_steps), ChunkedActions(max_episode_steps=max_steps)]
    resize = policy_image_resize(policy, base)
    if resize is not None:
        transforms.append(resize)
    transforms += [InitTracker(), policy.make_tensordict_primer()]
    env = TransformedEnv(base, Compose(*transforms))
    try:  # the checkpoint against the arm, as evaluate.py does, before the first trial (nothing has moved)
        require_policy_observation_widths(env, policy)
    except ValueError as e:
        env.close()  # SO101Env.close: torque released, disconnected
        raise ValueError(f"checkpoint={cfg.checkpoint!r} does not fit this arm: {e}") from e
    return env


def sim_env_config(cfg: DictConfig, policy: TensorDictModuleBase) -> EnvConfig:
    """The env config of a sim rollout, ``cfg.env`` (``env=NAME``, ``env.FIELD=VALUE``), checked:
    backend ``so101_sim``, the policy's chunk size, and no sim task options given elsewhere."""
    from recast_rl.envs.factory import require_policy_chunk_size

    name = selected_env_name()
    if cfg.backend_kwargs:
        raise ValueError(
            f"backend_kwargs={OmegaConf.to_container(cfg.backend_kwargs)} given with backend=sim; the simulated "
            f"task is built from the env config env={name}: set task options in that config's task_kwargs "
            "(env.task_kwargs.KEY=VALUE, or env= another config); backend_kwargs is for backend=lerobot"
        )
    if cfg.instruction:
        raise ValueError(
            f"instruction={cfg.instruction!r} given with backend=sim; the fallback instruction is the env "
            f"config's instructions[0] (env={name}) and the SO-101 tasks write their own"
        )
    env_cfg = selected_env_config(cfg)
    if env_cfg.backend != SO101_SIM:
        raise ValueError(
            f"env={name} has backend={env_cfg.backend!r}; backend=sim rolls out on SO101Env and needs an "
            f"env config with backend {SO101_SIM!r} (e.g. env=SO101ButtonSequence)"
        )
    require_policy_chunk_size(env_cfg, policy)
    return env_cfg


def make_hardware_env(cfg: DictConfig, wrap: Callable[[Any], Any] | None, safety: dict[str, Any]) -> Any:
    """``SO101Env`` over the real arm (``cfg.backend``, ``cfg.backend_kwargs``)."""
    from recast_rl.envs.so101.env import SO101Env, make_backend

    backend_kwargs = OmegaConf.to_container(cfg.backend_kwargs, resolve=True) if cfg.backend_kwargs else {}
    if backend_kwargs.get("cameras"):
        backend_kwargs["cameras"] = camera_configs(backend_kwargs["cameras"])
    backend = make_backend(cfg.backend, **backend_kwargs)
    return SO101Env(wrap(backend) if wrap is not None else backend, instruction=cfg.instruction, **safety)


def episode_steps(cfg: DictConfig, env_cfg: EnvConfig | None) -> int:
    """``cfg.max_episode_steps``, or the env config's when null (sim); hardware has no default."""
    if cfg.max_episode_steps is not None:
        return cfg.max_episode_steps
    if env_cfg is None:
        raise ValueError(
            f"max_episode_steps=null with backend={cfg.backend!r}; only backend=sim takes the env config's "
            "limit: give the trial's env steps on hardware (e.g. max_episode_steps=600 at 30 Hz)"
        )
    return env_cfg.max_episode_steps


def policy_image_resize(policy: TensorDictModuleBase, env: Any) -> Resize | None:
    """TorchRL's ``Resize`` (bilinear, antialiased, uint8 kept: the LeRobot importer's resize) from the
    cameras' size to the policy's, once per policy call; ``None`` when they agree. Cameras the policy
    reads must exist."""
    encoder = policy.encoder
    if not encoder.cameras:
        return None
    missing = [c for c in encoder.cameras if c not in env.backend.cameras]
    if missing:
        raise ValueError(
            f"the policy reads cameras {list(encoder.cameras)}; the backend has {list(env.backend.cameras)}"
        )
    height, width = encoder.image_size
    if tuple(env.backend.image_size) == (height, width):
        return None
    logger.info("resizing camera images %s -> %s for the policy", tuple(env.backend.image_size), (height, width))
    # torchrl's Resize(w, h) passes [w, h] to torchvision's resize, whose size is [H, W]
    return Resize(height, width, in_keys=[keys.camera_key(c) for c in encoder.cameras])


def camera_configs(spec: dict) -> dict:
    """LeRobot camera configs from plain dicts (the command line): ``{name: {index_or_path: 0, ...}}``
    becomes ``{name: OpenCVCameraConfig(...)}``; per-arm nesting (``{"left": {...}}``) is kept."""
    from lerobot.cameras.opencv import OpenCVCameraConfig

    out = {}
    for name, value in spec.items():
        if not isinstance(value, dict):
            out[name] = value  # already a CameraConfig
        elif "index_or_path" in value:
            out[name] = OpenCVCameraConfig(**value)
        else:
            out[name] = camera_configs(value)
    return out


def sim_success(trial: int, rollout: TensorDictBase) -> bool:
    """The simulator's verdict: the success flag at any env step of the trial."""
    return bool(rollout.get(("next", keys.SUCCESS)).any())


def operator_success(trial: int, rollout: TensorDictBase) -> bool:
    """Ask the operator at the terminal (hardware); only ``main`` uses it, never the tests."""
    while True:
        answer = input(f"trial {trial}: success? [y/n] ").strip().lower()
        if answer in ("y", "n"):
            return answer == "y"


def operator_ready(trial: int) -> None:
    input(f"trial {trial}: set up the scene, then press Enter to start ")


def run_trial(
    env: TransformedEnv,
    policy: TimedPolicy,
    trial: int,
    seed: int,
    *,
    success_fn: SuccessFn,
    ready_fn: ReadyFn | None = None,
    sim: bool = True,
) -> tuple[TrialRecord, TensorDictBase]:
    """One trial: reset (from ``seed``), collect one whole episode, judge it. Returns the record and
    the rollout ``[calls]`` (one row per policy call)."""
    if ready_fn is not None:
        ready_fn(trial)
    env.set_seed(seed)  # SO101Env: the next reset starts from this seed (sim scenes)
    policy.latencies_s.clear()
    collector = Collector(env, policy, frames_per_batch=1, trajs_per_batch=1, traj_format="cat", total_frames=-1)
    started = time.perf_counter()
    try:
        rollout = next(iter(collector))  # [calls]: one complete episode, reset at its start
    finally:
        collector.shutdown(close_env=False)
    wall_s = time.perf_counter() - started
    rollout = rollout.reshape(-1)
    flags = rollout.get(("next", keys.SUCCESS))  # [calls, 1]
    if len(policy.latencies_s) != rollout.shape[0]:
        raise RuntimeError(f"timed {len(policy.latencies_s)} policy calls for a rollout of {rollout.shape[0]} calls")
    latencies_ms = [1000.0 * s for s in policy.latencies_s]
    record = TrialRecord(
        trial=trial,
        seed=seed,
        instruction=str(rollout[0].get_non_tensor(keys.INSTRUCTION)),
        success=bool(success_fn(trial, rollout)),
        sim_success=bool(flags.any()) if sim else None,
        env_steps=int(rollout.get(("next", keys.STEP_COUNT))[-1]),
        policy_calls=rollout.shape[0],
        wall_s=wall_s,
        latency_ms_mean=statistics.fmean(latencies_ms),
        latency_ms_p50=statistics.median(latencies_ms),
        latency_ms_max=max(latencies_ms),
        video=None,
    )
    return record, rollout


class TrialLog:
    """Appends trial records to ``trials.jsonl`` and ``trials.csv`` (flushed and fsync'ed per trial).

    Constructing it only checks that ``out`` holds no earlier log; ``out`` and the files are created with
    the first record, so a run refused before its first trial (a checkpoint that does not fit the arm)
    leaves ``out`` as it was and the rerun is not refused."""

    def __init__(self, out: str | os.PathLike) -> None:
        self.out = Path(out)
        self.jsonl = self.out / "trials.jsonl"
        self.csv = self.out / "trials.csv"
        for file in (self.jsonl, self.csv):
            if file.exists():
                raise FileExistsError(f"{file} exists: write each rollout run to a new out= directory")
        self._columns = [f.name for f in fields(TrialRecord)]
        self._started = False

    def append(self, record: TrialRecord) -> None:
        if not self._started:
            self.out.mkdir(parents=True, exist_ok=True)
            self._write(self.csv, ",".join(self._columns) + "\n")
            self._started = True
        row = asdict(record)
        self._write(self.jsonl, json.dumps(row) + "\n")
        with open(self.csv, "a", newline="") as f:
            csv.DictWriter(f, fieldnames=self._columns).writerow(row)
            f.flush()
            os.fsync(f.fileno())

    @staticmethod
    def _write(file: Path, text: str) -> None:
        with open(file, "a") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())


def write_video(rollout: TensorDictBase, camera: str, path: Path, fps: int) -> Path:
    from recast_rl.envs.video import write_rollout_mp4

    return write_rollout_mp4(rollout, camera, path, fps=fps)


def run_trials(
    cfg: DictConfig,
    policy: TensorDictModuleBase,
    *,
    success_fn: SuccessFn | None = None,
    ready_fn: ReadyFn | None = None,
    progress: Callable[[TrialRecord], None] | None = None,
) -> list[TrialRecord]:
    """Every trial of ``cfg`` on a fresh env stack; the env is closed (torque released) at the end.

    ``success_fn`` defaults to the simulator's flag (``sim_success``) and must be given on
    hardware, where the env has no success signal.
    """
    if cfg.trials < 1:
        raise ValueError(f"trials={cfg.trials}; expected >= 1")
    if success_fn is None:
        if cfg.backend != "sim":
            raise ValueError(
                f"backend={cfg.backend!r} reports no task success; pass success_fn (the recipe asks the operator)"
            )
        success_fn = sim_success
    episode_steps(cfg, sim_env_config(cfg, policy) if cfg.backend == "sim" else None)  # refused before any file
    log = TrialLog(cfg.out)
    lerobot_root = log.out / "lerobot"
    if cfg.record_lerobot and lerobot_root.exists():
        raise FileExistsError(f"{lerobot_root} exists: write each rollout run to a new out= directory")
    timed = TimedPolicy(policy)
    records: list[TrialRecord] = []
    recorded: list[tuple[TensorDict, str]] = []
    env = make_env(cfg, policy)
    try:
        cameras = env.base_env.backend.cameras
        camera = cfg.video_camera or (cameras[0] if cameras else None)
        if cfg.video and camera not in cameras:
            raise ValueError(f"video_camera={camera!r}; the backend's cameras are {list(cameras)}")
        fps = max(1, round(env.base_env.backend.control_hz / policy.config.expert.chunk_size))
        for trial in range(cfg.trials):
            record, rollout = run_trial(
                env, timed, trial, cfg.seed + trial, success_fn=success_fn, ready_fn=ready_fn, sim=cfg.backend == "sim"
            )
            if cfg.video:
                path = write_video(rollout, camera, log.out / "videos" / f"trial_{trial:03d}.mp4", fps)
                record.video = str(path.relative_to(log.out))
            log.append(record)
            records.append(record)
            if cfg.record_lerobot:
                recorded.append((env.base_env.backend.pop_episode(), record.instruction))
            if progress is not None:
                progress(record)
        control_hz = env.base_env.backend.control_hz
        two_arms = len(env.base_env.backend.arms) == 2
    finally:
        env.close()  # SO101Env.close: watchdog stopped, torque released, disconnected
    if cfg.record_lerobot:
        from recast_rl.data.lerobot_export import export_lerobot_dataset

        export_lerobot_dataset(
            recorded,
            lerobot_root,
            fps=round(control_hz),
            robot_type="bi_so_follower" if two_arms else "so101_follower",
        )
    return records


@hydra.main(config_path="configs", config_name="so101_rollout", version_base=None)
def main(cfg: DictConfig) -> None:
    logging.basicConfig(level=cfg.log_level, format="%(asctime)s %(name)s %(levelname)s %(message)s", force=True)
    from tqdm import tqdm

    from recast_rl.checkpoint import load_policy

    check_sweep_output(cfg, "out")
    torch.manual_seed(cfg.seed)
    if cfg.torch_threads is not None:
        torch.set_num_threads(cfg.torch_threads)
    policy = load_policy(cfg.checkpoint, use_ema=cfg.use_ema, device=cfg.device)
    hardware = cfg.backend != "sim"
    bar = tqdm(total=cfg.trials, unit="trial")
    successes = 0

    def progress(record: TrialRecord) -> None:
        nonlocal successes
        successes += record.success
        bar.update(1)
        bar.set_postfix(success=f"{successes}/{record.trial + 1}", latency_ms=f"{record.latency_ms_mean:.0f}")

    with torch.no_grad():
        records = run_trials(
            cfg,
            policy,
            success_fn=operator_success if hardware else None,
            ready_fn=operator_ready if hardware else None,
            progress=progress,
        )
    bar.close()
    latency = statistics.fmean(r.latency_ms_mean for r in records)
    logger.info(
        "%d/%d trials succeeded; mean policy-call latency %.1f ms; log: %s",
        sum(r.success for r in records),
        len(records),
        latency,
        Path(cfg.out) / "trials.jsonl",
    )


if __name__ == "__main__":
    main()
