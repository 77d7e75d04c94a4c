"""The main job (``make demo``): collect demos, train five arms on the budget's steps, evaluate them on
the same seeds, print the results table and the wall time of every stage (docs/demo.md).

    python recipes/demo.py                  # budget=small: the default
    python recipes/demo.py budget=full      # make demo-full: larger budgets + PushCube + state studies + probe

Every stage is one of the project's recipes, run as its own process with the overrides printed
before it starts, so each step can be rerun by hand:

1. ``collect_demos.py``: scripted-expert demos of every task (state observations) into one store, and
   the same episodes (same seeds) with the task's progress in the task state into a second store for
   the privileged arm (``privileged: true``);
2. ``train.py`` once per arm (Matched Base and the privileged oracle: the memory recipe without a memory;
   RecastVLA and the layer-local control: the CPU memory flavour and the memory recipe, here with noised
   writes (an arm's ``recipe_overrides``); RecastVLA with the paper's equations and recipe): each recipe's steps,
   windows per step and Adam lr from the budget (``training_sets.<set>.budgets``: docs/demo.md says how
   they were chosen), task-balanced windows, one seed, ``parallel_jobs`` processes at
   once with ``threads`` torch threads each; every arm's validation-loss curve goes into one figure;
3. ``evaluate.py``: every arm on every task on the same scene seeds and generation noise (the
   privileged arm in the privileged env), and Full vs Reset-each-call for ``reset_arms``; one stage
   per policy and condition group, each starting as soon as its arm is trained and a slot is free, so
   it can overlap the last arms' training (one queue of stages, ``Stages.run_parallel``);
4. (``budget=full``) ``state_interventions.py`` on the RecastVLA checkpoint.

A rerun resumes: the stores continue to their target, a finished arm is skipped, a started one
continues from its last checkpoint.
"""

from __future__ import annotations

import contextlib
import json
import logging
import math
import os
import shlex
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ThreadPoolExecutor, wait
from pathlib import Path
from typing import NamedTuple

import hydra
import yaml
from omegaconf import DictConfig, OmegaConf

from recast_rl.checkpoint import CheckpointError, read_checkpoint_metadata
from recast_rl.cli import recipe_help
from recast_rl.core.atomic import write_text_atomic
from recast_rl.core.validation import is_positive_int, require
from recast_rl.envs.config import load_env_configs
from recast_rl.evaluation.metrics import EpisodeRecord
from recast_rl.evaluation.probe import ProbeResult
from recast_rl.evaluation.suite import write_results
from recast_rl.recipes.schemas import check_recipe_options
from recast_rl.train.curves import LossHistory, plot_curves, plot_success_curves

logger = logging.getLogger("demo")
recipe_help.register()
RECIPES = Path(__file__).resolve().parent


def yaml_flow(value: object) -> str:
    """A Hydra override value in YAML flow style (``{a: 1, b: [x, y]}``)."""
    text = yaml.safe_dump(value, default_flow_style=True, width=10_000, sort_keys=False).strip()
    return text.removesuffix("\n...")  # a scalar's document-end marker


def recipe_window(recipe: str) -> int:
    return int(yaml.safe_load((RECIPES / "configs" / "recipe" / f"{recipe}.yaml").read_text())["window"])


class Budget(NamedTuple):
    """One recipe's budget in a training set: optimiser steps, windows per step and (optionally) Adam's lr."""

    steps: int
    windows: int
    lr: float | None = None  # None: train.py's optim.lr (or what train_overrides sets)


def arm_budget(cfg: DictConfig, training_set: str, recipe: str) -> Budget:
    """The :class:`Budget` of ``recipe`` in ``training_set`` (``training_sets.<set>.budgets``)."""
    budgets = cfg.training_sets[training_set].get("budgets") or {}
    if recipe not in budgets:
        raise ValueError(f"training_sets.{training_set}.budgets has no entry for recipe {recipe!r} (it has "
                         f"{sorted(budgets)}): expected {{{recipe}: {{steps: N, windows: B, lr: LR}}}} (lr optional)")
    where = f"training_sets.{training_set}.budgets.{recipe}"
    unknown = sorted(set(budgets[recipe]) - set(Budget._fields))
    require(not unknown, where, OmegaConf.to_container(budgets[recipe]), f"only the fields {list(Budget._fields)}")
    steps, windows, lr = (budgets[recipe].get(name) for name in Budget._fields)
    for name, value in (("steps", steps), ("windows", windows)):
        require(is_positive_int(value), f"{where}.{name}", value, "an int >= 1")
    if lr is not None:
        require(isinstance(lr, float) and math.isfinite(lr) and lr > 0, f"{where}.lr", lr,
                "a finite float > 0 (Adam's learning rate for this recipe's arms) or null")
    return Budget(steps, windows, lr)


def budget_line(cfg: DictConfig) -> str:
    """Every set's per-recipe budget as steps x windows x T = frames (window positions, padding included)."""
    parts = []
    for name in cfg.training_sets:
        recipes = sorted({spec.recipe for spec in arms_for(cfg, name).values()})
        terms = []
        for recipe in recipes:
            steps, windows, lr = arm_budget(cfg, name, recipe)
            window = recipe_window(recipe)
            terms.append(f"{recipe} {steps} x {windows} x T={window} = {steps * windows * window // 1000}k frames"
                         + ("" if lr is None else f" at lr {lr:g}"))
        parts.append(f"{name}: " + ", ".join(terms))
    return "; ".join(parts)


class Job(NamedTuple):
    """One stage: ``recipes/<recipe>`` with ``overrides``, started once the stages named in ``after`` finished."""

    name: str
    recipe: str
    overrides: list[str]
    after: tuple[str, ...] = ()


class Stages:
    """Runs recipe processes (one at a time or several at once) and records each stage's wall time and the CPU
    time it used (its process and the workers it waited for: user + system, from ``os.wait4``), so the table
    shows where a 2-core machine's core-minutes went even when stages overlap."""

    def __init__(self, python: str, out_dir: Path) -> None:
        self.python = python
        self.out_dir = out_dir
        self.times: list[dict] = []

    def run(self, name: str, recipe: str, overrides: list[str]) -> float:
        return self.run_parallel([Job(name, recipe, overrides)], max_jobs=1)[0]

    def run_parallel(self, jobs: Sequence[Job], max_jobs: int) -> list[float]:
        """Run the jobs, at most ``max_jobs`` at once, each as soon as the jobs it comes ``after`` have
        finished (in list order among the ready ones); each job's wall time.

        Each running stage has a thread blocked in :func:`reap` on its process, so the queue wakes when a
        stage ends (``concurrent.futures.wait``), not on a timer. ``after`` names that are not in ``jobs``
        (stages finished by an earlier run) are already done. A failed job stops the others and raises
        ``CalledProcessError`` naming it."""
        names = {job.name for job in jobs}
        pending, seconds, done = list(enumerate(jobs)), [0.0] * len(jobs), set()
        running: dict[Future, tuple[int, subprocess.Popen, float, list[str]]] = {}
        started = time.perf_counter()
        with ThreadPoolExecutor(max_workers=max(1, max_jobs), thread_name_prefix="stage-wait") as waiters:
            try:
                while pending or running:
                    ready = [(i, job) for i, job in pending if names.isdisjoint(set(job.after) - done)]
                    if not ready and not running:
                        raise ValueError(f"stages {[job.name for _, job in pending]} wait for each other")
                    for index, job in ready[:max(0, max_jobs - len(running))]:
                        pending.remove((index, job))
                        argv = [self.python, str(RECIPES / job.recipe), *job.overrides]
                        logger.info("stage %s: %s", job.name, " ".join(shlex.quote(a) for a in argv))
                        # its own process group, so a stop also reaches the stage's own workers (evaluation pools)
                        process = subprocess.Popen(argv, start_new_session=True)
                        running[waiters.submit(reap, process)] = (index, process, time.perf_counter(), argv)
                    finished, _ = wait(running, return_when=FIRST_COMPLETED)
                    for future in finished:
                        index, _, start, argv = running.pop(future)
                        returncode, cpu_seconds = future.result()
                        if returncode != 0:
                            raise subprocess.CalledProcessError(returncode, argv)
                        seconds[index] = self.record(jobs[index].name, time.perf_counter() - start, "ran",
                                                     cpu_seconds)
                        done.add(jobs[index].name)
            finally:  # a failed stage (or an interrupt) stops every running one, with its workers
                for _, process, _, _ in running.values():
                    with contextlib.suppress(ProcessLookupError):
                        os.killpg(process.pid, signal.SIGKILL)
                wait(running)  # their waiting threads reap them
        if len(jobs) > 1:
            logger.info("%d stages in %.1f s wall time (%d at once)", len(jobs), time.perf_counter() - started,
                        max_jobs)
        return seconds

    def record(self, name: str, seconds: float, status: str, cpu_seconds: float | None = None) -> float:
        """Log and store one stage's wall time (and CPU time when it ran; ``None`` for a skipped stage)."""
        entry = {"stage": name, "seconds": round(seconds, 1), "status": status}
        if cpu_seconds is not None:
            entry["cpu_seconds"] = round(cpu_seconds, 1)
        self.times.append(entry)
        logger.info("stage %s: %s in %.1f s%s", name, status, seconds,
                    "" if cpu_seconds is None else f" ({cpu_seconds:.1f} s of CPU)")
        write_text_atomic(self.out_dir / "stage_times.yaml", yaml.safe_dump(self.times, sort_keys=False))
        return seconds

    def table(self, wall_seconds: float | None = None) -> str:
        minutes = lambda s: "-" if s is None else f"{s / 60:.1f} min ({s:.0f} s)"  # noqa: E731
        lines = ["| stage | wall time | CPU time | status |", "|---|---|---|---|"]
        lines += [f"| {t['stage']} | {minutes(t['seconds'])} | {minutes(t.get('cpu_seconds'))} | {t['status']} |"
                  for t in self.times]
        total = sum(t["seconds"] for t in self.times)
        cpu = sum(t.get("cpu_seconds", 0.0) for t in self.times)
        lines.append(f"| sum of stages | {minutes(total)} | {minutes(cpu)} | |")
        if wall_seconds is not None:
            lines.append(f"| total wall time (stages in parallel where they can be) | {minutes(wall_seconds)} | | |")
        return "\n".join(lines)


def reap(process: subprocess.Popen) -> tuple[int, float]:
    """Wait for a stage process to end and reap it: ``(return code, CPU seconds)``. The CPU time (user +
    system) covers the process and every descendant it waited for, e.g. an evaluation's pool."""
    _, status, usage = os.wait4(process.pid, 0)
    process.returncode = os.waitstatus_to_exitcode(status)  # reaped: Popen must not wait for it again
    return process.returncode, usage.ru_utime + usage.ru_stime


def finished_step(run_dir: Path) -> int | None:
    """The step of ``run_dir``'s last checkpoint (None when there is none)."""
    last = run_dir / "checkpoints" / "last"
    if not last.exists():
        return None
    try:
        return int(read_checkpoint_metadata(last)["step"])
    except CheckpointError as err:
        raise CheckpointError(f"{last} cannot be read ({err}); remove {run_dir} to train this arm again") from err


def set_tasks(cfg: DictConfig, training_set: str) -> dict[str, str]:
    """The env configs ``training_set`` trains on, ``{env config: group}`` (its store holds these)."""
    return {str(task): str(group) for task, group in cfg.training_sets[training_set].tasks.items()}


def evaluated_tasks(cfg: DictConfig, training_set: str) -> dict[str, str]:
    """The env configs the set's arms are evaluated on, ``{env config: group}``: ``evaluate`` when the set
    names it (e.g. held-out programs beside the training distribution), else its training tasks."""
    evaluate = cfg.training_sets[training_set].get("evaluate")
    if evaluate is None:
        return set_tasks(cfg, training_set)
    require(isinstance(evaluate, DictConfig) and len(evaluate) > 0, f"training_sets.{training_set}.evaluate",
            evaluate, "a non-empty mapping {env config: group}, or null for the set's own tasks")
    return {str(task): str(group) for task, group in evaluate.items()}


def held_out_tasks(cfg: DictConfig, training_set: str) -> list[str]:
    """The evaluated env configs the set does not train on: evaluate.py runs them with ``held_out=true``,
    which refuses one whose programs are in the set's store."""
    trained = set_tasks(cfg, training_set)
    return [t for t in evaluated_tasks(cfg, training_set) if t not in trained]


def result_task(task: str, held_out: bool) -> str:
    """A task's name in the evaluation records and tables (evaluate.py marks held-out tasks)."""
    return f"{task} (held out)" if held_out else task


def result_tasks(cfg: DictConfig) -> dict[str, str]:
    """``{name in the results: env config}`` over every training set; a task evaluated the same way by two
    sets is refused (their arms' rows would share a name)."""
    names: dict[str, str] = {}
    for training_set in cfg.training_sets:
        held = held_out_tasks(cfg, training_set)
        for task in evaluated_tasks(cfg, training_set):
            name = result_task(task, task in held)
            if name in names:
                raise ValueError(f"task {name!r} is evaluated by two training sets (the second: {training_set!r}): "
                                 "evaluate it in one of them")
            names[name] = task
    return names


def demos_per_task(cfg: DictConfig, training_set: str) -> int:
    """The set's ``demos_per_task`` when it names one, else the budget's."""
    count = cfg.training_sets[training_set].get("demos_per_task", cfg.demos_per_task)
    require(is_positive_int(count), f"training_sets.{training_set}.demos_per_task", count, "an int >= 1")
    return count


def is_privileged(spec: DictConfig) -> bool:
    return bool(spec.get("privileged", False))


def env_overrides(cfg: DictConfig, privileged: bool) -> dict:
    overrides = dict(OmegaConf.to_container(cfg.env_overrides))
    return {**overrides, "privileged_progress": True} if privileged else overrides


def overrides_for_envs(cfg: DictConfig, tasks: list[str], privileged: bool = False, group: str = "envs") -> list[str]:
    """The stage's env configs, the Hydra way: ``envs=[A,B]`` and ``++envs.A.FIELD=VALUE`` for every field of
    ``env_overrides`` (and ``privileged_progress``) and of ``task_overrides[A]``; a mapping sets its entries
    one by one (``++envs.A.task_kwargs.KEY=VALUE``), so it adds to the env config's own instead of replacing
    it. ``group="held_out_envs"``: ``envs@held_out_envs=[A,B]`` and ``++held_out_envs.A.FIELD=VALUE``
    (evaluate.py's held-out tasks)."""
    task_overrides = OmegaConf.to_container(cfg.task_overrides)
    fields = [f"++{group}.{t}.{name}={yaml_flow(value)}" for t in tasks for name, value in
              {**dotted(env_overrides(cfg, privileged)), **dotted(task_overrides.get(t, {}))}.items()]
    selection = "envs" if group == "envs" else f"envs@{group}"
    return [f"{selection}=[{','.join(tasks)}]", *fields]


def dotted(fields: dict, prefix: str = "") -> dict[str, object]:
    """``{"a": {"b": 1}, "c": 2}`` -> ``{"a.b": 1, "c": 2}`` (an empty mapping stays one value)."""
    out: dict[str, object] = {}
    for name, value in fields.items():
        if isinstance(value, dict) and value:
            out.update(dotted(value, f"{prefix}{name}."))
        else:
            out[f"{prefix}{name}"] = value
    return out


def arms_for(cfg: DictConfig, training_set: str) -> dict[str, DictConfig]:
    """The arms trained on ``training_set``: privileged ones only where the set has ``privileged_arms: true``
    (the button tasks publish their progress; PushCube has none)."""
    with_privileged = cfg.training_sets[training_set].get("privileged_arms", False)
    return {arm: spec for arm, spec in cfg.arms.items() if with_privileged or not is_privileged(spec)}


Store = tuple[str, bool]  # (training set, privileged)


def stores(cfg: DictConfig) -> dict[Store, Path]:
    """``{(training set, privileged): store}``: each set's plain store ``demos/<set>``, and its privileged one
    ``demos_privileged/<set>`` when the set trains a privileged arm. A store per set keeps a set's held-out
    programs out of another set's store, which evaluate.py's ``held_out=true`` check reads."""
    out: dict[Store, Path] = {}
    for name in cfg.training_sets:
        out[(name, False)] = Path(cfg.out_dir) / "demos" / name
        if any(is_privileged(spec) for spec in arms_for(cfg, name).values()):
            out[(name, True)] = Path(cfg.out_dir) / "demos_privileged" / name
    return out


def collect(stages: Stages, cfg: DictConfig, targets: dict[Store, Path]) -> None:
    """Every store, side by side; a set's plain and privileged stores from the same seeds (the same expert
    episodes)."""
    jobs = []
    for (training_set, privileged), store in targets.items():
        tasks = list(set_tasks(cfg, training_set))
        jobs.append(Job(f"collect demos {training_set}{' (privileged)' if privileged else ''}", "collect_demos.py", [
            *overrides_for_envs(cfg, tasks, privileged), f"episodes={demos_per_task(cfg, training_set)}",
            f"out_dir={store}", f"threads={cfg.threads}"]))
    stages.run_parallel(jobs, cfg.parallel_jobs)


def train_stage(training_set: str, arm: str) -> str:
    """The stage name of an arm's training (what its evaluation waits for)."""
    return f"train {training_set}/{arm}"


def recipe_overrides(arm: str, spec: DictConfig) -> dict:
    """The arm's ``recipe_overrides``: recipe fields for train.py (``recipe.KEY=VALUE``). ``window`` is
    refused: the stage order and the budget line read it from the recipe file."""
    overrides = OmegaConf.to_container(spec.get("recipe_overrides") or OmegaConf.create({}))
    require(isinstance(overrides, dict) and "window" not in overrides, f"arms.{arm}.recipe_overrides", overrides,
            "a mapping of recipe fields other than window (a recipe file of its own for another T)")
    return overrides


def train_job(stages: Stages, cfg: DictConfig, training_set: str, arm: str, spec: DictConfig,
              store: Path) -> tuple[Path, Job | None]:
    """The arm's run directory, and its train.py job (None when it already finished)."""
    run_dir = Path(cfg.out_dir) / "runs" / training_set / arm
    steps, windows, lr = arm_budget(cfg, training_set, spec.recipe)
    name = train_stage(training_set, arm)
    done = finished_step(run_dir)
    if done is not None and done >= steps:
        stages.record(name, 0.0, f"skipped (finished at step {done})")
        return run_dir, None
    tasks = OmegaConf.to_container(cfg.training_sets[training_set].tasks)
    return run_dir, Job(name, "train.py", [
        f"data={store}", f"policy={cfg.policy}", f"memory={spec.memory}", f"recipe={spec.recipe}",
        f"memory_flavour={spec.get('memory_flavour', 'paper')}",
        f"compile_step={str(spec.get('compile_step', False)).lower()}",
        f"++encoder={yaml_flow(OmegaConf.to_container(cfg.encoder))}",
        f"steps={steps}", f"batch_size={windows}",
        f"balance={cfg.balance}", f"++tasks={yaml_flow(tasks)}", f"seed={cfg.train_seed}", f"threads={cfg.threads}",
        *[f"recipe.{key}={yaml_flow(value)}" for key, value in recipe_overrides(arm, spec).items()],
        f"out_dir={run_dir}", f"resume={str(done is not None).lower()}", *cfg.train_overrides,
        *([] if lr is None else [f"optim.lr={lr:g}"]),  # after train_overrides: the budget's lr wins
    ])


def train_jobs(stages: Stages, cfg: DictConfig, targets: dict[Store, Path]) -> tuple[dict[str, dict[str, Path]],
                                                                                 list[Job]]:
    """Every arm of every training set: ``{set: {arm: run dir}}`` and the train.py jobs of the arms that
    have not finished, longest first, so the parallel slots finish close together: the arms with a memory
    before those without (a write and reads at every position), each by its recipe's window (a recipe's cost
    grows with it: T=16 unrolls are the slowest). The main job: recast and layer_local, then recast_paper,
    then Matched Base and the oracle (docs/experiments/main_job_history.md)."""
    runs: dict[str, dict[str, Path]] = {}
    jobs = []
    for name in cfg.training_sets:
        runs[name] = {}
        for arm, spec in arms_for(cfg, name).items():
            runs[name][arm], job = train_job(stages, cfg, name, arm, spec, targets[(name, is_privileged(spec))])
            jobs += [((spec.memory != "none", recipe_window(spec.recipe)), job)] if job is not None else []
    jobs.sort(key=lambda item: item[0], reverse=True)  # stable: config order among equals
    return runs, [job for _, job in jobs]


class Evaluation(NamedTuple):
    """One evaluate.py stage: one policy (``label``: the arm, ``<arm>_privileged`` in the privileged env) of one
    group (``plain``, ``privileged``, ``reset``), written to ``folder``."""

    job: Job
    folder: Path


def evaluation_groups(cfg: DictConfig, runs: dict[str, Path]) -> dict[str, tuple[dict[str, tuple[str, list[str]]],
                                                                                bool, list[str]]]:
    """``{group: ({label: (arm, checkpoints)}, privileged, conditions)}``: the plain arms, the privileged arms in
    the privileged env (labelled ``<arm>_privileged``), and ``reset_arms`` under reset_each_call (when the
    budget's conditions name it)."""
    checkpoints = {arm: [str(run / "checkpoints" / "last")] for arm, run in runs.items()}
    plain = {arm: (arm, c) for arm, c in checkpoints.items() if not is_privileged(cfg.arms[arm])}
    privileged = {f"{arm}_privileged": (arm, c) for arm, c in checkpoints.items() if is_privileged(cfg.arms[arm])}
    groups = {"plain": (plain, False, ["full"])}
    if privileged:
        groups["privileged"] = (privileged, True, ["full"])
    unknown = sorted(set(cfg.reset_arms) - set(plain))
    if unknown:
        raise ValueError(f"reset_arms={list(cfg.reset_arms)} names {unknown}: expected arms of `arms` that are not "
                         f"privileged ({sorted(plain)})")
    extra = [c for c in cfg.conditions if c != "full"]
    if extra and cfg.reset_arms:
        groups["reset"] = ({arm: plain[arm] for arm in cfg.reset_arms}, False, extra)
    return groups


def evaluations(cfg: DictConfig, training_set: str, runs: dict[str, Path], folder: Path) -> list[Evaluation]:
    """The evaluate.py stages of one training set: one per policy and group, each after its arm's training,
    written to ``folder/<group>/<label>``. One stage per policy (each with ``processes`` processes of its own;
    0: in the stage's process) lets an evaluation start as soon as its arm is trained, and keeps the queue's
    ``parallel_jobs`` processes on the cores instead of a stage's workers beside other stages
    (docs/experiments/main_job_history.md, "The same job at 02ef90b")."""
    held = held_out_tasks(cfg, training_set)
    seen = [t for t in evaluated_tasks(cfg, training_set) if t not in held]
    planned = []
    for group, (policies, privileged, conditions) in evaluation_groups(cfg, runs).items():
        envs = [*overrides_for_envs(cfg, seen, privileged)] if seen else ["envs=[]"]
        if held:
            envs += ["held_out=true", *overrides_for_envs(cfg, held, privileged, group="held_out_envs")]
        for label, (arm, checkpoints) in policies.items():
            out = folder / group / label
            planned.append(Evaluation(Job(f"evaluate {training_set}/{label} ({group})", "evaluate.py", [
                f"++policies={yaml_flow({label: checkpoints})}", *envs,
                f"episodes={cfg.episodes}", f"seed={cfg.eval_seed}",
                f"processes={cfg.processes}", f"num_workers={cfg.num_workers}",
                f"conditions=[{','.join(conditions)}]",
                f"probe={str(cfg.probe and group == 'plain').lower()}",
                f"videos={cfg.videos if group != 'reset' else 0}", f"threads={cfg.threads}", f"out_dir={out}",
                f"title='Evaluation of {label} on the {training_set} training set ({group})'"],
                after=(train_stage(training_set, arm),)), out))
    return planned


def state_studies(stages: Stages, cfg: DictConfig, training_set: str, checkpoint: Path, results: Path) -> None:
    groups = OmegaConf.to_container(cfg.training_sets[training_set].tasks)
    stages.run("state studies", "state_interventions.py", [
        f"checkpoint={checkpoint}", f"++groups={yaml_flow(groups)}", *overrides_for_envs(cfg, list(groups)),
        f"episodes={cfg.episodes}", f"seed={cfg.eval_seed}", f"processes={cfg.state_studies_processes}",
        f"out_dir={results}",
    ])


def merge_results(cfg: DictConfig, out_dir: Path, command: str, folders: dict[str, list[Path]]) -> str:
    """One results folder (``out_dir/results``) over the evaluation folders of every training set
    (``folders``: ``{training set: [folder]}``, each written by one evaluate.py stage)."""
    records, probes, videos = [], {}, []
    for training_set, written in folders.items():
        for folder in written:
            records += [EpisodeRecord.from_dict(r) for r in json.loads((folder / "episodes.json").read_text())]
            probes.update({f"{k} [{training_set}]": ProbeResult(**v)
                           for k, v in json.loads((folder / "summary.json").read_text())["probes"].items()})
            videos += sorted(folder.glob("videos/*.mp4"))
    names = result_tasks(cfg)
    tasks = sorted(set(names.values()))
    loaded = load_env_configs(tasks, OmegaConf.to_container(cfg.env_overrides),
                              {t: v for t, v in OmegaConf.to_container(cfg.task_overrides).items() if t in tasks})
    configs = {name: loaded[task] for name, task in names.items()}
    memoryless = [arm for arm, spec in cfg.arms.items() if spec.memory == "none" and not is_privileged(spec)]
    title = (f"Main job (budget {cfg.budget_name}, policy {cfg.policy}): one checkpoint per arm and training set "
             f"({budget_line(cfg)})")
    text, _ = write_results(out_dir / "results", records, configs, memoryless=memoryless, title=title,
                            command=command, probes=probes or None)
    for video in videos:  # videos stay with their evaluation; a copy goes into the results folder
        target = out_dir / "results" / "videos" / video.name
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(video, target)
    return text


def plot_learning_curves(runs: dict[str, dict[str, Path]], results: Path) -> list[Path]:
    """Every arm's train/validation loss curves, one figure per training set (and closed-loop success curves
    where the arms recorded them): ``results/learning_curves_<set>.png``."""
    figures = []
    for name, arms in runs.items():
        histories = [(arm, LossHistory.load(run_dir)) for arm, run_dir in arms.items()]
        figures.append(plot_curves(histories, results / f"learning_curves_{name}.png", smooth=10,
                                   title=f"training set {name}: loss per arm (validation: EMA, each arm's recipe)"))
        if any(history.success for _, history in histories):
            figures.append(plot_success_curves(histories, results / f"success_curves_{name}.png",
                                               title=f"training set {name}: closed-loop success during training"))
    return figures


def run(cfg: DictConfig, command: str) -> str:
    started = time.perf_counter()
    out_dir = Path(cfg.out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    stages = Stages(cfg.python or sys.executable, out_dir)
    targets = stores(cfg)
    collect(stages, cfg, targets)
    runs, jobs = train_jobs(stages, cfg, targets)
    planned = {name: evaluations(cfg, name, runs[name], out_dir / "evaluations" / name) for name in cfg.training_sets}
    # training first where it is ready; an evaluation starts once its arm is trained and a slot is free
    stages.run_parallel(jobs + [e.job for of_set in planned.values() for e in of_set], cfg.parallel_jobs)
    if cfg.state_studies:
        memory_sets = [n for n, spec in cfg.training_sets.items() if len(set(spec.tasks.values())) > 1]
        shared = [arm for arm, spec in cfg.arms.items() if spec.memory == "shared"]
        if not memory_sets or not shared:
            raise ValueError("state_studies=true needs an arm with memory: shared and a training set with two groups")
        state_studies(stages, cfg, memory_sets[0], runs[memory_sets[0]][shared[0]] / "checkpoints" / "last",
                      out_dir / "state_studies")
    text = merge_results(cfg, out_dir, command, {name: [e.folder for e in of_set] for name, of_set in planned.items()})
    figures = plot_learning_curves(runs, out_dir / "results")
    text = "\n".join([text, "Learning curves: " + ", ".join(f"`{f}`" for f in figures), "",
                      "## Stage wall times", "", stages.table(time.perf_counter() - started), ""])
    if cfg.state_studies:
        text += "\n" + (out_dir / "state_studies" / "results.md").read_text()
    write_text_atomic(out_dir / "summary.md", text)
    return text


@hydra.main(config_path="configs", config_name="demo", version_base=None)
def main(cfg: DictConfig) -> None:
    check_recipe_options(cfg, "demo")  # every option's type and range, before anything is written
    logging.basicConfig(level=cfg.log_level, format="%(asctime)s %(name)s %(levelname)s %(message)s", force=True)
    print(run(cfg, "python recipes/demo.py " + " ".join(shlex.quote(a) for a in sys.argv[1:])))  # the job's result


if __name__ == "__main__":
    main()
