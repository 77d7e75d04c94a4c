"""The SO-101 arm: one TorchRL env (:class:`~recast_rl.envs.so101.env.SO101Env`) over a simulated
(``sim_backend``) or real (``lerobot_backend``) backend, one joint table (``joints``) and the
adaptor's safety (``safety``). See docs/so101.md.

Backends are imported only when chosen: ``SO101Env(backend="sim")`` loads ManiSkill,
``SO101Env(backend="lerobot", port=...)`` loads LeRobot.
"""

from recast_rl.envs.so101.env import SO101Env

__all__ = ["SO101Env"]
