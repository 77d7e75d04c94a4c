"""One training step: RecastVLA (shared) vs Matched Base vs layer-local, side by side.

One step = ``SequentialFlowMatchingLoss`` on [B, T] windows of raw frames (the policy's own
encoder, T frames, R replicas per frame, one memory update between frames with the graph kept),
backward, and one Adam step. The three policies share the encoder, the DiT and its weights'
shapes; only the memory differs. Timings are interleaved in rotating order (A, B, C, B, C, A,
C, A, B, ...) so machine noise hits all three alike and no kind always runs first (at the paper
size the first of a round measured up to 1.4x slower, whichever kind it was); the median is
reported, with the FLOP ratio (``recast_rl/benchmarks/flops.py``: ``torch.utils.flop_counter``'s formulas, matmuls,
convolutions and attention only, generated writes' no-graph generation included) next to the time ratio.

Peak memory, per step:
- CUDA: ``torch.cuda.max_memory_allocated`` during the step minus the allocation before it
  (parameters, gradients and Adam state are allocated before the first timed step), i.e. the
  activations and temporaries the step adds.
- CPU: the bytes of the tensors autograd saves for backward during the forward pass (distinct
  storages other than the parameters', via ``torch.autograd.graph.saved_tensors_hooks``). That is
  the activation memory a step holds at its peak (the end of the forward); temporaries freed
  during the forward are not counted, so it is a lower bound of the CPU allocator's peak.
  ``tracemalloc`` and RSS deltas do not see torch's allocator reliably, so they are not used.

    python benchmarks/train_step.py                                  # small, batch 4, CPU
    python benchmarks/train_step.py --presets small paper --batches 1 --repeats 5
    python benchmarks/train_step.py --device cuda --presets small paper --batches 4 16
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch
from tensordict import NonTensorStack, TensorDict

from recast_rl import keys
from recast_rl.benchmarks.flops import (
    count_flops,  # recast_rl/benchmarks/flops.py: run as a script, this folder is on the path
)
from recast_rl.config import MEMORY_FLAVOURS, preset
from recast_rl.objectives import SequentialFlowMatchingLoss
from recast_rl.policy import RecastPolicy

MEMORIES = ("none", "shared", "layer_local")
CAMERA = "base_camera"
PROPRIO_DIM, TASK_STATE_DIM, ACTION_DIM = 9, 4, 7


def make_windows(batch: int, window: int, chunk_size: int, image_size: int, cameras: int,
                 device: torch.device) -> TensorDict:
    """Random raw windows [B, T] shaped like ``DemoStore.window_sampler`` output."""
    gen = torch.Generator().manual_seed(0)
    data = {
        keys.PROPRIO: torch.randn(batch, window, PROPRIO_DIM, generator=gen),
        keys.TASK_STATE: torch.randn(batch, window, TASK_STATE_DIM, generator=gen),
        keys.ACTION_CHUNK: torch.randn(batch, window, chunk_size, ACTION_DIM, generator=gen),
        keys.ACTION_CHUNK_MASK: torch.ones(batch, window, chunk_size, dtype=torch.bool),
        keys.WINDOW_MASK: torch.ones(batch, window, dtype=torch.bool),
    }
    if cameras:
        data[keys.camera_key(CAMERA)] = torch.randint(0, 256, (batch, window, 3, image_size, image_size),
                                                      dtype=torch.uint8, generator=gen)
    windows = TensorDict(data, batch_size=[batch, window]).to(device)
    texts = [f"press the {['red', 'green', 'blue'][b % 3]} button then stack the cube" for b in range(batch)]
    windows.set(keys.INSTRUCTION, NonTensorStack.from_list([[t] * window for t in texts]))
    return windows


def build(preset_name: str, memory_kind: str, args: argparse.Namespace, device: torch.device):
    torch.manual_seed(0)
    cameras = (CAMERA,) if args.cameras else ()
    policy = RecastPolicy.from_preset(preset_name, memory_kind, action_dim=ACTION_DIM, cameras=cameras,
                                      image_size=(args.image_size, args.image_size), proprio_dim=PROPRIO_DIM,
                                      task_state_dim=TASK_STATE_DIM, memory_flavour=args.memory_flavour).to(device)
    loss = SequentialFlowMatchingLoss(policy, replicas=args.replicas, write_source=args.write_source,
                                      compile_step=getattr(args, "compile_step", False),
                                      generator=torch.Generator(device=device).manual_seed(0))
    optimizer = torch.optim.Adam(policy.parameters(), lr=1e-4)

    def step(windows: TensorDict) -> None:
        optimizer.zero_grad(set_to_none=False)  # keep gradient buffers: the peak counts activations
        loss(windows)["loss_flow"].backward()
        optimizer.step()

    return step, policy


def synchronize(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def peak_step_bytes(step, windows: TensorDict, device: torch.device, policy: RecastPolicy) -> int:
    """Memory one step adds at its peak (see the module docstring for what is counted where)."""
    if device.type == "cuda":
        synchronize(device)
        before = torch.cuda.memory_allocated(device)
        torch.cuda.reset_peak_memory_stats(device)
        step(windows)
        synchronize(device)
        return torch.cuda.max_memory_allocated(device) - before
    weights = {t.untyped_storage().data_ptr() for t in (*policy.parameters(), *policy.buffers())}
    storages: dict[int, int] = {}

    def pack(t: torch.Tensor) -> torch.Tensor:
        storage = t.untyped_storage()
        if storage.data_ptr() not in weights:  # parameters are saved by reference, not activations
            storages[storage.data_ptr()] = storage.nbytes()
        return t

    with torch.autograd.graph.saved_tensors_hooks(pack, lambda t: t):
        step(windows)
    return sum(storages.values())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--presets", nargs="+", default=["small"])
    parser.add_argument("--batches", nargs="+", type=int, default=[4], help="windows per step (B)")
    parser.add_argument("--window", type=int, default=4, help="T")
    parser.add_argument("--replicas", type=int, default=4, help="R")
    parser.add_argument("--write-source", default="noised", choices=("noised", "generated"))
    parser.add_argument("--memory-flavour", default="paper", choices=tuple(MEMORY_FLAVOURS),
                        help="bundle of memory options (recast_rl.config.MEMORY_FLAVOURS)")
    parser.add_argument("--compile-step", action="store_true",
                        help="run each position's expert forward and memory step through torch.compile")
    parser.add_argument("--cameras", type=int, default=1, choices=(0, 1), help="one 64x64 camera or none")
    parser.add_argument("--image-size", type=int, default=64)
    parser.add_argument("--repeats", type=int, default=10)
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--threads", type=int, default=torch.get_num_threads())
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    device = torch.device(args.device)

    where = torch.cuda.get_device_name(device) if device.type == "cuda" else f"CPU, {args.threads} threads"
    peak_kind = "cuda max_memory_allocated" if device.type == "cuda" else "saved-for-backward"
    print(f"torch {torch.__version__}, {where}; T={args.window}, R={args.replicas}, "
          f"write_source={args.write_source}, memory_flavour={args.memory_flavour}, cameras={args.cameras}; "
          f"peak = {peak_kind} MiB")
    header = (f"{'preset':<7}{'B':>4}" + "".join(f"{m + ' ms':>16}" for m in MEMORIES)
              + f"{'shared/base':>13}{'local/base':>12}" + "".join(f"{m + ' MiB':>16}" for m in MEMORIES)
              + f"{'mem s/b':>9}{'mem l/b':>9}{'flops s/b':>11}{'flops l/b':>11}")
    print(header)
    print("-" * len(header))
    for name in args.presets:
        for batch in args.batches:
            built = {m: build(name, m, args, device) for m in MEMORIES}
            steps = {m: step for m, (step, _) in built.items()}
            chunk_size = preset(name).expert.chunk_size
            windows = make_windows(batch, args.window, chunk_size, args.image_size, args.cameras, device)
            for s in steps.values():  # warm-up (allocates gradients and Adam state)
                s(windows)
            counted = {m: count_flops(s, windows) for m, s in steps.items()}  # forward, backward, Adam
            peak = {m: peak_step_bytes(s, windows, device, built[m][1]) / 2**20 for m, s in steps.items()}
            times: dict[str, list[float]] = {m: [] for m in MEMORIES}
            for i in range(args.repeats):
                order = MEMORIES[i % 3:] + MEMORIES[:i % 3]  # rotate: no memory kind always runs first
                for m in order:
                    s = steps[m]
                    synchronize(device)
                    start = time.perf_counter()
                    s(windows)
                    synchronize(device)
                    times[m].append(time.perf_counter() - start)
            med = {m: statistics.median(t) * 1e3 for m, t in times.items()}
            row = f"{name:<7}{batch:>4}" + "".join(f"{med[m]:>16.1f}" for m in MEMORIES)
            row += f"{med['shared'] / med['none']:>13.3f}{med['layer_local'] / med['none']:>12.3f}"
            row += "".join(f"{peak[m]:>16.1f}" for m in MEMORIES)
            row += f"{peak['shared'] / peak['none']:>9.3f}{peak['layer_local'] / peak['none']:>9.3f}"
            row += f"{counted['shared'] / counted['none']:>11.3f}{counted['layer_local'] / counted['none']:>11.3f}"
            print(row, flush=True)
            del built, steps


if __name__ == "__main__":
    main()
