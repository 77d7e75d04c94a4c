"""Record what an SO-101 run really commanded, one LeRobot frame per env step (``record_lerobot``)."""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from tensordict import TensorDict

from recast_rl import keys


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
