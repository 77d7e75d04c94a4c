"""Where a deployment call's memory time goes: wall time of the reads and of the write inside one call.

    python benchmarks/call_regions.py --presets small --batches 1 8 --repeats 50

Builds ``benchmarks/policy_call.py``'s calls (Matched Base and RecastVLA, the same weights' shapes), times
``memory.read`` and ``memory.update`` inside each RecastVLA call with ``time.perf_counter`` wrappers, and
the whole calls interleaved (base, shared, base, ...). Prints per call: both calls' medians, the memory's
extra time, and the part of it spent in the K·J reads and in the one write (with its guard). One thread.
The wrappers add two clock reads per region, a few microseconds per call.
"""

from __future__ import annotations

import argparse
import functools
import statistics
import time

import torch
from policy_call import build  # benchmarks/policy_call.py: run as a script, this folder is on the path

from recast_rl.model.memory import _FastWeightMemory

REGIONS = ("read", "update")


def instrument(seconds: dict[str, float]) -> None:
    """Wrap ``_FastWeightMemory.read`` / ``update`` so every call adds its wall time to ``seconds``."""
    for name in REGIONS:
        method = getattr(_FastWeightMemory, name)

        @functools.wraps(method)
        def timed(*args, _method=method, _name=name, **kwargs):
            start = time.perf_counter()
            out = _method(*args, **kwargs)
            seconds[_name] += time.perf_counter() - start
            return out

        setattr(_FastWeightMemory, name, timed)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--presets", nargs="+", default=["small"])
    parser.add_argument("--batches", nargs="+", type=int, default=[1, 8])
    parser.add_argument("--repeats", type=int, default=50)
    parser.add_argument("--context-len", type=int, default=64)
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    seconds = dict.fromkeys(REGIONS, 0.0)
    instrument(seconds)
    print(f"torch {torch.__version__}, {args.threads} thread(s); ms per call, medians of {args.repeats}")
    print("| preset | B | Matched Base | RecastVLA | extra | reads | write + guard | rest |")
    print("|---|---|---|---|---|---|---|---|")
    for name in args.presets:
        for batch in args.batches:
            calls = {m: build(name, m, args.context_len, batch) for m in ("none", "shared")}
            for call in calls.values():  # warm-up
                for _ in range(3):
                    call()
            times: dict[str, list[float]] = {m: [] for m in calls}
            regions: dict[str, list[float]] = {r: [] for r in REGIONS}
            for _ in range(args.repeats):
                for memory, call in calls.items():
                    for region in REGIONS:
                        seconds[region] = 0.0
                    start = time.perf_counter()
                    call()
                    times[memory].append(time.perf_counter() - start)
                    if memory == "shared":
                        for region in REGIONS:
                            regions[region].append(seconds[region])
            med = {k: statistics.median(v) * 1e3 for k, v in {**times, **regions}.items()}
            extra = med["shared"] - med["none"]
            print(f"| {name} | {batch} | {med['none']:.2f} | {med['shared']:.2f} | {extra:.2f} | {med['read']:.2f} "
                  f"| {med['update']:.2f} | {extra - med['read'] - med['update']:.2f} |", flush=True)


if __name__ == "__main__":
    main()
