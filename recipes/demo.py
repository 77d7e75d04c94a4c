"""The main job (``make demo``): collect demos, train four policies on equal budgets, evaluate them on
the same seeds, print the results table and the wall time of every stage (docs/demo.md).

    python recipes/demo.py                  # budget=small: the default (measured ~66 min on 2 CPU cores)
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

import json
import logging
import shlex
import shutil
import subprocess
import sys
import time
from pathlib import Path

import hydra
import yaml
from omegaconf import DictConfig, OmegaConf

from recast_rl.atomic import write_text_atomic
from recast_rl.checkpoint import CheckpointError, read_checkpoint_metadata
from recast_rl.envs.config import load_env_configs
from recast_rl.evaluation.metrics import EpisodeRecord
from recast_rl.evaluation.probe import ProbeResult
from recast_rl.evaluation.suite import write_results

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


def all_tasks(cfg: DictConfig) -> dict[str, str]:
    """Every task of every training set, ``{env config: group}``, in config order."""
    tasks: dict[str, str] = {}
    for name, spec in cfg.training_sets.items():
        for task, group in spec.tasks.items():
            if task in tasks:
                raise ValueError(f"task {task!r} is in two training sets (the second: {name!r})")
            tasks[str(task)] = str(group)
    return tasks


def overrides_for_envs(cfg: DictConfig, tasks: list[str]) -> list[str]:
    task_overrides = {t: v for t, v in OmegaConf.to_container(cfg.task_overrides).items() if t in tasks}
    return [f"++env_overrides={flow(OmegaConf.to_container(cfg.env_overrides))}",
            f"++task_overrides={flow(task_overrides)}"]


def collect(stages: Stages, cfg: DictConfig, store: Path) -> None:
    tasks = list(all_tasks(cfg))
    stages.run("collect demos", "collect_demos.py", [
        f"env=[{','.join(tasks)}]", f"episodes={cfg.demos_per_task}", f"out={store}", *overrides_for_envs(cfg, tasks)])


def train(stages: Stages, cfg: DictConfig, training_set: str, arm: str, spec: DictConfig, store: Path) -> Path:
    run_dir = Path(cfg.out_dir) / "runs" / training_set / arm
    steps = cfg.training_sets[training_set].steps
    name = f"train {training_set}/{arm}"
    done = finished_step(run_dir)
    if done is not None and done >= steps:
        stages.record(name, 0.0, f"skipped (finished at step {done})")
        return run_dir
    tasks = OmegaConf.to_container(cfg.training_sets[training_set].tasks)
    stages.run(name, "train.py", [
        f"data={store}", f"policy={cfg.policy}", f"memory={spec.memory}", f"recipe={spec.recipe}",
        f"steps={steps}", f"batch_size={windows_per_step(cfg.frames_per_step, spec.recipe)}",
        f"balance={cfg.balance}", f"++tasks={flow(tasks)}", f"seed={cfg.train_seed}",
        f"out_dir={run_dir}", f"resume={str(done is not None).lower()}", *cfg.train_overrides,
    ])
    return run_dir


def evaluate(stages: Stages, cfg: DictConfig, training_set: str, runs: dict[str, Path], results: Path) -> None:
    policies = {arm: [str(run / "checkpoints" / "last")] for arm, run in runs.items()}
    tasks = list(cfg.training_sets[training_set].tasks)
    stages.run(f"evaluate {training_set}", "evaluate.py", [
        f"++policies={flow(policies)}", f"tasks=[{','.join(tasks)}]", *overrides_for_envs(cfg, tasks),
        f"episodes={cfg.episodes}", f"seed={cfg.eval_seed}", f"num_workers={cfg.num_workers}",
        f"conditions=[{','.join(cfg.conditions)}]", f"probe={str(cfg.probe).lower()}", f"videos={cfg.videos}",
        f"out_dir={results}", f"title=Evaluation of the {training_set} training set",
    ])


def state_studies(stages: Stages, cfg: DictConfig, training_set: str, checkpoint: Path, results: Path) -> None:
    groups = OmegaConf.to_container(cfg.training_sets[training_set].tasks)
    stages.run("state studies", "state_interventions.py", [
        f"checkpoint={checkpoint}", f"++groups={flow(groups)}", *overrides_for_envs(cfg, list(groups)),
        f"episodes={cfg.episodes}", f"seed={cfg.eval_seed}", f"num_workers={cfg.num_workers}", f"out_dir={results}",
    ])


def merge_results(cfg: DictConfig, out_dir: Path, command: str) -> str:
    """One results folder (``out_dir/results``) over the training sets' evaluations."""
    records, probes = [], {}
    for training_set in cfg.training_sets:
        folder = out_dir / "evaluations" / training_set
        records += [EpisodeRecord.from_dict(r) for r in json.loads((folder / "episodes.json").read_text())]
        probes.update({f"{k} [{training_set}]": ProbeResult(**v)
                       for k, v in json.loads((folder / "summary.json").read_text())["probes"].items()})
    tasks = all_tasks(cfg)
    configs = load_env_configs(tasks, OmegaConf.to_container(cfg.env_overrides),
                               {t: v for t, v in OmegaConf.to_container(cfg.task_overrides).items() if t in tasks})
    memoryless = [arm for arm, spec in cfg.arms.items() if spec.memory == "none"]
    budget = ", ".join(f"{name} {spec.steps} steps" for name, spec in cfg.training_sets.items())
    title = (f"Main job (budget {cfg.budget_name}): one checkpoint per arm and training set ({budget}; "
             f"{cfg.frames_per_step} frames per step)")
    text, _ = write_results(out_dir / "results", records, configs, memoryless=memoryless, title=title,
                            command=command, probes=probes or None)
    for training_set in cfg.training_sets:  # videos stay with their evaluation; link them from the results folder
        videos = out_dir / "evaluations" / training_set / "videos"
        for video in sorted(videos.glob("*.mp4")) if videos.exists() else []:
            target = out_dir / "results" / "videos" / video.name
            target.parent.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(video, target)
    return text


def run(cfg: DictConfig, command: str) -> str:
    out_dir = Path(cfg.out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    stages = Stages(cfg.python or sys.executable, out_dir)
    store = out_dir / "demos"
    collect(stages, cfg, store)
    runs = {name: {arm: train(stages, cfg, name, arm, spec, store) for arm, spec in cfg.arms.items()}
            for name in cfg.training_sets}
    for name in cfg.training_sets:
        evaluate(stages, cfg, name, runs[name], out_dir / "evaluations" / name)
    if cfg.state_studies:
        memory_sets = [n for n, spec in cfg.training_sets.items() if len(set(spec.tasks.values())) > 1]
        shared = [arm for arm, spec in cfg.arms.items() if spec.memory == "shared"]
        if not memory_sets or not shared:
            raise ValueError("state_studies=true needs an arm with memory: shared and a training set with two groups")
        state_studies(stages, cfg, memory_sets[0], runs[memory_sets[0]][shared[0]] / "checkpoints" / "last",
                      out_dir / "state_studies")
    text = "\n".join([merge_results(cfg, out_dir, command), "## Stage wall times", "", stages.table(), ""])
    if cfg.state_studies:
        text += "\n" + (out_dir / "state_studies" / "results.md").read_text()
    write_text_atomic(out_dir / "summary.md", text)
    return text


@hydra.main(config_path="configs", config_name="demo", version_base=None)
def main(cfg: DictConfig) -> None:
    logging.basicConfig(level=cfg.log_level, format="%(asctime)s %(name)s %(levelname)s %(message)s", force=True)
    print(run(cfg, "python recipes/demo.py " + " ".join(shlex.quote(a) for a in sys.argv[1:])))  # the job's result


if __name__ == "__main__":
    main()
