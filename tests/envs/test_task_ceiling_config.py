"""Memoryless ceilings from an env config (no simulator) against the task envs' own methods and sampling."""

from __future__ import annotations

from collections import Counter

import gymnasium as gym
import numpy as np
import pytest

from recast_rl.envs.config import load_env_config
from recast_rl.envs.factory import task_kwargs
from recast_rl.envs.tasks.ceiling import cue_ceiling, sequence_ceiling
from recast_rl.envs.tasks.config_ceiling import (
    episode_program_probabilities,
    memoryless_ceiling_for,
    memoryless_ceiling_for_instruction,
    program_probabilities,
)
from recast_rl.envs.tasks.programs import NAMED_PROGRAMS, ProgramDistribution, instruction_text
from recast_rl.envs.tasks.remember_color import INSTRUCTION


def built(cfg):
    """The config's task env, built with the task kwargs the env factory gives it, state observations."""
    return gym.make(cfg.task_id, obs_mode="state", **task_kwargs(cfg))


@pytest.fixture(scope="module")
def sequence_env():
    env = built(load_env_config("ButtonSequence-T1"))
    yield env.unwrapped
    env.close()


def test_fixed_program_agrees_with_the_built_env(sequence_env):
    for name in ("ButtonSequence-T1", "ButtonSequence-T2", "ButtonSequence-T3"):
        cfg = load_env_config(name)
        program = NAMED_PROGRAMS[cfg.task_kwargs["sequence"]]
        expected = sequence_env.memoryless_ceiling(program=program, limit_steps=cfg.max_episode_steps)
        assert memoryless_ceiling_for(cfg) == pytest.approx(expected, rel=1e-12)
    cfg = load_env_config("ButtonSequence-T1")
    assert memoryless_ceiling_for(cfg) == pytest.approx(sequence_env.memoryless_ceiling(), rel=1e-12)


def test_program_probabilities_are_the_sampling_law():
    dist, colors = ProgramDistribution(lengths=(1, 2, 3, 4), exclude=("T1", "T2", "T3")), ("orange", "blue")
    probs = program_probabilities(dist, colors)
    assert sum(probs.values()) == pytest.approx(1.0)
    assert not {NAMED_PROGRAMS[t] for t in ("T1", "T2", "T3")} & set(probs)
    # uniform length (1/4), uniform presses (1/2^n), three length-3 programs redrawn: Z = 1 - 3/32
    z = 1 - 3 * (1 / 4) * (1 / 8)
    assert probs[("orange",)] == pytest.approx((1 / 4) * (1 / 2) / z)
    assert probs[("blue", "blue", "orange")] == pytest.approx((1 / 4) * (1 / 8) / z)
    rng = np.random.RandomState(0)
    draws = 20000
    counts = Counter(dist.sample(rng, colors) for _ in range(draws))
    assert set(counts) == set(probs)
    worst = max(abs(counts[p] / draws - q) for p, q in probs.items())
    assert worst < 0.01  # about 3 standard errors of the largest probability (0.14)


def test_sampled_programs_are_the_expectation_over_the_distribution(sequence_env):
    cfg = load_env_config("ButtonSequence")
    probs = episode_program_probabilities(cfg)
    expected = sum(
        q * sequence_env.memoryless_ceiling(program=p, limit_steps=cfg.max_episode_steps) for p, q in probs.items()
    )
    assert memoryless_ceiling_for(cfg) == pytest.approx(expected, rel=1e-12)
    # the per-episode values, averaged with the episode law, give the config value back
    per_episode = sum(q * memoryless_ceiling_for_instruction(cfg, instruction_text(p)) for p, q in probs.items())
    assert per_episode == pytest.approx(memoryless_ceiling_for(cfg), rel=1e-12)


def test_button_count_is_the_mean_over_counts():
    cfg = load_env_config("ButtonCount")
    env = built(cfg)
    try:
        per_k = [env.unwrapped.memoryless_ceiling(count=k, limit_steps=cfg.max_episode_steps) for k in (1, 2, 3, 4)]
    finally:
        env.close()
    assert cfg.task_kwargs["counts"] == [1, 2, 3, 4]
    assert memoryless_ceiling_for(cfg) == pytest.approx(np.mean(per_k), rel=1e-12)
    fixed = load_env_config("ButtonCount", overrides={"task_kwargs": {**cfg.task_kwargs, "color": "blue", "count": 3}})
    assert memoryless_ceiling_for(fixed) == pytest.approx(per_k[2], rel=1e-12)
    assert memoryless_ceiling_for_instruction(cfg, "press orange twice") == pytest.approx(per_k[1], rel=1e-12)
    with pytest.raises(ValueError, match="press orange once, then blue twice"):
        memoryless_ceiling_for_instruction(cfg, "press orange once, then blue twice")  # no ButtonCount program


def test_remember_color_agrees_with_the_built_env():
    cfg = load_env_config("RememberColor")
    env = built(cfg)
    try:
        expected = env.unwrapped.memoryless_ceiling(limit_steps=cfg.max_episode_steps)
    finally:
        env.close()
    calls = cfg.max_episode_steps // cfg.chunk_size
    assert expected == pytest.approx(cue_ceiling(3, calls))
    assert memoryless_ceiling_for(cfg) == pytest.approx(expected, rel=1e-12)
    assert memoryless_ceiling_for_instruction(cfg, INSTRUCTION) == pytest.approx(expected, rel=1e-12)
    with pytest.raises(ValueError, match="'press blue once'"):
        memoryless_ceiling_for_instruction(cfg, "press blue once")
    fixed = load_env_config("RememberColor", overrides={"task_kwargs": {**cfg.task_kwargs, "cue": "green"}})
    assert memoryless_ceiling_for(fixed) == pytest.approx(sequence_ceiling(("green",), calls))  # nothing hidden


def test_instruction_of_a_real_episode():
    cfg = load_env_config("ButtonSequence")
    env = built(cfg)
    try:
        for seed in range(3):
            env.reset(seed=seed)
            base = env.unwrapped
            program = tuple(base.colors[i] for i in base.program[0, : base.program_length[0]].tolist())
            value = memoryless_ceiling_for_instruction(cfg, base.get_instructions()[0])
            assert value == pytest.approx(
                base.memoryless_ceiling(program=program, limit_steps=cfg.max_episode_steps), rel=1e-12
            )
    finally:
        env.close()


def test_markov_tasks_have_no_ceiling():
    for name in ("PushCube", "PickCube", "StackCube"):
        cfg = load_env_config(name)
        assert memoryless_ceiling_for(cfg) is None
        assert memoryless_ceiling_for_instruction(cfg, cfg.instructions[0]) is None


def test_bad_configs_name_the_field():
    old_yaml = {"chunk_size": 4, "task_kwargs": {"sequence": "T1", "chunk_size": 8}}  # a task H of its own
    with pytest.raises(ValueError, match=r"task_kwargs\['chunk_size'\]=8 is invalid: expected EnvConfig.chunk_size=4"):
        load_env_config("ButtonSequence-T1", overrides=old_yaml)  # refused when built
    # without one the factory gives the task H=4: the ceiling counts the calls the task's hold counts
    cfg = load_env_config("ButtonSequence-T1", overrides={"chunk_size": 4})
    env = built(cfg)
    try:
        assert env.unwrapped.chunk_size == 4
        expected = env.unwrapped.memoryless_ceiling(limit_steps=cfg.max_episode_steps)
    finally:
        env.close()
    assert memoryless_ceiling_for(cfg) == pytest.approx(expected, rel=1e-12)
    with pytest.raises(ValueError, match="'press red once'"):
        memoryless_ceiling_for_instruction(load_env_config("ButtonSequence"), "press red once")
    with pytest.raises(ValueError, match="'Nope-v1' is not a registered"):
        memoryless_ceiling_for(load_env_config("PushCube", overrides={"task_id": "Nope-v1"}))
