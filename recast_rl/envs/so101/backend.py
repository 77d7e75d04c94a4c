"""The contract between ``SO101Env`` and the thing that moves the arm (simulator or hardware).

``SO101Env`` owns the TorchRL side (specs, safety, units in the tensordict); a backend only
moves joints and reports what it sees. Every backend speaks LeRobot's units (see
:mod:`recast_rl.envs.so101.joints`): body joints in degrees, the gripper in 0-100, so a policy
trained on the simulator reads the same numbers on the real arm.

Joint vectors are ordered arm by arm (``arms`` order), each arm in ``JOINT_NAMES`` order:
``[len(arms) * 6]``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np


@dataclass
class BackendObservation:
    """What a backend reports after a reset or a step."""

    joints: np.ndarray                                    # float64 [n_arms * 6], LeRobot units
    images: dict[str, np.ndarray] = field(default_factory=dict)  # camera -> uint8 [3, H, W]
    task_state: np.ndarray | None = None                  # float32 [S] (sim tasks); None on hardware
    success: bool | None = None                           # task success (sim); None: ask the operator
    instruction: str | None = None                        # the episode's instruction, if the backend sets it


@runtime_checkable
class SO101Backend(Protocol):
    """One or two SO-101 arms behind a connect / reset / send / observe / disconnect lifecycle."""

    arms: tuple[str, ...]          # arm prefixes: ("",) for one arm, ("left", "right") for two
    cameras: tuple[str, ...]       # camera names, one per arm on the paper's platform
    image_size: tuple[int, int]    # (H, W) of every camera image
    task_state_dim: int            # S (0 on hardware)
    control_hz: float              # env steps per second

    @property
    def is_connected(self) -> bool: ...

    def connect(self) -> None:
        """Open the simulator or the motor buses; idempotent."""

    def reset(self, seed: int | None = None) -> BackendObservation:
        """Start an episode (sim: new scene from ``seed``; hardware: observe the arm as it is)."""

    def send_action(self, joints: np.ndarray) -> np.ndarray:
        """Command absolute joint targets [n_arms * 6] (already safety-checked by the env).

        Returns the targets really sent (a backend may clip further and must say so by returning
        what it sent).
        """

    def observe(self, render: bool = True) -> BackendObservation:
        """The observation after the last command (sim: after one control step).

        ``render=False``: the caller will not read this observation's images, so a backend may skip
        producing them (``images`` then lacks those cameras; the sim backend skips its render).
        Optional: a backend whose ``observe()`` takes no ``render`` is always asked for images
        (``SO101Env`` checks the signature once).
        """

    def disconnect(self) -> None:
        """Release torque (hardware) and close; idempotent, safe after a failed connect."""
