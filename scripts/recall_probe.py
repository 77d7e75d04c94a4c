"""Why retention past the window fails on the hard recall task: does W_t lose the cue, or does the model not answer?

    python scripts/recall_probe.py --variant plain --seeds 0,1,2 --out runs/recall_probe/plain.jsonl
    python scripts/recall_probe.py --variant query --seeds 0,1,2 --out runs/recall_probe/query.jsonl
    python scripts/recall_probe.py --variant query_varied --seeds 0,1,2 --out runs/recall_probe/query_varied.jsonl
    python scripts/recall_probe.py --table runs/recall_probe/plain.jsonl runs/recall_probe/query.jsonl

In the hard recall task (``cue_windows(every_frame=False)``) the chunk is 0 at every frame but the last
and the cue at the last one, and no input marks which frame is last: a model trained on T = 4 learns
"answer at the 4th frame", and the data says nothing about frames 5-17. So a high loss at gap 8 can
mean two things: W_t no longer holds the cue (the memory forgot), or it holds it and the model answers
the frame-1-2 answer (0) because nothing tells it this frame is the one that counts (the task's
extrapolation is undefined). This script separates them, per seed, after the recall test's training
(``recast_rl.benchmarks.recall``, as ``tests/objectives/test_recall.py`` runs it: ``fast`` flavour, ``tiny``,
T = 4, Adam 1e-3, warmup + cosine, clip 1, 1,500 steps, its seeding):

- ``loss / floor`` against the cue target (the test's figure) and against a 0 target at the decision
  frame (low: the model answers "not now");
- a linear probe of the cue from the fast state W_t the decision frame reads (all fields flattened; the
  progress probe's ridge, ``recast_rl.evaluation.probe.ridge_predict``, fit on 512 windows, sign accuracy on
  512 others): high accuracy = the memory still holds the cue, whatever the model answers.

``--variant query`` trains and evaluates the same task with one more task-state channel that is 1 at the
decision frame and 0 elsewhere (a query marker, as the button tasks' observation marks when a press is
due), so "when to answer" is in the input and retention past the window measures only the memory.
``--variant query_varied`` trains on ``query`` windows whose decision frame is drawn per window from 1 .. 3
(frames after it padded), so the read at the decision frame meets 0-2 distractor writes instead of always 2;
it is evaluated as ``query`` (the decision frame last, 3-15 distractors). ``--variant query_varied_cue`` also
draws the cue's frame per window (0 .. 2, the decision after it), evaluated as ``query`` too.
``--variant query_varied_t8`` is ``query_varied`` on T = 8 windows (decision frames 1 .. 7): a reference
outside the task's "trained on T = 4", to see whether a longer horizon in training buys gap 16.
``--variant query_varied_rep`` is ``query_varied`` whose training repeats each distractor frame's write (frames
t >= 1) r times, r drawn per frame from 1 .. ``WRITE_REPEATS`` (the same write features, each repeat a full
write step from the state the last one left): T = 4 windows whose reads meet up to 2 x 4 = 8 distractor writes,
as T = 8 windows' do, at T = 4's generation cost. Evaluated as ``query`` (one write per frame).
``--variant query_burn`` trains on ``query`` windows of 4 + T frames whose first 4 only advance the state (the
loss's ``burn_in``: truncated back-propagation through the last T = 4): half show the cue inside the burn-in
and the decision 4-7 frames later, half are ``query_varied`` windows after 4 blank frames; gaps 8 and 16 are
never seen in training. Evaluated as ``query``.
``--write-source generated`` writes W from the policy's own K-step generation (as at deployment) instead of
the replicas' noised-action features, in training and evaluation (records: ``query+generated``).
``--write-repeats N`` applies each training write 1 .. N times (``tests/objectives/test_retention.py`` is
``query_varied``, generated, 4).
One thread, about 2-4 minutes of one core per seed (noised writes; generated: 2.5-3).

An argparse loop, not a Hydra multirun as ``scripts/memory_sweep.py`` is: ``--save`` and ``--evaluate-saved``
pair a training pass with a later measuring pass over the same saved policies, and the documented runs
(docs/experiments/recall_training.md) append to the JSON-lines files these commands name; it is not converted.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import logging
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import torch

import recast_rl.objectives as objectives
from recast_rl.benchmarks.recall import LEARN_STEPS, last_frame_ratio, recall_policy, train_recall
from recast_rl.benchmarks.recall_data import (
    cue_windows,
    draw_cue,
    placed_query_windows,
    query_windows,
    varied_query_windows,
)
from recast_rl.evaluation.probe import ridge_predict
from recast_rl.evaluation.rollout import flat_state
from recast_rl.objectives import SequentialFlowMatchingLoss, squared_writes
from recast_rl.policy import RecastPolicy

logger = logging.getLogger("recall_probe")

H = 4
"""The chunk size of the recall task's policies (the ``tiny`` preset's)."""
GAPS = (3, 4, 8, 16)
"""Frames between the cue and the decision frame; 3 is the training window's last frame."""
PROBE_WINDOWS = 512
PROBE_RIDGE = 1e-2  # progress_probe's default
BURN_IN = 4
"""``query_burn``'s frames before the trained T = 4: its training gaps are 1 .. 7, so gaps 8 and 16 stay unseen."""
WRITE_REPEATS = 4
"""``query_varied_rep``'s most write steps per distractor frame in training."""


def windows_for(variant: str, batch: int, window: int, generator: torch.Generator, scale: float = 1.0):
    """The recall windows [B, T] and cue [B]; ``query`` appends the decision-frame marker channel."""
    if variant == "plain":
        return cue_windows(batch, window, H, generator, scale=scale)
    return query_windows(batch, window, H, generator, scale=scale)  # query_varied*, query_burn: evaluated as query


def varied_cue_query_windows(batch: int, window: int, generator: torch.Generator):
    """``query_varied`` windows whose cue frame c is drawn per window too, from 0 .. T-2, the decision frame then
    from c+1 .. T-1: the cue is written into a state that may already hold distractor writes."""
    cue = draw_cue(batch, generator)
    shown = torch.randint(0, window - 1, (batch,), generator=generator)  # [B] c
    decision = shown + 1 + (torch.rand(batch, generator=generator) * (window - 1 - shown)).long()  # [B] d
    return placed_query_windows(cue, window, shown, decision, H), cue


def burned_query_windows(batch: int, window: int, generator: torch.Generator, burn_in: int = BURN_IN):
    """``query`` windows of ``burn_in`` + T frames, trained with the loss's ``burn_in`` (the first ``burn_in``
    frames only advance the state, without a graph; truncated back-propagation through T frames). Per window,
    half show the cue at frame 0, inside the burn-in, and the decision at a trained frame drawn from
    ``burn_in`` .. ``burn_in`` + T - 1 (gaps ``burn_in`` .. ``burn_in`` + T - 1; no gradient reaches the cue's
    write, only the later writes and the read); the other half show it at frame ``burn_in``, the first trained
    frame, and the decision after it (``query_varied`` behind ``burn_in`` blank frames)."""
    length = burn_in + window
    cue = draw_cue(batch, generator)
    early = torch.rand(batch, generator=generator) < 0.5  # [B]
    shown = torch.where(early, 0, burn_in)  # [B] c
    first = torch.where(early, burn_in, burn_in + 1)  # [B] the earliest decision frame
    decision = first + (torch.rand(batch, generator=generator) * (length - first)).long()  # [B] d
    return placed_query_windows(cue, length, shown, decision, H), cue


@contextlib.contextmanager
def repeated_distractor_writes(most: int, generator: torch.Generator) -> Iterator[None]:
    """Inside: every unroll (``SequentialFlowMatchingLoss``, eager ``compile_step=False`` and ``write_repeats=1``
    only: it counts the calls of the objective's ``memory_step``) writes each frame t >= 1 r times, r drawn per
    frame from 1 .. ``most`` (the frame's write features each time; the guard after each); frame 0, the cue, once.
    The library's ``write_repeats`` repeats every write, the cue's included."""
    unroll, memory_step = objectives.unroll, objectives.memory_step
    frame = [0]

    def counted_unroll(*args: Any, **kwargs: Any) -> list:
        frame[0] = 0
        return unroll(*args, **kwargs)

    def repeated_step(memory: Any, fields: tuple[torch.Tensor, ...], write_features: torch.Tensor,
                      write_tau: torch.Tensor) -> tuple[torch.Tensor, ...]:
        repeats = 1 if frame[0] == 0 else int(torch.randint(1, most + 1, (), generator=generator))
        frame[0] += 1
        for i in range(repeats):
            if i:  # the guard the unroll runs after the last one
                batch = fields[0].shape[0]
                fields = objectives.state_fields(memory.guard(fields, torch.Size([batch]), fields[0].device))
            fields = memory_step(memory, fields, write_features, write_tau)
        return fields

    objectives.unroll, objectives.memory_step = counted_unroll, repeated_step
    try:
        yield
    finally:
        objectives.unroll, objectives.memory_step = unroll, memory_step


def label(variant: str, write_source: str, write_repeats: int = 1) -> str:
    """The records' variant name: ``plain`` / ``query``, ``+generated`` when the generation writes W,
    ``+repeats<N>`` with the objective's ``write_repeats``."""
    name = variant if write_source == "noised" else f"{variant}+{write_source}"
    return name + ("" if write_repeats == 1 else f"+repeats{write_repeats}")


def build(variant: str, memory: str, seed: int) -> RecastPolicy:
    """The recall test's policy (the query variants have one more task-state channel, the marker)."""
    return recall_policy(memory, seed, task_state_dim=1 if variant == "plain" else 2)


def train(policy: RecastPolicy, variant: str, seed: int, steps: int, write_source: str,
          write_repeats: int = 1) -> None:
    """The recall test's training (``train_recall``: same seeding, optimiser and schedule) on ``variant``'s
    windows."""
    def windows_fn(batch, window, _, data):
        if variant in ("query_varied", "query_varied_rep"):  # _rep: the same windows, its writes repeated below
            return varied_query_windows(batch, window, H, data)
        if variant == "query_varied_t8":  # a reference past the task's T = 4: decisions 1 .. 7 frames after the cue
            return varied_query_windows(batch, 2 * window, H, data)
        if variant == "query_varied_cue":
            return varied_cue_query_windows(batch, window, data)
        if variant == "query_burn":
            return burned_query_windows(batch, window, data)
        return windows_for(variant, batch, window, data)
    repeats = (repeated_distractor_writes(WRITE_REPEATS, torch.Generator().manual_seed(seed + 31))
               if variant == "query_varied_rep" else contextlib.nullcontext())
    with repeats:
        train_recall(policy, seed, steps, windows_fn=windows_fn, write_source=write_source,
                     burn_in=BURN_IN if variant == "query_burn" else 0, write_repeats=write_repeats)


@torch.no_grad()
def loss_ratio(policy: RecastPolicy, variant: str, gap: int, scale: float, write_source: str) -> float:
    """Decision-frame loss / floor on the test's 128 held-out windows, the decision chunk ``scale`` x cue."""
    windows_fn = cue_windows if variant == "plain" else query_windows  # every query variant: evaluated as query
    return last_frame_ratio(policy, gap, windows_fn=windows_fn, write_source=write_source, scale=scale)


@torch.no_grad()
def probe_accuracy(policy: RecastPolicy, variant: str, gap: int, write_source: str) -> float:
    """Held-out sign accuracy of a least-squares probe cue ~ W_t (the state the decision frame reads)."""
    windows, cue = windows_for(variant, 2 * PROBE_WINDOWS, gap + 1, torch.Generator().manual_seed(2024))
    steps = SequentialFlowMatchingLoss(policy, replicas=1, write_source=write_source,
                                       generator=torch.Generator().manual_seed(7)).unroll(windows)
    features, cue = flat_state(steps[-1].state).double(), cue.double()  # [2N, |W|], [2N]
    fit, test = slice(0, PROBE_WINDOWS), slice(PROBE_WINDOWS, None)
    predicted = ridge_predict(features[fit], cue[fit], features[test], PROBE_RIDGE)  # [N]
    return float((predicted.sign() == cue[test]).double().mean())


@torch.no_grad()
def write_sizes(policy: RecastPolicy, variant: str, write_source: str, frames: int = max(GAPS) + 1) -> list[float]:
    """Mean ‖W_{t+1} − W_t‖ over 128 windows for t = 0 .. frames − 2, each / the cue write's (t = 0)."""
    windows, _ = windows_for(variant, 128, frames, torch.Generator().manual_seed(12345))
    steps = SequentialFlowMatchingLoss(policy, replicas=4, write_source=write_source,
                                       generator=torch.Generator().manual_seed(99)).unroll(windows)
    sizes = squared_writes(steps).sqrt().mean(1)  # [T-1]
    return (sizes / sizes[0]).tolist()


def run(variant: str, seed: int, steps: int, save: Path | None, write_source: str, saved: bool = False,
        write_repeats: int = 1) -> dict:
    """Train (or, ``saved``, load the policy ``save`` holds for this run) and measure it."""
    start = time.time()
    policy = build(variant, "shared", seed)
    name = label(variant, write_source, write_repeats)
    path = None if save is None else save / f"{name}_seed{seed}_{steps}.pt"
    if saved:
        policy.load_state_dict(torch.load(path))
        seconds = None
    else:
        train(policy, variant, seed, steps, write_source, write_repeats)
        seconds = round(time.time() - start, 1)
        if path is not None:
            path.parent.mkdir(parents=True, exist_ok=True)
            torch.save(policy.state_dict(), path)
    result = {"variant": name, "seed": seed, "steps": steps, "seconds": seconds,
              "guard_trips": policy.memory.num_guard_resets,
              "cue": {g: loss_ratio(policy, variant, g, 1.0, write_source) for g in GAPS},
              "zero": {g: loss_ratio(policy, variant, g, 0.0, write_source) for g in GAPS},
              "probe": {g: probe_accuracy(policy, variant, g, write_source) for g in GAPS},
              "write_sizes": write_sizes(policy, variant, write_source)}
    logger.info("%s", result)
    return result


def per_frame_table(title: str, records: list[dict], frames: tuple[int, ...], cell) -> list[str]:
    """The lines of one table with a row per record and a column per write frame t: ``cell(record, t)``."""
    lines = ["", title, "", "| variant | seed | steps | " + " | ".join(f"t = {t}" for t in frames) + " |",
             "|---|---|---|" + "---|" * len(frames)]
    for r in sorted(records, key=lambda r: (r["variant"], r["seed"], r["steps"])):
        lines.append(f"| {r['variant']} | {r['seed']} | {r['steps']} | " + " | ".join(cell(r, t) for t in frames)
                     + " |")
    return lines


def table(paths: list[Path]) -> str:
    records = [json.loads(line) for path in paths for line in path.read_text().splitlines() if line.strip()]
    head = " | ".join(f"gap {g}: cue / zero / probe" for g in GAPS)
    out = [f"| variant | seed | steps | {head} | guard trips | s |", "|---|---|---|" + "---|" * len(GAPS) + "---|---|"]
    for r in sorted(records, key=lambda r: (r["variant"], r["seed"], r["steps"])):
        cells = " | ".join(f"{r['cue'][str(g)]:.3f} / {r['zero'][str(g)]:.3f} / {r['probe'][str(g)]:.2f}"
                           for g in GAPS)
        seconds = "-" if r["seconds"] is None else f"{r['seconds']:.0f}"
        out.append(f"| {r['variant']} | {r['seed']} | {r['steps']} | {cells} | {r['guard_trips']} | {seconds} |")
    out += per_frame_table("‖W_{t+1} − W_t‖ / ‖W_1 − W_0‖ (the write at frame t over the cue's, mean of 128 "
                           "windows):", records, (1, 2, 3, 4, 8, 15), lambda r, t: f"{r['write_sizes'][t]:.2f}")
    return "\n".join(out)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--variant", choices=("plain", "query", "query_varied", "query_varied_t8", "query_varied_cue",
                                              "query_varied_rep", "query_burn"), default="plain")
    parser.add_argument("--seeds", default="0,1,2")
    parser.add_argument("--steps", type=int, default=LEARN_STEPS)
    parser.add_argument("--out", type=Path)
    parser.add_argument("--write-source", choices=("noised", "generated"), default="noised",
                        help="what writes W, in training and evaluation (the recall test: noised)")
    parser.add_argument("--write-repeats", type=int, default=1,
                        help="SequentialFlowMatchingLoss(write_repeats=): each training write applied 1 .. N times "
                             "(records: +repeats<N>)")
    parser.add_argument("--save", type=Path, help="write each trained policy's state_dict here")
    parser.add_argument("--evaluate-saved", action="store_true",
                        help="measure the policies --save holds instead of training (no training time; guard "
                             "trips of the measurement only)")
    parser.add_argument("--table", type=Path, nargs="+", help="print the table of results files and exit")
    args = parser.parse_args()
    if args.table:
        print(table(args.table))
        return
    if args.variant == "query_varied_rep" and args.write_repeats != 1:
        parser.error("--variant query_varied_rep repeats the distractor writes itself: leave --write-repeats at 1")
    if args.evaluate_saved and args.save is None:
        parser.error("--evaluate-saved reads the policies of --save DIR: give it")
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(message)s", datefmt="%H:%M:%S")
    torch.set_num_threads(1)
    done = set()
    if args.out and args.out.exists():
        done = {(r["variant"], r["seed"], r["steps"]) for r in map(json.loads, args.out.read_text().splitlines()) if r}
    for seed in map(int, args.seeds.split(",")):
        name = label(args.variant, args.write_source, args.write_repeats)
        if (name, seed, args.steps) in done:
            continue
        result = run(args.variant, seed, args.steps, args.save, args.write_source, args.evaluate_saved,
                     args.write_repeats)
        if args.out:
            args.out.parent.mkdir(parents=True, exist_ok=True)
            with args.out.open("a") as f:
                f.write(json.dumps(result) + "\n")
    if args.out:
        print(table([args.out]))


if __name__ == "__main__":
    main()
