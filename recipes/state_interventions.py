"""The paper's state studies (Table 2, App. A.3-A.4) on one multi-task checkpoint (docs/evaluation.md).

    python recipes/state_interventions.py checkpoint=runs/recast/checkpoints/best \
        'envs=[ButtonSequence-T1,ButtonSequence-T2,ButtonCount,PushCube]' envs.PushCube.obs_mode=state \
        '+groups={ButtonSequence-T1: sequence, ButtonSequence-T2: sequence, ButtonCount: count, PushCube: manipulation}'

Per target task, on the same seeds and noise: ``full``; ``reset_each_call`` (W_0 before every
call); ``similar_task`` / ``other_task``: the final state of one complete rollout of a source
task from the same / another group (from W_0, same checkpoint, seed ``source_seed``, kept whatever
its outcome), saved as a fast-state snapshot and imported before the target's first call. The
source is never the target; a target with no task in its group (or no other group) gets ``n/a``.
"""

from __future__ import annotations

import logging
import shlex
import sys
from pathlib import Path

import hydra
from omegaconf import DictConfig, OmegaConf
from tqdm import tqdm

from recast_rl.cli import recipe_help
from recast_rl.cli.sweep import check_sweep_output
from recast_rl.core.atomic import write_text_atomic
from recast_rl.core.threads import set_threads
from recast_rl.envs.config import EnvConfig
from recast_rl.envs.config_groups import composed_env_configs, register_env_groups
from recast_rl.envs.tasks.config_ceiling import memoryless_ceiling_for
from recast_rl.evaluation.conditions import FULL, IMPORTED_CONDITIONS, OTHER_TASK, RESET_EACH_CALL, SIMILAR_TASK
from recast_rl.evaluation.metrics import EpisodeRecord, summarize_all
from recast_rl.evaluation.report import conditions_table, details_table, plot_success, write_json
from recast_rl.evaluation.rollout import evaluate_episodes
from recast_rl.evaluation.snapshot import save_fast_state, snapshot_from_policy_state
from recast_rl.evaluation.suite import LoadedPolicy, PolicySpec, load_policies, run_suite
from recast_rl.recipes.schemas import check_recipe_options

logger = logging.getLogger("state_interventions")
recipe_help.register()
register_env_groups()


def default_sources(groups: dict[str, str]) -> dict[str, dict[str, str | None]]:
    """Similar: the next task of the target's group (cyclic); other: the first task of the next group
    (cyclic over groups in order of appearance). ``None`` where no such task exists."""
    order = list(dict.fromkeys(groups.values()))
    members = {g: [t for t, tg in groups.items() if tg == g] for g in order}
    sources: dict[str, dict[str, str | None]] = {}
    for task, group in groups.items():
        same = members[group]
        similar = same[(same.index(task) + 1) % len(same)] if len(same) > 1 else None
        other = members[order[(order.index(group) + 1) % len(order)]][0] if len(order) > 1 else None
        sources[task] = {SIMILAR_TASK: similar, OTHER_TASK: other}
    return sources


def resolve_sources(groups: dict[str, str], configured: dict) -> dict[str, dict[str, str | None]]:
    sources = default_sources(groups)
    for target, chosen in configured.items():
        if target not in groups:
            raise ValueError(f"sources names target {target!r}, which is not in groups {sorted(groups)}")
        for condition, source in chosen.items():
            if condition not in IMPORTED_CONDITIONS:
                raise ValueError(f"sources.{target}.{condition}: expected one of {IMPORTED_CONDITIONS}")
            sources[target][condition] = source
    for target, chosen in sources.items():
        for condition, source in chosen.items():
            if source is None:
                continue
            if source not in groups:
                raise ValueError(f"sources.{target}.{condition}={source!r} is not in groups {sorted(groups)}")
            if source == target:
                raise ValueError(f"sources.{target}.{condition}: the source task must differ from the target")
            same = groups[source] == groups[target]
            if same != (condition == SIMILAR_TASK):
                need = "another" if same else "the same"
                raise ValueError(f"sources.{target}.{condition}={source!r} is in group {groups[source]!r}, the target "
                                 f"in {groups[target]!r}: {condition} needs {need} group")
    return sources


def source_snapshots(policy: LoadedPolicy, tasks: dict[str, EnvConfig], needed: set[str], cfg: DictConfig,
                     out_dir: Path) -> tuple[dict, list[EpisodeRecord]]:
    """One source rollout per needed task; its final state saved under ``out_dir/states/<task>``."""
    snapshots, records = {}, []
    for task in sorted(needed):
        final: dict = {}
        (record,) = evaluate_episodes(policy.policy, tasks[task], task=task, policy_label=policy.label, episodes=1,
                                      seed=cfg.source_seed, noise_seed=cfg.noise_seed, condition=FULL,
                                      final_states=final, train_seed=policy.train_seed, checkpoint=policy.checkpoint)
        meta = {"source_task": task, "seed": cfg.source_seed, "success": record.success, "calls": record.calls,
                "checkpoint": policy.checkpoint}
        snapshot = snapshot_from_policy_state(final[record.episode_seed], policy.policy, meta=meta)
        save_fast_state(out_dir / "states" / task, snapshot)
        logger.info("source %s (seed %d): %s after %d calls; state saved", task, cfg.source_seed,
                    "success" if record.success else record.failure, record.calls)
        snapshots[task] = snapshot
        records.append(record)
    return snapshots, records


def task_configs(cfg: DictConfig, groups: dict[str, str]) -> dict[str, EnvConfig]:
    """``envs=[A,B]`` composed, in ``groups`` order (one group per env)."""
    tasks = composed_env_configs(cfg)
    if set(tasks) != set(groups):
        raise ValueError(f"groups={groups} and envs={list(tasks)} name different envs: give one group per env")
    return {t: tasks[t] for t in groups}


def run(cfg: DictConfig, command: str) -> str:
    groups = {str(k): str(v) for k, v in OmegaConf.to_container(cfg.groups, resolve=True).items()}
    if len(groups) < 2:
        raise ValueError(f"groups={groups}: the state studies need at least two tasks")
    sources = resolve_sources(groups, OmegaConf.to_container(cfg.sources, resolve=True))
    tasks = task_configs(cfg, groups)
    (policy,) = load_policies([PolicySpec("policy", (str(cfg.checkpoint),))], use_ema=cfg.use_ema)
    if not policy.has_state:
        raise ValueError(f"checkpoint {cfg.checkpoint} is a Matched Base (no fast state): nothing to intervene on")
    out_dir = Path(cfg.out_dir)
    needed = {s for chosen in sources.values() for s in chosen.values() if s is not None}
    snapshots, source_records = source_snapshots(policy, tasks, needed, cfg, out_dir)

    imported = sum(s is not None for chosen in sources.values() for s in chosen.values())
    bar = tqdm(total=cfg.episodes * (2 * len(tasks) + imported), desc="state studies", unit="episode")
    records = run_suite([policy], tasks, episodes=cfg.episodes, seed=cfg.seed, noise_seed=cfg.noise_seed,
                        processes=cfg.processes, conditions=[FULL, RESET_EACH_CALL],
                        on_episode=lambda r: bar.update(1))
    for target, chosen in sources.items():
        for condition in IMPORTED_CONDITIONS:
            source = chosen[condition]
            if source is None:
                logger.info("%s: no %s source (groups %s)", target, condition, groups)
                continue
            records += evaluate_episodes(policy.policy, tasks[target], task=target, policy_label=policy.label,
                                         episodes=cfg.episodes, seed=cfg.seed, noise_seed=cfg.noise_seed,
                                         num_workers=cfg.num_workers, condition=condition,
                                         imported_state=snapshots[source].state, train_seed=policy.train_seed,
                                         checkpoint=policy.checkpoint, on_episode=lambda r: bar.update(1))
    bar.close()

    summaries = [s for s in summarize_all(records, {t: memoryless_ceiling_for(c) for t, c in tasks.items()})
                 if s.task != "all"]
    cell_sources = {(t, c): s for t, chosen in sources.items() for c, s in chosen.items() if s is not None}
    source_lines = [f"- {r.task}, seed {r.episode_seed}: {'success' if r.success else r.failure} "
                    f"after {r.calls} calls" for r in source_records]
    seeds = f"seeds {cfg.seed}..{cfg.seed + cfg.episodes - 1}"
    text = "\n".join([
        "# State studies", "", f"Command: `{command}`", "", f"Checkpoint: `{cfg.checkpoint}`; groups: {groups}", "",
        conditions_table(summaries, policy=policy.label, sources=cell_sources), "",
        f"Success % [Wilson 95%] over {cfg.episodes} episodes per cell, {seeds}.",
        "", "Source rollouts (their final state is what the imported conditions read first):", *source_lines, "",
        details_table(summaries), ""])
    write_text_atomic(out_dir / "results.md", text + "\n")
    write_json(out_dir / "episodes.json", [r.to_dict() for r in records])
    write_json(out_dir / "sources.json", [r.to_dict() for r in source_records])
    write_json(out_dir / "summary.json", [s.to_dict() for s in summaries])
    by_condition = [s.__class__(**{**s.__dict__, "policy": s.condition, "condition": FULL}) for s in summaries]
    plot_success(by_condition, out_dir / "success.png")
    return text


@hydra.main(config_path="configs", config_name="state_interventions", version_base=None)
def main(cfg: DictConfig) -> None:
    check_recipe_options(cfg, "state_interventions")  # every option's type and range, before anything is written
    logging.basicConfig(level=cfg.log_level, format="%(asctime)s %(name)s %(levelname)s %(message)s", force=True)
    check_sweep_output(cfg, "out_dir")
    set_threads(cfg.threads)
    print(run(cfg, "python recipes/state_interventions.py " + " ".join(shlex.quote(a) for a in sys.argv[1:])))


if __name__ == "__main__":
    main()
