"""Memory options on the synthetic recall task: one table of option sets x seeds (docs/experiments/memory_flavour.md).

    python scripts/memory_sweep.py -m set=paper,inner_norm seed=0,1,2 window=4 steps=1500 preset=small \
        out=runs/sweep/small_T4      # one job per grid point, each its row in out/rows (rerun: resumes)
    python scripts/memory_sweep.py --table runs/sweep/small_T4        # the Markdown table of a folder's rows

A Hydra app (``scripts/configs/memory_sweep.yaml``): each job trains one (option set, seed) and writes its
row atomically (``recast_rl.cli.rows``); at the end of the run or sweep the table of every row in ``out``
is logged and written to ``out/table.md``. ``--table`` also reads the JSON-lines files of earlier runs.

The task (``recast_rl.benchmarks.recall``, ``cue_windows(every_frame=False)``): frame 0's task state
shows a ±1 cue, later frames show 0, and only the last frame's action chunk (the cue everywhere)
depends on it; earlier chunks are 0. A cue-blind predictor cannot beat the Bayes floor
(``cue_blind_floor``); Matched Base is trained as the control (set ``none``).

Per run: the held-out last-frame loss every ``eval_every`` steps (128 windows, fixed noise), the
final loss as a fraction of the floor, the first step at which it fell below 10 % of the floor,
the largest ‖W_t − W_0‖/‖W_0‖ seen at evaluation, the guard's trips (``on_divergence="reset"``, so a
trip is counted instead of raised) and the wall time. Models trained on T = 4 are also evaluated
with 4, 8 and 16 frames between cue and decision (``retention=true``). One thread per process: run two
sweeps over disjoint grids side by side on a 2-core machine (same ``out``: each row is its own file).
"""

from __future__ import annotations

import logging
import sys
import time

import hydra
import torch
from omegaconf import DictConfig

from recast_rl.benchmarks.recall import (
    EVAL_DATA_SEED,
    EVAL_NOISE_SEED,
    EVAL_REPLICAS,
    EVAL_WINDOWS,
    RecallRecipe,
    floor,
    recall_policy,
    train_recall,
)
from recast_rl.benchmarks.recall_data import cue_windows
from recast_rl.cli.rows import TableCallback, read_rows, run_row
from recast_rl.config import MEMORY_FLAVOURS
from recast_rl.objectives import SequentialFlowMatchingLoss, reduce_frame_losses
from recast_rl.policy import RecastPolicy
from recast_rl.train.schedules import InnerLrWarmup, WindowSchedule

logger = logging.getLogger("memory_sweep")

# name -> (memory kind, MemoryConfig overrides, schedule). Schedules: "window" curriculum T = 2 -> 4 -> T
# over the first 600 steps; "warmup": inner-lr warmup from 0.1 over 300 steps.
OPTION_SETS: dict[str, tuple[str, dict, dict]] = {
    "none": ("none", {}, {}),
    "paper": ("shared", {}, {}),
    "paper_lr1": ("shared", {"base_lr": 1.0}, {}),
    "inner_norm": ("shared", {"inner_norm": True}, {}),
    "inner_norm_rms": ("shared", {"inner_norm": True, "key_norm": "rms"}, {}),
    "inner_norm_bounded": ("shared", {"inner_norm": True, "step_size": "bounded", "max_lr": 1.0}, {}),
    "inner_norm_rms_bounded": ("shared", {"inner_norm": True, "key_norm": "rms", "step_size": "bounded",
                                          "max_lr": 1.0}, {}),
    "inner_norm_curriculum": ("shared", {"inner_norm": True}, {"window": True, "warmup": True}),
    # a strong read path at init: tanh(γ) = 0.76 and η = 1.5 (measured cue -> last velocity 6e-2 of ‖v‖ at
    # init at the small widths, vs 2e-5 for the paper's equations)
    "strong": ("shared", {"inner_norm": True, "key_norm": "rms", "step_size": "bounded", "max_lr": 3.0,
                          "read_gate_init": 1.0}, {}),
    "strong_no_inner_norm": ("shared", {"key_norm": "rms", "step_size": "bounded", "max_lr": 3.0,
                                        "read_gate_init": 1.0}, {}),
    "strong_wn": ("shared", {"inner_norm": True, "key_norm": "rms", "step_size": "bounded", "max_lr": 3.0,
                             "read_gate_init": 1.0, "weight_norm": True}, {}),
    "paper_gate1": ("shared", {"read_gate_init": 1.0}, {}),
    "strong_lr1": ("shared", {"inner_norm": True, "key_norm": "rms", "step_size": "bounded", "max_lr": 1.0,
                              "read_gate_init": 1.0}, {}),
    "strong_lr1_wn": ("shared", {"inner_norm": True, "key_norm": "rms", "step_size": "bounded", "max_lr": 1.0,
                                 "read_gate_init": 1.0, "weight_norm": True}, {}),
    **{f"flavour_{name}": ("shared", dict(options), {}) for name, options in MEMORY_FLAVOURS.items()},
}


def window_schedule(final: int, curriculum: bool) -> WindowSchedule:
    """T of the windows per step: the final T, or 2 -> 4 -> final over the first 600 steps."""
    if not curriculum:
        return WindowSchedule.parse(None, final)
    return WindowSchedule.parse([[0, min(2, final)], [300, min(4, final)], [600, final]], final)


#: the "warmup" schedule: the memory's step size from 0.1 x eta to eta over the first 300 steps
INNER_LR_WARMUP = InnerLrWarmup(steps=300, start=0.1)


@torch.no_grad()
def evaluate(policy: RecastPolicy, window: int, horizon: int) -> tuple[float, float]:
    """Held-out last-frame loss and the largest drift ratio over the windows' states."""
    windows, _ = cue_windows(EVAL_WINDOWS, window, horizon, torch.Generator().manual_seed(EVAL_DATA_SEED))
    loss = SequentialFlowMatchingLoss(policy, replicas=EVAL_REPLICAS,
                                      generator=torch.Generator().manual_seed(EVAL_NOISE_SEED))
    steps = loss.unroll(windows)
    drift_ratio = 0.0
    if policy.memory.has_state:
        init_norm = float(torch.sqrt(sum(w.pow(2).sum() for w in policy.memory.init_state.values())))
        drift_ratio = max(float(policy.memory.drift(step.state).max()) / init_norm for step in steps)
    return float(reduce_frame_losses(steps, windows)["loss_last_frame"]), drift_ratio


def run(name: str, seed: int, args: DictConfig) -> dict:
    """Train one option set on one seed; its row."""
    kind, overrides, schedule = OPTION_SETS[name]
    policy = recall_policy(kind, seed, preset=args.preset, flavour="paper", **overrides)  # the set's options only
    horizon = policy.config.expert.chunk_size
    floor_loss = floor(horizon)
    # --schedule cosine: train.py's warmup (50 steps) + cosine to 0.1 x lr at the last step; constant: none
    recipe = RecallRecipe(batch=args.batch, window=args.window, lr=args.lr, grad_clip=args.grad_clip,
                          lr_schedule=args.schedule, total_steps=args.steps,
                          window_schedule=window_schedule(args.window, schedule.get("window", False)),
                          inner_lr_warmup=INNER_LR_WARMUP if schedule.get("warmup") else None)
    start, first_below, max_drift, curve = time.time(), None, 0.0, []

    def evaluate_at(step: int) -> None:
        nonlocal first_below, max_drift
        if step % args.eval_every and step != args.steps:
            return
        value, drift = evaluate(policy, args.window, horizon)
        max_drift = max(max_drift, drift)
        curve.append((step, value / floor_loss))
        if first_below is None and value < 0.1 * floor_loss:
            first_below = step
        logger.info("%s seed %d T=%d step %d: last-frame %.4f (%.3f of floor), drift %.2f, trips %d, %.0fs",
                    name, seed, args.window, step, value, value / floor_loss, drift,
                    getattr(policy.memory, "num_guard_resets", 0), time.time() - start)

    train_recall(policy, seed, args.steps, recipe=recipe, data_seed=seed, noise_seed=seed, after_step=evaluate_at)
    record = {"set": name, "seed": seed, "preset": args.preset, "window": args.window, "steps": args.steps,
              "lr": args.lr, "batch": args.batch, "grad_clip": args.grad_clip, "schedule": args.schedule,
              "floor": floor_loss, "final_ratio": curve[-1][1], "first_below_10pct": first_below,
              "max_drift_ratio": max_drift, "guard_trips": getattr(policy.memory, "num_guard_resets", 0),
              "seconds": round(time.time() - start, 1), "curve": curve}
    if args.retention:
        record["retention"] = {gap: evaluate(policy, gap + 1, horizon)[0] / floor_loss for gap in (4, 8, 16)}
    return record


def table(records: list[dict]) -> str:
    """Markdown: one row per (set, T), seeds side by side."""
    rows: dict[tuple, list[dict]] = {}
    for record in records:
        key = (record["set"], record["preset"], record["window"], record["steps"], record.get("lr", 3e-3),
               record.get("grad_clip", 0.0), record.get("schedule", "constant"))
        rows.setdefault(key, []).append(record)
    out = ["| option set | preset | T | steps | Adam lr, schedule | grad clip | "
           "last-frame loss / floor, final (best) per seed | "
           "first step < 10 % | max drift ratio | guard trips | retention @4/8/16 (first seed with it) | s per run |",
           "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for (name, preset_name, window, steps, lr, clip, schedule), group in rows.items():
        records = sorted(group, key=lambda r: r["seed"])
        ratios = " / ".join(f"{r['final_ratio']:.3f} ({min(v for _, v in r['curve']):.3f})" for r in records)
        firsts = " / ".join(str(r["first_below_10pct"] or "-") for r in records)
        drift = max(r["max_drift_ratio"] for r in records)
        trips = sum(r["guard_trips"] for r in records)
        retention = next((r["retention"] for r in records if r.get("retention")), None)
        ret = " / ".join(f"{retention[g]:.3f}" for g in ("4", "8", "16")) if retention else "-"
        secs = sum(r["seconds"] for r in records) / len(records)
        out.append(f"| {name} | {preset_name} | {window} | {steps} | {lr:g}, {schedule} | {clip or '-'} | {ratios} | "
                   f"{firsts} | "
                   f"{drift:.2f} | "
                   f"{trips} | {ret} | {secs:.0f} |")
    return "\n".join(out)


class PrintTable(TableCallback):
    """The sweep's table on stdout, as ``--table`` prints it."""

    def emit(self, text: str) -> None:
        print(text)


@hydra.main(config_path="configs", config_name="memory_sweep", version_base=None)
def main(cfg: DictConfig) -> None:
    """One (option set, seed): its row in ``cfg.out``/rows, unless it is there."""
    if cfg.set not in OPTION_SETS:
        raise ValueError(f"set={cfg.set!r} is unknown: expected one of {sorted(OPTION_SETS)}")
    torch.set_num_threads(cfg.threads)
    run_row(cfg, f"{cfg.out}/rows", lambda: run(cfg.set, cfg.seed, cfg))


if __name__ == "__main__":
    if sys.argv[1:2] == ["--table"]:  # the table of sweep folders or JSON-lines files, no run
        print(table(read_rows(sys.argv[2:])))
    else:
        main()
