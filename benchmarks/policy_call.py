"""Wall time of one action-expert call: RecastVLA vs Matched Base vs layer-local, side by side.

One call = cross-attention keys/values of given VL tokens, K Euler evaluations of the DiT (every
evaluation reads W_t) and, with memory, one write step from the K evaluations' features. The
three organisations share the same DiT code and weights shape; only the memory differs. Timings
are interleaved (A, B, C, A, B, C, ...) so machine noise hits all three alike; the median is
reported, with the FLOP ratio from ``torch.utils.flop_counter`` next to the time ratio.

    python benchmarks/policy_call.py                    # small and paper, batch 1 and 8
    python benchmarks/policy_call.py --presets small --repeats 50
    python benchmarks/policy_call.py --compile-call   # every call through torch.compile (RecastPolicy.compile_call)
    python benchmarks/policy_call.py --presets small --eager-and-compiled   # both, interleaved: the compile gain
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch

from recast_rl.benchmarks.flops import (
    count_flops,  # recast_rl/benchmarks/flops.py: run as a script, this folder is on the path
)
from recast_rl.config import preset
from recast_rl.model.action_expert import ActionExpert, sample_chunk
from recast_rl.model.compiled import compiled_sample_chunk
from recast_rl.model.memory import build_memory

MEMORIES = ("none", "shared", "layer_local")


def build(preset_name: str, memory_kind: str, context_len: int, batch: int, compile_call: bool = False):
    torch.manual_seed(0)
    cfg = preset(preset_name, memory_kind=memory_kind)
    expert, memory = ActionExpert(cfg.expert).eval(), build_memory(memory_kind, cfg.memory).eval()
    tokens = torch.randn(batch, context_len, cfg.expert.context_dim)  # [B, L, D_ctx]
    mask = torch.ones(batch, context_len, dtype=torch.bool)
    # A materialised state, as in a rollout (the policy's reset/update outputs are dense tensors).
    state = memory.initial_state(batch).apply(lambda t: t.contiguous())
    noise = torch.randn(batch, cfg.expert.chunk_size, cfg.expert.action_dim)

    chunk = compiled_sample_chunk if compile_call else sample_chunk

    @torch.no_grad()
    def call() -> None:  # the policy's own deployment call, from VL tokens on
        chunk(expert, memory, expert.encode_context(tokens, mask), noise, state, cfg.num_flow_steps)

    return call


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--presets", nargs="+", default=["small", "paper"])
    parser.add_argument("--batches", nargs="+", type=int, default=[1, 8])
    parser.add_argument("--context-len", type=int, default=64, help="VL tokens per env")
    parser.add_argument("--repeats", type=int, default=20)
    parser.add_argument("--threads", type=int, default=torch.get_num_threads())
    parser.add_argument("--compile-call", action="store_true",
                        help="each call's generation and memory step through torch.compile (FLOPs counted eager)")
    parser.add_argument("--eager-and-compiled", action="store_true",
                        help="time eager and compiled calls of every memory in one interleaved loop; adds each "
                             "memory's eager / compiled ratio (the compile gain) to the table")
    args = parser.parse_args()
    if args.compile_call and args.eager_and_compiled:
        parser.error("--compile-call and --eager-and-compiled: pick one (the second already times compiled calls)")
    torch.set_num_threads(args.threads)
    variants = ([False, True] if args.eager_and_compiled else [args.compile_call])

    print(f"torch {torch.__version__}, {args.threads} threads, context_len={args.context_len}, K=4, H=8, "
          f"compile_call={'eager and compiled' if args.eager_and_compiled else args.compile_call}")
    header = (f"{'preset':<7}{'batch':>6}{'call':>9}" + "".join(f"{m + ' ms':>16}" for m in MEMORIES)
              + f"{'shared/base':>13}{'local/base':>12}{'flops s/b':>11}{'flops l/b':>11}")
    if args.eager_and_compiled:
        header += "".join(f"{m + ' eager/comp':>24}" for m in MEMORIES)
    print(header)
    print("-" * len(header))
    for name in args.presets:
        for batch in args.batches:
            counted = {m: count_flops(build(name, m, args.context_len, batch)) for m in MEMORIES}  # eager: same math
            calls = {(compiled, m): build(name, m, args.context_len, batch, compiled)
                     for compiled in variants for m in MEMORIES}
            for c in calls.values():  # warm-up (and the compilation)
                c()
            times: dict[tuple[bool, str], list[float]] = {key: [] for key in calls}
            for _ in range(args.repeats):
                for key, c in calls.items():
                    start = time.perf_counter()
                    c()
                    times[key].append(time.perf_counter() - start)
            med = {key: statistics.median(t) * 1e3 for key, t in times.items()}
            for compiled in variants:
                row = f"{name:<7}{batch:>6}{'compiled' if compiled else 'eager':>9}"
                row += "".join(f"{med[compiled, m]:>16.2f}" for m in MEMORIES)
                row += f"{med[compiled, 'shared'] / med[compiled, 'none']:>13.3f}"
                row += f"{med[compiled, 'layer_local'] / med[compiled, 'none']:>12.3f}"
                row += f"{counted['shared'] / counted['none']:>11.3f}{counted['layer_local'] / counted['none']:>11.3f}"
                if args.eager_and_compiled and compiled:
                    row += "".join(f"{med[False, m] / med[True, m]:>24.3f}" for m in MEMORIES)
                print(row, flush=True)


if __name__ == "__main__":
    main()
