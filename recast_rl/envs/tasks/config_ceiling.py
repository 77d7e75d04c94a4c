"""Memoryless ceilings of an env config, computed without building a simulator (for evaluators).

- :func:`memoryless_ceiling_for` ``(cfg)``: the expected ceiling of one episode of ``cfg`` (exact: the
  task's program distribution is enumerated), ``None`` for tasks without one (PushCube, PickCube, ...).
- :func:`memoryless_ceiling_for_instruction` ``(cfg, instruction)``: the ceiling of the one episode whose
  instruction is ``instruction`` (the button tasks write the program into it).

Every value is that of :mod:`recast_rl.envs.tasks.ceiling` at ``cfg.max_episode_steps // cfg.chunk_size``
policy calls: the config's episode limit, which the TorchRL step counter applies (not the task's default
limit). Per program they equal the task envs' ``memoryless_ceiling(..., limit_steps=cfg.max_episode_steps)``.

``python -m recast_rl.envs.tasks.config_ceiling [NAME ...]`` logs the value of each shipped config
(``envs/NAME.yaml``; default: all of them).
"""

from __future__ import annotations

import argparse
import itertools
import logging
from collections import defaultdict
from collections.abc import Mapping, Sequence
from typing import Any

import mani_skill.envs  # noqa: F401  (registers ManiSkill's tasks, so any config's task_id resolves)
from mani_skill.utils.registration import REGISTERED_ENVS

from recast_rl.envs.config import EnvConfig, available_env_configs, load_env_config
from recast_rl.envs.tasks.button_base import DEFAULT_COLORS
from recast_rl.envs.tasks.button_count import DEFAULT_COUNTS, ButtonCountEnv
from recast_rl.envs.tasks.button_sequence import ButtonSequenceEnv
from recast_rl.envs.tasks.ceiling import cue_ceiling, sequence_ceiling
from recast_rl.envs.tasks.programs import (
    MAX_PROGRAM_LENGTH,
    MIN_PROGRAM_LENGTH,
    ProgramDistribution,
    instruction_text,
    program_from_instruction,
    resolve_program,
    validate_colors,
)
from recast_rl.envs.tasks.remember_color import INSTRUCTION, REMEMBER_COLOR_COLORS, RememberColorEnv

logger = logging.getLogger(__name__)

Program = tuple[str, ...]


def program_probabilities(distribution: ProgramDistribution, colors: Sequence[str]) -> dict[Program, float]:
    """The exact law of :meth:`ProgramDistribution.sample`: a length drawn uniformly from ``lengths``
    (repeats count twice), the presses uniformly over ``colors``, excluded programs redrawn.

    Returns:
        ``program -> probability`` over every program it can return (probabilities sum to 1).
    """
    colors = validate_colors(colors)
    excluded = {resolve_program(p, colors) for p in distribution.exclude}
    weight: dict[Program, float] = defaultdict(float)
    for n in distribution.lengths:
        for program in itertools.product(colors, repeat=n):
            if program not in excluded:
                weight[program] += 1.0 / len(distribution.lengths) / len(colors) ** n
    total = sum(weight.values())
    if not total:
        raise ValueError(f"exclude={distribution.exclude} removes every program of lengths {distribution.lengths}")
    return {program: w / total for program, w in weight.items()}


def episode_program_probabilities(cfg: EnvConfig) -> dict[Program, float]:
    """``program -> probability`` of one episode of a ButtonSequence or ButtonCount config (no reset options)."""
    kwargs, task = cfg.task_kwargs, _task_class(cfg)
    colors = validate_colors(kwargs.get("colors", DEFAULT_COLORS))
    if issubclass(task, ButtonSequenceEnv):
        if kwargs.get("sequence") is not None:
            return {resolve_program(kwargs["sequence"], colors): 1.0}
        distribution = kwargs.get("program_distribution")
        if isinstance(distribution, Mapping):  # from a YAML config, as the env reads it
            distribution = ProgramDistribution(**distribution)
        return program_probabilities(distribution or ProgramDistribution(), colors)
    if issubclass(task, ButtonCountEnv):
        color, count = kwargs.get("color"), kwargs.get("count")
        if color is not None and color not in colors:
            raise ValueError(f"task_kwargs color={color!r}; valid colours for this env: {list(colors)}")
        counts = tuple(int(k) for k in kwargs.get("counts", DEFAULT_COUNTS)) if count is None else (int(count),)
        if not counts:
            raise ValueError("task_kwargs counts must not be empty")
        for k in counts:
            ButtonCountEnv._check_count(k)
        chosen_colors = colors if color is None else (color,)
        probabilities: dict[Program, float] = defaultdict(float)
        for c in chosen_colors:  # colour and k drawn independently, each uniformly
            for k in counts:
                probabilities[(c,) * k] += 1.0 / len(chosen_colors) / len(counts)
        return dict(probabilities)
    raise ValueError(f"task_id={cfg.task_id!r} has no press program; expected a ButtonSequence or ButtonCount task")


def episode_limit_calls(cfg: EnvConfig) -> int:
    """Policy calls in one episode of ``cfg``: ``max_episode_steps // chunk_size``.

    The task's hold is counted in the same calls: the env factory passes ``chunk_size`` to the button
    tasks (:func:`recast_rl.envs.factory.task_kwargs`).
    """
    calls = cfg.max_episode_steps // cfg.chunk_size
    if calls < 1:
        raise ValueError(
            f"EnvConfig.max_episode_steps={cfg.max_episode_steps} is shorter than one policy call "
            f"(chunk_size={cfg.chunk_size}); expected at least one call"
        )
    return calls


def memoryless_ceiling_for(cfg: EnvConfig) -> float | None:
    """Expected memoryless ceiling of one episode of ``cfg`` (``None``: the task needs no memory).

    ButtonSequence / ButtonCount: ``sum_p P(p) * sequence_ceiling(p, L)`` over the task's program
    distribution (one program for a fixed ``sequence``); RememberColor: the cue ceiling (the press
    ceiling of the one colour if ``cue`` is fixed). ``L`` = :func:`episode_limit_calls`.
    """
    task = _task_class(cfg)
    if issubclass(task, RememberColorEnv):
        return _remember_color_ceiling(cfg)
    if not issubclass(task, (ButtonSequenceEnv, ButtonCountEnv)):
        return None
    calls = episode_limit_calls(cfg)
    return sum(p * sequence_ceiling(program, calls) for program, p in episode_program_probabilities(cfg).items())


def memoryless_ceiling_for_instruction(cfg: EnvConfig, instruction: str) -> float | None:
    """Memoryless ceiling of the episode of ``cfg`` whose instruction is ``instruction`` (``None``: no memory task).

    ButtonSequence / ButtonCount: the program is read back from the instruction (every program over the
    config's colours, 1-4 presses, one colour only for ButtonCount, so reset-option programs are found
    too); RememberColor: its one instruction, the config's cue ceiling. Unknown text raises ``ValueError``.
    """
    task = _task_class(cfg)
    if issubclass(task, RememberColorEnv):
        if instruction != INSTRUCTION:
            raise ValueError(f"instruction={instruction!r} for {cfg.task_id}; expected {INSTRUCTION!r}")
        return _remember_color_ceiling(cfg)
    if not issubclass(task, (ButtonSequenceEnv, ButtonCountEnv)):
        return None
    colors = validate_colors(cfg.task_kwargs.get("colors", DEFAULT_COLORS))
    programs = _all_programs(colors, single_color=issubclass(task, ButtonCountEnv))
    program = program_from_instruction(instruction)
    if program not in programs:
        examples = sorted(instruction_text(p) for p in programs)[:3]
        raise ValueError(
            f"instruction={instruction!r} is no program of {cfg.task_id} over colours {list(colors)}; "
            f"expected an instruction such as {examples}"
        )
    return sequence_ceiling(program, episode_limit_calls(cfg))


def _all_programs(colors: Sequence[str], single_color: bool) -> list[Program]:
    lengths = range(MIN_PROGRAM_LENGTH, MAX_PROGRAM_LENGTH + 1)
    if single_color:
        return [(c,) * n for c in colors for n in lengths]
    return [p for n in lengths for p in itertools.product(colors, repeat=n)]


def _remember_color_ceiling(cfg: EnvConfig) -> float:
    colors = validate_colors(cfg.task_kwargs.get("colors", REMEMBER_COLOR_COLORS))
    cue = cfg.task_kwargs.get("cue")
    if cue is not None and cue not in colors:
        raise ValueError(f"task_kwargs cue={cue!r}; valid colours for this env: {list(colors)}")
    calls = episode_limit_calls(cfg)
    return cue_ceiling(len(colors), calls) if cue is None else sequence_ceiling((cue,), calls)


def _task_class(cfg: EnvConfig) -> type[Any]:
    if cfg.task_id not in REGISTERED_ENVS:
        raise ValueError(f"EnvConfig.task_id={cfg.task_id!r} is not a registered ManiSkill env")
    return REGISTERED_ENVS[cfg.task_id].cls


def main() -> None:
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("names", nargs="*", help="env config names (envs/NAME.yaml); default: every shipped one")
    args = parser.parse_args()
    for name in args.names or available_env_configs():
        cfg = load_env_config(name)
        ceiling = memoryless_ceiling_for(cfg)
        text = "none (no memory task)" if ceiling is None else f"{ceiling:.4f}"
        logger.info(
            "%s (%s, limit %d calls): memoryless ceiling %s",
            name,
            cfg.task_id,
            cfg.max_episode_steps // cfg.chunk_size,
            text,
        )


if __name__ == "__main__":
    main()
