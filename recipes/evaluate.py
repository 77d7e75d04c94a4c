"""Evaluate checkpoints through TorchRL collectors and write the results folder (docs/evaluation.md).

    python recipes/evaluate.py '+policies.base=[runs/base/checkpoints/best]' \
        '+policies.recast=[runs/recast_s0/checkpoints/best,runs/recast_s1/checkpoints/best]' \
        'envs=[ButtonSequence-T1,ButtonCount,PushCube]' episodes=50 'conditions=[full,reset_each_call]' \
        probe=true out_dir=results/eval
    python recipes/evaluate.py ... 'envs=[ButtonSequence-T1,PushCube]' envs.PushCube.obs_mode=state  # one env's field

Every policy meets the same scene seeds (``seed .. seed + episodes - 1``) and the same generation
noise; several checkpoints under one label (training seeds) are pooled. ``held_out=true`` adds
``held_out_envs`` after checking that none of their programs is in any policy's training store.
"""

from __future__ import annotations

import logging
import shlex
import sys
from pathlib import Path
from typing import Any

import hydra
from omegaconf import DictConfig, ListConfig
from tqdm import tqdm

from recast_rl.cli import recipe_help
from recast_rl.cli.sweep import check_sweep_output
from recast_rl.collection.demos import records_progress
from recast_rl.core.lock import DirectoryLock
from recast_rl.core.threads import set_threads
from recast_rl.core.validation import require
from recast_rl.data import DemoStore
from recast_rl.envs.config import EnvConfig
from recast_rl.envs.config_groups import composed_env_configs, register_env_groups
from recast_rl.envs.tasks.config_ceiling import episode_program_probabilities
from recast_rl.envs.tasks.programs import instruction_text
from recast_rl.evaluation.conditions import CONDITIONS, FULL
from recast_rl.evaluation.probe import progress_probe
from recast_rl.evaluation.rollout import CallTrace
from recast_rl.evaluation.suite import (
    LoadedPolicy,
    PolicySpec,
    load_policies,
    run_suite,
    write_results,
    write_videos,
)
from recast_rl.recipes.schemas import check_recipe_options

logger = logging.getLogger("evaluate")
recipe_help.register()
register_env_groups()


def require_list(value: Any, name: str, example: str) -> None:
    """A list where the config expects one: a str would be iterated letter by letter."""
    require(isinstance(value, (list, tuple, ListConfig)), name, value, f"a list, not a {type(value).__name__}, "
            f"e.g. {example}")


def task_configs(cfg: DictConfig, held_out: bool = False) -> dict[str, EnvConfig]:
    """The env configs composed at ``envs`` (``held_out_envs``)."""
    if held_out:
        return composed_env_configs(cfg, "held_out_envs", example="'envs@held_out_envs=[A]'")
    return composed_env_configs(cfg, "envs", example="envs=[ButtonSequence-T1,PushCube]")


def training_instructions(policy: LoadedPolicy) -> set[str]:
    """The instruction table of the store a checkpoint trained on (refuses when it cannot be read)."""
    store = ((policy.metadata.get("extra") or {}).get("store") or {}).get("path")
    if store is None or not Path(store).exists():
        raise FileNotFoundError(f"held_out=true needs the training store of {policy.checkpoint} to check the programs; "
                                f"its record names {store!r}, which does not exist here")
    with DemoStore.open(store) as s:
        return set(s.instructions)


def check_held_out(policies: list[LoadedPolicy], tasks: dict[str, EnvConfig]) -> None:
    """Refuse a held-out task any of whose programs some policy trained on."""
    for task, cfg in tasks.items():
        texts = {instruction_text(program) for program in episode_program_probabilities(cfg)}
        for p in policies:
            seen = texts & training_instructions(p)
            if seen:
                raise ValueError(f"held-out task {task}: programs {sorted(seen)} are in the training store of "
                                 f"{p.checkpoint}; they are not held out")


def policy_specs(cfg: DictConfig) -> list[PolicySpec]:
    if not cfg.policies:
        raise ValueError("policies={} names no checkpoint: pass '+policies.LABEL=[path, ...]'")
    for label, paths in cfg.policies.items():
        require_list(paths, f"policies.{label}", f"'+policies.{label}=[runs/x/checkpoints/best]'")
    return [PolicySpec(str(label), tuple(str(p) for p in paths)) for label, paths in cfg.policies.items()]


def progress_probes(policies: list[LoadedPolicy], traces: dict[str, CallTrace]) -> dict:
    """One progress probe per memory checkpoint, on the calls ``run_suite`` traced in its ``full`` episodes."""
    return {f"{p.label} (seed {p.train_seed})": progress_probe(traces[p.checkpoint])
            for p in policies if p.checkpoint in traces}


def check_probe_inputs(cfg: DictConfig, tasks: dict[str, EnvConfig]) -> None:
    """What ``probe=true`` needs, known before any rollout: tasks that publish their progress (the button tasks)
    and, over them, at least 2 ``full`` episodes to split into train and test calls."""
    with_progress = sorted(name for name, c in tasks.items() if records_progress(c))
    require(bool(with_progress), "probe", True,
            f"false with envs {sorted(tasks)}: the probe reads the task progress, which only the button tasks "
            "(ButtonSequence, ButtonCount, RememberColor) publish")
    require(cfg.episodes * len(with_progress) >= 2, "episodes", cfg.episodes,
            f"an int >= {-(-2 // len(with_progress))} with probe=true: the probe splits the 'full' episodes of "
            f"{with_progress} into train and test episodes, so it needs at least 2 of them")


def run(cfg: DictConfig, command: str) -> str:
    require_list(cfg.conditions, "conditions", "[full, reset_each_call]")
    unknown = [c for c in cfg.conditions if c not in CONDITIONS or c in ("similar_task", "other_task")]
    if unknown:
        raise ValueError(f"conditions {unknown}: evaluate.py runs 'full' and 'reset_each_call' "
                         "(the imported states are recipes/state_interventions.py's)")
    if cfg.probe and FULL not in cfg.conditions:
        raise ValueError(f"probe=true reads the calls of the 'full' episodes, but conditions={list(cfg.conditions)}: "
                         "add full to conditions or pass probe=false")
    tasks = task_configs(cfg)
    if cfg.probe:
        check_probe_inputs(cfg, tasks)
    policies = load_policies(policy_specs(cfg), use_ema=cfg.use_ema)
    if cfg.held_out:
        held = task_configs(cfg, held_out=True)
        check_held_out(policies, held)
        tasks.update({f"{name} (held out)": c for name, c in held.items()})
    out_dir = Path(cfg.out_dir)
    with DirectoryLock(out_dir, "out_dir"):  # one evaluation writes out_dir at a time (a second one is refused)
        total = sum(len(tasks) * cfg.episodes * (len(cfg.conditions) if p.has_state else 1) for p in policies)
        bar = tqdm(total=total, desc="evaluate", unit="episode")
        traces: dict[str, CallTrace] | None = {} if cfg.probe else None
        frames: dict = {}
        records = run_suite(policies, tasks, episodes=cfg.episodes, seed=cfg.seed, noise_seed=cfg.noise_seed,
                            processes=cfg.processes, num_workers=cfg.num_workers, conditions=list(cfg.conditions),
                            on_episode=lambda r: bar.update(1), traces=traces, videos=cfg.videos, frames=frames)
        bar.close()
        probes = progress_probes(policies, traces) if traces is not None else None
        memoryless = sorted({p.label for p in policies if not p.has_state})
        text, _ = write_results(out_dir, records, tasks, memoryless=memoryless, title=cfg.title, command=command,
                                probes=probes)
        write_videos(records, frames, out_dir / "videos")
    return text


@hydra.main(config_path="configs", config_name="evaluate", version_base=None)
def main(cfg: DictConfig) -> None:
    check_recipe_options(cfg, "evaluate")  # every option's type and range, before anything is written
    logging.basicConfig(level=cfg.log_level, format="%(asctime)s %(name)s %(levelname)s %(message)s", force=True)
    check_sweep_output(cfg, "out_dir")
    set_threads(cfg.threads)
    text = run(cfg, "python recipes/evaluate.py " + " ".join(shlex.quote(a) for a in sys.argv[1:]))
    print(text)  # the results table is this recipe's output


if __name__ == "__main__":
    main()
