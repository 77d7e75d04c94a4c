"""Scripted experts: ``expert.reset(env, seed)`` then ``expert.act(env) -> [num_envs, 4]`` each env step."""

from recast_rl.envs.experts.base import Expert
from recast_rl.envs.experts.button_expert import ButtonExpert

__all__ = ["ButtonExpert", "Expert"]
