"""Roll out a checkpoint on the SO-101 (simulated or real) as in the paper's 20-trial protocol.

    python recipes/so101_rollout.py checkpoint=ckpt/buttons out_dir=rollouts/b         # sim, 20 trials
    python recipes/so101_rollout.py checkpoint=ckpt/buttons out_dir=rollouts/b1 env.max_episode_steps=400
    python recipes/so101_rollout.py checkpoint=ckpt/buttons out_dir=rollouts/real backend=lerobot \\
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
operator. Every trial is appended to ``<out_dir>/trials.jsonl`` and ``<out_dir>/trials.csv`` (trial, seed,
success, env steps, policy calls, wall time, policy-call latency); ``video=true`` writes the camera
frames the policy saw to ``<out_dir>/videos/trial_<k>.mp4``. See docs/so101.md ("Rollouts").

The trial machinery is library code: :mod:`recast_rl.evaluation.trials` (``run_trial``, ``TrialLog``,
``TimedPolicy``) and :class:`~recast_rl.envs.so101.recorder.StepRecorder`; this recipe turns its config
into an env stack (``make_env`` with the SO-101 base env) and runs the trials.
"""

from __future__ import annotations

import functools
import logging
import statistics
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from typing import Any

import hydra
import torch
from omegaconf import DictConfig, OmegaConf
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.envs import Resize, TransformedEnv

from recast_rl import keys
from recast_rl.cli import recipe_help
from recast_rl.cli.sweep import check_sweep_output
from recast_rl.envs.config import SO101_REAL, SO101_SIM, EnvConfig
from recast_rl.envs.config_groups import selected_env_config, selected_env_name
from recast_rl.envs.so101.recorder import StepRecorder
from recast_rl.evaluation.trials import (
    ReadyFn,
    SuccessFn,
    TimedPolicy,
    TrialLog,
    TrialRecord,
    run_trial,
    sim_success,
)
from recast_rl.recipes.schemas import check_recipe_options

logger = logging.getLogger("so101_rollout")
recipe_help.register()


def safety_options(cfg: DictConfig) -> dict[str, Any]:
    """SO101Env's safety options from the recipe config (the same for the simulator and the real arm)."""
    limits = OmegaConf.to_container(cfg.joint_limits, resolve=True) if cfg.joint_limits else None
    relative = cfg.max_relative_target
    if isinstance(relative, DictConfig):
        relative = OmegaConf.to_container(relative, resolve=True)
    return {
        "max_relative_target": relative,
        "joint_limits": {k: tuple(v) for k, v in limits.items()} if limits else None,
        "watchdog_s": cfg.watchdog_s,
    }


def make_rollout_env(cfg: DictConfig, policy: TensorDictModuleBase) -> TransformedEnv:
    """``SO101Env`` + the deployment stack of :func:`~recast_rl.envs.factory.make_env` (env-step limit,
    chunks, InitTracker), a ``Resize`` to the policy's image size where the cameras differ, the policy's primer.

    ``backend=sim``: the env config ``cfg.env`` (:func:`sim_env_config`) builds the simulated task
    through the env factory, as the demos were collected (``make_so101_sim_env``); ``backend=lerobot``:
    the real arm from ``cfg.backend_kwargs`` (:func:`hardware_env_config`). The recipe's safety options
    apply to both. With ``cfg.record_lerobot`` the backend is wrapped in a :class:`StepRecorder`
    (``env.base_env.backend``)."""
    from recast_rl.envs.factory import attach_policy, make_env, make_so101_sim_env

    wrap = StepRecorder if cfg.record_lerobot else None
    env_cfg = rollout_env_config(cfg, policy)  # checked before a real arm is connected
    if cfg.backend == "sim":
        base_env = functools.partial(make_so101_sim_env, wrap_backend=wrap, **safety_options(cfg))
    else:
        base_env = functools.partial(make_hardware_env, cfg, wrap)
    env = make_env(env_cfg, base_env=base_env)
    try:  # the checkpoint against the arm, as evaluate.py does, before the first trial (nothing has moved)
        resize = policy_image_resize(policy, env.base_env)
        if resize is not None:
            env.append_transform(resize)
        attach_policy(env, env_cfg, policy)
    except ValueError as e:
        env.close()  # SO101Env.close: torque released, disconnected
        raise ValueError(f"checkpoint={cfg.checkpoint!r} does not fit this arm: {e}") from e
    return env


def rollout_env_config(cfg: DictConfig, policy: TensorDictModuleBase) -> EnvConfig:
    """The env config of the rollout: :func:`sim_env_config` in sim, :func:`hardware_env_config` on the
    real arm; ``max_episode_steps=`` (when given) replaces its episode limit."""
    if cfg.backend == "sim":
        env_cfg = sim_env_config(cfg, policy)
        return env_cfg if cfg.max_episode_steps is None else replace(env_cfg, max_episode_steps=cfg.max_episode_steps)
    return hardware_env_config(cfg, policy)


def hardware_env_config(cfg: DictConfig, policy: TensorDictModuleBase) -> EnvConfig:
    """The real arm's env config (backend ``lerobot``): the policy's chunk size, the trial's
    ``max_episode_steps`` (required: hardware has no default) and the operator's ``instruction``."""
    if cfg.max_episode_steps is None:
        raise ValueError(
            f"max_episode_steps=null with backend={cfg.backend!r}; only backend=sim takes the env config's "
            "limit: give the trial's env steps on hardware (e.g. max_episode_steps=600 at 30 Hz)"
        )
    return EnvConfig(task_id="SO101Real", name=str(cfg.backend), robot="so101", backend=SO101_REAL,
                     obs_mode="rgb", control_mode="pd_joint_pos", chunk_size=policy.config.expert.chunk_size,
                     max_episode_steps=cfg.max_episode_steps, instructions=(str(cfg.instruction),))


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


def make_hardware_env(cfg: DictConfig, wrap: Callable[[Any], Any] | None, env_cfg: EnvConfig) -> Any:
    """``SO101Env`` over the real arm (``cfg.backend``, ``cfg.backend_kwargs``), the base env of
    :func:`make_rollout_env` (``env_cfg``: :func:`hardware_env_config`)."""
    from recast_rl.envs.so101.env import SO101Env, make_backend

    backend_kwargs = OmegaConf.to_container(cfg.backend_kwargs, resolve=True) if cfg.backend_kwargs else {}
    if backend_kwargs.get("cameras"):
        backend_kwargs["cameras"] = camera_configs(backend_kwargs["cameras"])
    backend = make_backend(cfg.backend, **backend_kwargs)
    return SO101Env(wrap(backend) if wrap is not None else backend, instruction=env_cfg.instructions[0],
                    **safety_options(cfg))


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


def operator_success(trial: int, rollout: TensorDictBase) -> bool:
    """Ask the operator at the terminal (hardware); only ``main`` uses it, never the tests."""
    while True:
        answer = input(f"trial {trial}: success? [y/n] ").strip().lower()
        if answer in ("y", "n"):
            return answer == "y"


def operator_ready(trial: int) -> None:
    input(f"trial {trial}: set up the scene, then press Enter to start ")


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
    rollout_env_config(cfg, policy)  # refused before any file
    log = TrialLog(cfg.out_dir)
    lerobot_root = log.out / "lerobot"
    if cfg.record_lerobot and lerobot_root.exists():
        raise FileExistsError(f"{lerobot_root} exists: write each rollout run to a new out_dir=")
    timed = TimedPolicy(policy)
    records: list[TrialRecord] = []
    recorded: list[tuple[TensorDict, str]] = []
    env = make_rollout_env(cfg, policy)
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
    check_recipe_options(cfg, "so101_rollout")  # every option's type and range, before anything is written
    logging.basicConfig(level=cfg.log_level, format="%(asctime)s %(name)s %(levelname)s %(message)s", force=True)
    check_sweep_output(cfg, "out_dir")  # -m: one trial log per job
    from tqdm import tqdm

    from recast_rl.checkpoint import load_policy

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
        Path(cfg.out_dir) / "trials.jsonl",
    )


if __name__ == "__main__":
    main()
