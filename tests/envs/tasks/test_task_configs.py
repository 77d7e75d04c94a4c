"""The memory-task env configs: consistent chunk sizes and episode limits."""

import pytest

from recast_rl.envs.config import load_env_config
from recast_rl.envs.factory import task_kwargs
from recast_rl.envs.tasks.button_base import episode_limit_steps
from recast_rl.envs.tasks.programs import NAMED_PROGRAMS
from recast_rl.envs.tasks.remember_color import remember_color_limit_steps

LIMITS = {
    "ButtonSequence": episode_limit_steps(4),
    "ButtonSequence-T1": episode_limit_steps(len(NAMED_PROGRAMS["T1"])),
    "ButtonSequence-T2": episode_limit_steps(len(NAMED_PROGRAMS["T2"])),
    "ButtonSequence-T3": episode_limit_steps(len(NAMED_PROGRAMS["T3"])),
    "ButtonCount": episode_limit_steps(4),
    "RememberColor": remember_color_limit_steps(),
}


@pytest.mark.parametrize("name", sorted(LIMITS))
def test_memory_task_config(name):
    cfg = load_env_config(name)
    assert "chunk_size" not in cfg.task_kwargs  # one source: the env factory passes EnvConfig.chunk_size
    assert task_kwargs(cfg)["chunk_size"] == cfg.chunk_size  # the hold is measured in policy calls
    assert cfg.max_episode_steps == LIMITS[name]
    assert cfg.control_mode == "pd_ee_delta_pos"
