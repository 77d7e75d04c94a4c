"""Memory options on the synthetic recall task: one table of option sets x seeds (docs/results.md).

    python scripts/memory_sweep.py --sets paper,inner_norm --seeds 0,1,2 --window 4 --steps 1500 \
        --preset small --out runs/sweep/small_T4.jsonl       # appends one JSON line per run (resumable)
    python scripts/memory_sweep.py --table runs/sweep/small_T4.jsonl   # the Markdown table of a results file

The task (``recast_rl.benchmarks.recall``, ``cue_windows(every_frame=False)``): frame 0's task state
shows a ±1 cue, later frames show 0, and only the last frame's action chunk (the cue everywhere)
depends on it; earlier chunks are 0. A cue-blind predictor cannot beat the Bayes floor
(``cue_blind_floor``); Matched Base is trained as the control (set ``none``).

Per run: the held-out last-frame loss every ``--eval-every`` steps (128 windows, fixed noise), the
final loss as a fraction of the floor, the first step at which it fell below 10 % of the floor,
the largest ‖W_t − W_0‖/‖W_0‖ seen at evaluation, the guard's trips (``on_divergence="reset"``, so a
trip is counted instead of raised) and the wall time. Models trained on T = 4 are also evaluated
with 4, 8 and 16 frames between cue and decision (``--retention``). One thread per process: run two
processes side by side on a 2-core machine.
"""

from __future__ import annotations

import argparse
import json
import logging
import time
from pathlib import Path

import torch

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


def run(name: str, seed: int, args: argparse.Namespace) -> dict:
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


def table(path: Path) -> str:
    """Markdown: one row per (set, T), seeds side by side."""
    rows: dict[tuple, list[dict]] = {}
    for line in path.read_text().splitlines():
        record = json.loads(line)
        key = (record["set"], record["preset"], record["window"], record["steps"], record.get("lr", 3e-3),
               record.get("grad_clip", 0.0), record.get("schedule", "constant"))
        rows.setdefault(key, []).append(record)
    out = ["| option set | preset | T | steps | Adam lr, schedule | grad clip | "
           "last-frame loss / floor, final (best) per seed | "
           "first step < 10 % | max drift ratio | guard trips | retention @4/8/16 (first seed with it) | s per run |",
           "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for (name, preset_name, window, steps, lr, clip, schedule), records in rows.items():
        records.sort(key=lambda r: r["seed"])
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


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--sets", default="paper,inner_norm", help=f"comma list of {sorted(OPTION_SETS)}")
    parser.add_argument("--seeds", default="0,1,2")
    parser.add_argument("--preset", default="small")
    parser.add_argument("--window", type=int, default=4)
    parser.add_argument("--steps", type=int, default=1500)
    parser.add_argument("--batch", type=int, default=16)
    parser.add_argument("--lr", type=float, default=1e-3)
    parser.add_argument("--grad-clip", type=float, default=1.0, help="grad-norm clip (0: off; train.py: 1.0)")
    parser.add_argument("--schedule", choices=("constant", "cosine"), default="constant",
                        help="outer lr: constant, or train.py's warmup + cosine decay to 0.1 x lr")
    parser.add_argument("--eval-every", type=int, default=100)
    parser.add_argument("--retention", action="store_true", help="also evaluate gaps 4/8/16 at the end")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--out", type=Path)
    parser.add_argument("--table", type=Path, help="print the table of a results file and exit")
    args = parser.parse_args()
    if args.table:
        print(table(args.table))
        return
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(message)s", datefmt="%H:%M:%S")
    torch.set_num_threads(args.threads)
    unknown = [s for s in args.sets.split(",") if s not in OPTION_SETS]
    if unknown:
        parser.error(f"--sets: unknown option sets {unknown}: expected names from {sorted(OPTION_SETS)}")
    done = set()
    if args.out and args.out.exists():
        done = {(r["set"], r["seed"], r["preset"], r["window"], r["steps"], r.get("lr", 3e-3),
                 r.get("grad_clip", 0.0), r.get("schedule", "constant"))
                for r in map(json.loads, args.out.read_text().splitlines())}
    for name in args.sets.split(","):
        for seed in map(int, args.seeds.split(",")):
            if (name, seed, args.preset, args.window, args.steps, args.lr, args.grad_clip, args.schedule) in done:
                continue
            record = run(name, seed, args)
            if args.out:
                args.out.parent.mkdir(parents=True, exist_ok=True)
                with args.out.open("a") as f:
                    f.write(json.dumps(record) + "\n")
    if args.out:
        print(table(args.out))


if __name__ == "__main__":
    main()
