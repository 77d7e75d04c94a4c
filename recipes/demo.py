"""The main job (``make demo``): collect demos, train four policies on equal budgets, evaluate them on
the same seeds, print the results table and the wall time of every stage (docs/demo.md).

    python recipes/demo.py                  # budget=small: the default, about 30 min on 2 CPU cores
    python recipes/demo.py budget=full      # make demo-full: larger budgets + state studies + probe

Every stage is one of the project's recipes, run as its own process with the overrides printed
before it starts, so each step can be rerun by hand:

1. ``collect_demos.py``: scripted-expert demos of every task (state observations) into one store;
2. ``train.py`` once per arm (Matched Base, layer-local, RecastVLA with the paper recipe and with
   the memory recipe): the same steps and frames per step, task-balanced windows, one seed;
3. ``evaluate.py``: every arm on every task, the same scene seeds and generation noise;
4. (``budget=full``) ``state_interventions.py`` on the RecastVLA checkpoint.

A rerun resumes: the store continues to its target, a finished arm is skipped, a started one
continues from its last checkpoint.
"""

from __future__ import annotations

import logging
import shlex
import subprocess
import sys
import time
from pathlib import Path

import hydra
import yaml
from omegaconf import DictConfig, OmegaConf

from recast_rl.atomic import write_text_atomic
from recast_rl.checkpoint import CheckpointError, read_checkpoint_metadata

logger = logging.getLogger("demo")
RECIPES = Path(__file__).resolve().parent


def flow(value: object) -> str:
    """A Hydra override value in YAML flow style (``{a: 1, b: [x, y]}``)."""
    return yaml.safe_dump(value, default_flow_style=True, width=10_000, sort_keys=False).strip()


def recipe_window(recipe: str) -> int:
    return int(yaml.safe_load((RECIPES / "configs" / "recipe" / f"{recipe}.yaml").read_text())["window"])


def windows_per_step(frames_per_step: int, recipe: str) -> int:
    window = recipe_window(recipe)
    if frames_per_step % window:
        raise ValueError(f"frames_per_step={frames_per_step} is not a multiple of recipe {recipe!r}'s window "
                         f"T={window}: equal budgets need a whole number of windows per step")
    return frames_per_step // window


class Stages:
    """Runs recipe processes and records each stage's wall time."""

    def __init__(self, python: str, out_dir: Path) -> None:
        self.python = python
        self.out_dir = out_dir
        self.times: list[dict] = []

    def run(self, name: str, recipe: str, overrides: list[str]) -> float:
        argv = [self.python, str(RECIPES / recipe), *overrides]
        logger.info("stage %s: %s", name, " ".join(shlex.quote(a) for a in argv))
        start = time.perf_counter()
        subprocess.run(argv, check=True)
        return self.record(name, time.perf_counter() - start, "ran")

    def record(self, name: str, seconds: float, status: str) -> float:
        self.times.append({"stage": name, "seconds": round(seconds, 1), "status": status})
        logger.info("stage %s: %s in %.1f s", name, status, seconds)
        write_text_atomic(self.out_dir / "stage_times.yaml", yaml.safe_dump(self.times, sort_keys=False))
        return seconds

    def table(self) -> str:
        lines = ["| stage | wall time | status |", "|---|---|---|"]
        lines += [f"| {t['stage']} | {t['seconds'] / 60:.1f} min ({t['seconds']:.0f} s) | {t['status']} |"
                  for t in self.times]
        total = sum(t["seconds"] for t in self.times)
        lines.append(f"| total | {total / 60:.1f} min ({total:.0f} s) | |")
        return "\n".join(lines)


def finished_step(run_dir: Path) -> int | None:
    """The step of ``run_dir``'s last checkpoint (None when there is none)."""
    last = run_dir / "checkpoints" / "last"
    if not last.exists():
        return None
    try:
        return int(read_checkpoint_metadata(last)["step"])
    except CheckpointError as err:
        raise CheckpointError(f"{last} cannot be read ({err}); remove {run_dir} to train this arm again") from err


def collect(stages: Stages, cfg: DictConfig, store: Path) -> None:
    stages.run("collect demos", "collect_demos.py", [
        f"env=[{','.join(cfg.tasks)}]", f"episodes={cfg.demos_per_task}", f"out={store}",
        f"++env_overrides={flow(OmegaConf.to_container(cfg.env_overrides))}",
        f"++task_overrides={flow(OmegaConf.to_container(cfg.task_overrides))}",
    ])


def train(stages: Stages, cfg: DictConfig, arm: str, spec: DictConfig, store: Path) -> Path:
    run_dir = Path(cfg.out_dir) / "runs" / arm
    done = finished_step(run_dir)
    if done is not None and done >= cfg.steps:
        stages.record(f"train {arm}", 0.0, f"skipped (finished at step {done})")
        return run_dir
    stages.run(f"train {arm}", "train.py", [
        f"data={store}", f"policy={cfg.policy}", f"memory={spec.memory}", f"recipe={spec.recipe}",
        f"steps={cfg.steps}", f"batch_size={windows_per_step(cfg.frames_per_step, spec.recipe)}",
        f"balance={cfg.balance}", f"++tasks={flow(OmegaConf.to_container(cfg.tasks))}", f"seed={cfg.train_seed}",
        f"out_dir={run_dir}", f"resume={str(done is not None).lower()}",
    ])
    return run_dir


def evaluate(stages: Stages, cfg: DictConfig, runs: dict[str, Path], results: Path) -> None:
    policies = {arm: [str(run / "checkpoints" / "last")] for arm, run in runs.items()}
    stages.run("evaluate", "evaluate.py", [
        f"++policies={flow(policies)}", f"tasks=[{','.join(cfg.tasks)}]",
        f"++env_overrides={flow(OmegaConf.to_container(cfg.env_overrides))}", f"episodes={cfg.episodes}",
        f"++task_overrides={flow(OmegaConf.to_container(cfg.task_overrides))}",
        f"seed={cfg.eval_seed}", f"num_workers={cfg.num_workers}", f"conditions=[{','.join(cfg.conditions)}]",
        f"probe={str(cfg.probe).lower()}", f"videos={cfg.videos}", f"out_dir={results}",
        f"title=Main job (budget {cfg.budget_name}): {cfg.steps} steps x {cfg.frames_per_step} frames per arm",
    ])


def state_studies(stages: Stages, cfg: DictConfig, checkpoint: Path, results: Path) -> None:
    stages.run("state studies", "state_interventions.py", [
        f"checkpoint={checkpoint}", f"++groups={flow(OmegaConf.to_container(cfg.tasks))}",
        f"++env_overrides={flow(OmegaConf.to_container(cfg.env_overrides))}", f"episodes={cfg.episodes}",
        f"++task_overrides={flow(OmegaConf.to_container(cfg.task_overrides))}",
        f"seed={cfg.eval_seed}", f"num_workers={cfg.num_workers}", f"out_dir={results}",
    ])


def run(cfg: DictConfig) -> str:
    out_dir = Path(cfg.out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    stages = Stages(cfg.python or sys.executable, out_dir)
    store = out_dir / "demos"
    collect(stages, cfg, store)
    runs = {arm: train(stages, cfg, arm, spec, store) for arm, spec in cfg.arms.items()}
    results = out_dir / "results"
    evaluate(stages, cfg, runs, results)
    if cfg.state_studies:
        shared = [arm for arm, spec in cfg.arms.items() if spec.memory == "shared"]
        if not shared:
            raise ValueError("state_studies=true needs an arm with memory: shared")
        state_studies(stages, cfg, runs[shared[0]] / "checkpoints" / "last", out_dir / "state_studies")
    text = "\n".join([(results / "results.md").read_text(), "## Stage wall times", "", stages.table(), ""])
    write_text_atomic(out_dir / "summary.md", text)
    return text


@hydra.main(config_path="configs", config_name="demo", version_base=None)
def main(cfg: DictConfig) -> None:
    logging.basicConfig(level=cfg.log_level, format="%(asctime)s %(name)s %(levelname)s %(message)s", force=True)
    print(run(cfg))  # the job's result: the table and the stage times


if __name__ == "__main__":
    main()
