"""ManiSkill3 memory tasks built from primitives. Importing this package registers them with gym.

- ``ButtonSequence-v1``: press buttons in an instructed order (T1, T2).
- ``ButtonCount-v1``: press one button k times (T3).
- ``RememberColor-v1``: a colour cue shown only at the start picks the button to press.
- ``SO101ButtonSequence-v1``: ButtonSequence-v1 on the SO-101 arm (``robot_uids="so101"``).
"""

from recast_rl.envs.tasks.button_base import ButtonTaskEnv, episode_limit_steps
from recast_rl.envs.tasks.button_count import ButtonCountEnv
from recast_rl.envs.tasks.button_sequence import ButtonSequenceEnv
from recast_rl.envs.tasks.programs import NAMED_PROGRAMS, PALETTE, ProgramDistribution, instruction_text
from recast_rl.envs.tasks.remember_color import RememberColorEnv
from recast_rl.envs.tasks.so101_button_sequence import SO101ButtonSequenceEnv

__all__ = [
    "NAMED_PROGRAMS",
    "PALETTE",
    "ButtonCountEnv",
    "ButtonSequenceEnv",
    "ButtonTaskEnv",
    "ProgramDistribution",
    "RememberColorEnv",
    "SO101ButtonSequenceEnv",
    "episode_limit_steps",
    "instruction_text",
]
