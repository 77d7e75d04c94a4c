"""One-GPU check of the RecastVLA path: one table, in under 8 minutes on one GPU (about 2 on a 2-core CPU).

Rows (docs/backbone.md, "Checking a GPU"):

1. **training step**: the ``paper`` preset on the tiny random Qwen3-VL (``encoder.dtype=bfloat16``,
   ``train=all``), ``SequentialFlowMatchingLoss`` (the paper recipe's T=4, stride 1, R=4, noised writes) on
   windows of the demo store, backward and one AdamW step: median ms per step, and the peak of
   ``torch.cuda.max_memory_allocated`` over the timed steps (weights, gradients, AdamW state and activations).
2. **collector**: ``make_env`` (PushCube, ``backend: physx_cuda``, ``num_envs`` 16, a 64x64 camera) and a TorchRL
   ``Collector`` with the ``paper`` policy on the tiny backbone on CUDA: episodes and env steps per second. On a
   machine without CUDA the GPU row is skipped and the CPU simulator (one env) runs instead.
3. **policy call**: the ``paper`` preset's call, RecastVLA (memory ``shared``) and Matched Base (``none``), at
   batch 1 and 8, eager and compiled, once on the tiny backbone and once on a backbone of Qwen3-VL-4B's dimensions
   (``qwen3_vl_4b_config()``, random weights, bfloat16, frozen; CUDA only). One call = ``policy.encode`` (the
   backbone, eager) + the K-step generation and the memory step (``sample_chunk``); compiled: those two through
   ``torch.compile`` (mode ``reduce-overhead`` on CUDA: CUDA graphs), as ``RecastPolicy.compile_call`` compiles
   them. The context is padded (masked tokens) to one length for every call, so the two backbones' calls share
   their compiled graphs; the state is a fixed W_0, as in ``benchmarks/policy_call.py``.
4. **torchrun**: ``torchrun --nproc_per_node=1 recipes/train.py ... policy=paper encoder=hf device=cuda`` (nccl;
   gloo on CPU), 2 steps on the store, checkpoint written.

The demo store is collected first (PushCube, ``obs_mode=rgb+state``, 3 episodes, the CPU simulator) unless
``--store`` names one (it needs a camera: collected with ``obs_mode=rgb`` or ``rgb+state``). The table is printed
and written to ``--out`` as ``gpu_check.md``, with the rows as ``gpu_check.json``. The exit code is 1 when a part
failed (its row says why), else 0; a part a CPU-only machine cannot run is a row ``skipped: no CUDA``.

    python benchmarks/gpu_check.py                         # writes outputs/gpu_check/
    python benchmarks/gpu_check.py --store demos/buttons_rgb --out outputs/gpu_check_h100
    python benchmarks/gpu_check.py --no-compile            # eager calls only (saves the compilations)
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import platform
import socket
import statistics
import subprocess
import sys
import tempfile
import time
import traceback
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
from tensordict import NonTensorStack, TensorDict

from recast_rl import keys
from recast_rl.config import PRESETS, preset
from recast_rl.model.action_expert import sample_chunk
from recast_rl.model.compiled import compiled_sample_chunk, static_context
from recast_rl.policy import RecastPolicy

ROOT = Path(__file__).resolve().parents[1]
CAMERA = "base_camera"
IMAGE_SIZE = (64, 64)
PROPRIO_DIM, TASK_STATE_DIM, ACTION_DIM = 9, 4, 7  # the policy-call rows' observation sizes (benchmarks/train_step.py)
TASK = "PushCube"
INSTRUCTION = "push the cube to the goal"
CONTEXT_TOKENS = 96  # every policy call's context is padded to this many tokens (tiny: 27, 4B dimensions: 75)
MEMORIES = {"shared": "RecastVLA", "none": "Matched Base"}
NO_CUDA = "skipped: no CUDA"
ANCHOR = "GR00T N1.5 reports 63.9 ms per 16-action chunk on an L40"
#: GPU memory the 4B-dimension call needs free: ~8.9 GB of bfloat16 weights, two paper experts and activations
BIG_BACKBONE_BYTES = 14 * 2**30


@dataclass
class Mode:
    """What this run measures where: the sizes of the CUDA run, or the short CPU fallback."""

    device: torch.device
    batch: int  # training windows per step
    train_repeats: int
    call_repeats: int
    num_envs: int
    backend: str
    collector_batches: int
    compile: bool
    preset: str  # the policy preset every part builds: paper on CUDA, tiny in the CPU fallback

    @property
    def cuda(self) -> bool:
        return self.device.type == "cuda"


@dataclass
class Row:
    """One line of the table; ``values`` holds its numbers (the JSON's), ``status`` ok | skipped | failed."""

    check: str
    setting: str
    result: str = ""
    note: str = ""
    status: str = "ok"
    values: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return {"check": self.check, "setting": self.setting, "result": self.result, "note": self.note,
                "status": self.status, "values": self.values}


def skipped(check: str, setting: str, why: str = NO_CUDA) -> Row:
    return Row(check, setting, result=why, status="skipped")


@contextlib.contextmanager
def part(rows: list[Row], check: str, setting: str) -> Iterator[None]:
    """Run one part; an exception becomes a ``failed`` row (the other parts still run)."""
    try:
        yield
    except Exception as e:  # a check reports every failure in its table
        traceback.print_exc(file=sys.stderr)
        rows.append(Row(check, setting, result=f"failed: {type(e).__name__}: {str(e).splitlines()[0][:160]}",
                        status="failed"))


def synchronize(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def hf_encoder(qwen_dir: Path, train: str = "all") -> dict[str, Any]:
    """The tiny backbone as ``from_preset``'s encoder choice, in bfloat16."""
    return {"type": "hf", "name_or_path": str(qwen_dir), "dtype": "bfloat16", "train": train}


# --- the store and the backbones ----------------------------------------------------------------------------
def collect_store(path: Path) -> Path:
    """3 scripted PushCube demos with a 64x64 camera (CPU simulator): enough for T=4 windows."""
    from recast_rl.collection.demos import collect_demos
    from recast_rl.envs.config import load_env_config

    cfg = load_env_config(TASK, {"obs_mode": "rgb+state"})
    collect_demos(path, [cfg], 3, durable=False)
    return path


def instructions_of(env_name: str = TASK) -> list[str]:
    from recast_rl.envs.config import load_env_config

    return [*load_env_config(env_name).instructions, INSTRUCTION]


def paper_size_encoder(model_config: Any, tokenizer: Any, *, device: torch.device, token_dim: int,
                       proprio_dim: int, task_state_dim: int,
                       image_pixels: tuple[int, int] = (65536, 16777216)) -> torch.nn.Module:
    """A frozen bfloat16 ``Qwen3VLModel(model_config)`` with random weights built on ``device``, through
    ``build_hf_encoder``, with an image processor matching its vision tower (Qwen3-VL-4B-Instruct's pixel range
    by default) and ``tokenizer`` (the tiny checkpoint's: its ids lie inside any Qwen vocabulary)."""
    import transformers

    from recast_rl.model.backbone.hf_config import HFEncoderConfig, build_hf_encoder

    vision = model_config.vision_config
    patches = {"patch_size": vision.patch_size, "temporal_patch_size": vision.temporal_patch_size,
               "merge_size": vision.spatial_merge_size}
    image_processor = transformers.Qwen2VLImageProcessor(
        **patches, image_mean=[0.5] * 3, image_std=[0.5] * 3,
        size={"shortest_edge": image_pixels[0], "longest_edge": image_pixels[1]})
    processor = transformers.Qwen3VLProcessor(image_processor=image_processor, tokenizer=tokenizer,
                                              video_processor=transformers.Qwen3VLVideoProcessor(**patches))
    with torch.device(device):
        model = transformers.AutoModel.from_config(model_config, dtype=torch.bfloat16)
    config = HFEncoderConfig(name_or_path="Qwen/Qwen3-VL-4B-Instruct", dtype="bfloat16", train="none",
                             cameras=(CAMERA,), image_size=IMAGE_SIZE, token_dim=token_dim, proprio_dim=proprio_dim,
                             task_state_dim=task_state_dim)
    return build_hf_encoder(config, model=model, processor=processor)


# --- 1. the training step -----------------------------------------------------------------------------------
def training_step(store_path: Path, qwen_dir: Path, mode: Mode) -> Row:
    from recast_rl.data import DemoStore
    from recast_rl.objectives import SequentialFlowMatchingLoss
    from recast_rl.train.setup import install_normalization, policy_for_store, window_data

    device = mode.device
    torch.manual_seed(0)
    store = DemoStore.open(store_path)
    episodes = torch.arange(store.num_episodes)
    policy = policy_for_store(store, mode.preset, "shared", encoder=hf_encoder(qwen_dir))
    install_normalization(policy, store, episodes)
    policy.to(device).train()
    data = window_data(store, policy, window=4, batch_size=mode.batch, stride=1, anchor="random", strict_length=True,
                       episodes=episodes, generator=torch.Generator().manual_seed(0))
    loss = SequentialFlowMatchingLoss(policy, replicas=4, write_source="noised",
                                      generator=torch.Generator(device=device).manual_seed(0))
    optimizer = torch.optim.AdamW([p for p in policy.parameters() if p.requires_grad], lr=1e-4)
    windows = data.sample().to(device)

    def step() -> None:
        optimizer.zero_grad(set_to_none=False)
        loss(windows)["loss_flow"].backward()
        optimizer.step()

    step()  # warm-up: allocates gradients and AdamW state
    if mode.cuda:
        synchronize(device)
        torch.cuda.reset_peak_memory_stats(device)
    times = []
    for _ in range(mode.train_repeats):
        synchronize(device)
        start = time.perf_counter()
        step()
        synchronize(device)
        times.append(time.perf_counter() - start)
    ms = statistics.median(times) * 1e3
    values: dict[str, Any] = {"ms_per_step": ms, "batch": mode.batch, "window": 4, "replicas": 4,
                              "parameters": sum(p.numel() for p in policy.parameters())}
    result = f"{ms:.1f} ms/step"
    note = ""
    if mode.cuda:
        values["peak_mib"] = torch.cuda.max_memory_allocated(device) / 2**20
        result += f"; peak {values['peak_mib']:.0f} MiB"
    else:
        note = "peak memory: CUDA only (torch.cuda.max_memory_allocated)"
    setting = (f"{mode.preset} + tiny Qwen3-VL (bf16, train all), B={mode.batch} T=4 R=4, "
               f"{values['parameters'] / 1e6:.1f}M parameters, {device.type}")
    return Row("training step", setting, result, note, values=values)


# --- 2. the simulator and a collector -----------------------------------------------------------------------
def collector_rate(qwen_dir: Path, mode: Mode, obs_mode: str) -> Row:
    from torchrl.collectors import Collector

    from recast_rl.envs.config import load_env_config
    from recast_rl.envs.factory import attach_policy, make_env

    horizon = 16  # env steps per episode: two policy calls of H=8
    cfg = load_env_config(TASK, {"backend": mode.backend, "num_envs": mode.num_envs, "obs_mode": obs_mode,
                                 "max_episode_steps": horizon})
    torch.manual_seed(0)
    env = make_env(cfg)
    encoder = hf_encoder(qwen_dir, train="none") if obs_mode != "state" else None
    policy = RecastPolicy.from_env(env, mode.preset, "shared", encoder=encoder, chunk_size=cfg.chunk_size)
    policy.to(mode.device).eval()
    attach_policy(env, cfg, policy)
    calls_per_env = 4
    collector = Collector(env, policy, frames_per_batch=calls_per_env * mode.num_envs, total_frames=-1)
    episodes = calls = 0
    seconds = 0.0
    try:
        iterator = iter(collector)
        next(iterator)  # warm-up: the first resets, renders and the policy's first calls
        for _ in range(mode.collector_batches):
            synchronize(mode.device)
            start = time.perf_counter()
            batch = next(iterator)
            synchronize(mode.device)
            seconds += time.perf_counter() - start
            episodes += int(batch.get(("next", keys.DONE)).sum())
            calls += batch.numel()
    finally:
        collector.shutdown()
        if not env.is_closed:
            env.close()
    steps = calls * cfg.chunk_size
    values = {"episodes_per_s": episodes / seconds, "env_steps_per_s": steps / seconds, "episodes": episodes,
              "policy_calls": calls, "seconds": seconds, "num_envs": mode.num_envs, "backend": mode.backend}
    what = "tiny Qwen3-VL (bf16)" if encoder else "small encoder (state obs)"
    setting = (f"{cfg.task_id} {mode.backend} x{mode.num_envs}, {obs_mode}, {horizon}-step episodes; "
               f"{mode.preset} + {what} on {mode.device.type}")
    result = f"{values['episodes_per_s']:.2f} episodes/s; {values['env_steps_per_s']:.0f} env steps/s"
    check = "collector (GPU sim)" if mode.backend == "physx_cuda" else "collector (CPU sim)"
    return Row(check, setting, result, f"{episodes} episodes, {calls} policy calls timed", values=values)


# --- 3. policy calls ----------------------------------------------------------------------------------------
def observation(batch: int, device: torch.device) -> TensorDict:
    gen = torch.Generator().manual_seed(0)
    obs = TensorDict({
        keys.camera_key(CAMERA): torch.randint(0, 256, (batch, 3, *IMAGE_SIZE), dtype=torch.uint8, generator=gen),
        keys.PROPRIO: torch.randn(batch, PROPRIO_DIM, generator=gen),
        keys.TASK_STATE: torch.randn(batch, TASK_STATE_DIM, generator=gen),
    }, batch_size=[batch]).to(device)
    obs.set(keys.INSTRUCTION, NonTensorStack.from_list([INSTRUCTION] * batch))
    return obs


def make_call(policy: RecastPolicy, batch: int, compile_mode: str | None, compiled: bool) -> Callable[[], None]:
    """One policy call (module doc) at ``batch``, eager or compiled."""
    device = policy.expert.slots.device
    obs = observation(batch, device)
    state = policy.memory.initial_state(batch, device=device).apply(lambda t: t.contiguous())
    noise = torch.randn(batch, policy.config.expert.chunk_size, policy.config.expert.action_dim, device=device)
    steps = policy.config.num_flow_steps

    @torch.no_grad()
    def call() -> None:
        context = static_context(policy.encode(obs), CONTEXT_TOKENS)
        if compiled:
            compiled_sample_chunk(policy.expert, policy.memory, context, noise, state, steps, mode=compile_mode)
        else:
            sample_chunk(policy.expert, policy.memory, context, noise, state, steps)

    return call


def time_calls(policies: dict[str, RecastPolicy], backbone: str, mode: Mode) -> list[Row]:
    """Eager (and compiled) calls of every memory at batch 1 and 8, interleaved; one row per batch and variant."""
    rows = []
    variants = [False, True] if mode.compile else [False]
    compile_mode = "reduce-overhead" if mode.cuda else None
    for batch in (1, 8):
        calls = {(c, m): make_call(p, batch, compile_mode, c) for c in variants for m, p in policies.items()}
        for call in calls.values():  # warm-up (and the compilations)
            for _ in range(3 if mode.cuda else 1):
                call()
        times: dict[tuple[bool, str], list[float]] = {key: [] for key in calls}
        for _ in range(mode.call_repeats):
            for key, call in calls.items():
                synchronize(mode.device)
                start = time.perf_counter()
                call()
                synchronize(mode.device)
                times[key].append(time.perf_counter() - start)
        for compiled in variants:
            ms = {m: statistics.median(times[compiled, m]) * 1e3 for m in policies}
            ratio = ms["shared"] / ms["none"]
            result = (f"{MEMORIES['shared']} {ms['shared']:.2f} ms; {MEMORIES['none']} {ms['none']:.2f} ms; "
                      f"ratio {ratio:.3f}")
            values = {"shared_ms": ms["shared"], "none_ms": ms["none"], "ratio": ratio, "batch": batch,
                      "compiled": compiled}
            how = f"compiled ({compile_mode})" if compiled and compile_mode else "compiled" if compiled else "eager"
            setting = f"{mode.preset}, batch {batch}, {how}, {mode.device.type}"
            rows.append(Row(f"policy call ({backbone})", setting, result, values=values))
        if not mode.compile:
            why = "skipped: --no-compile" if mode.cuda else f"{NO_CUDA} (compiled calls are timed with CUDA graphs)"
            setting = f"{mode.preset}, batch {batch}, compiled (reduce-overhead)"
            rows.append(skipped(f"policy call ({backbone})", setting, why=why))
    return rows


def tiny_calls(qwen_dir: Path, mode: Mode) -> list[Row]:
    policies = {}
    for memory in MEMORIES:
        torch.manual_seed(0)
        policies[memory] = RecastPolicy.from_preset(
            mode.preset, memory, action_dim=ACTION_DIM, proprio_dim=PROPRIO_DIM, task_state_dim=TASK_STATE_DIM,
            cameras=(CAMERA,), image_size=IMAGE_SIZE, encoder=hf_encoder(qwen_dir, train="none"),
        ).to(mode.device).eval()
    return time_calls(policies, "tiny Qwen3-VL", mode)


def big_calls(qwen_dir: Path, mode: Mode) -> list[Row]:
    import transformers

    from recast_rl.model.backbone.tiny_qwen import qwen3_vl_4b_config

    label = "Qwen3-VL-4B dims"
    if not mode.cuda:
        return [skipped(f"policy call ({label})", "batch 1 and 8, eager and compiled")]
    free, total = torch.cuda.mem_get_info(mode.device)
    if free < BIG_BACKBONE_BYTES:
        return [skipped(f"policy call ({label})", "batch 1 and 8, eager and compiled",
                        why=f"skipped: {free / 2**30:.1f} GiB of {total / 2**30:.1f} GiB GPU memory free, needs "
                            f"{BIG_BACKBONE_BYTES / 2**30:.0f} GiB")]
    tokenizer = transformers.AutoProcessor.from_pretrained(str(qwen_dir), local_files_only=True).tokenizer
    config = preset(mode.preset, memory_kind="shared", action_dim=ACTION_DIM)
    torch.manual_seed(0)
    encoder = paper_size_encoder(qwen3_vl_4b_config(), tokenizer, device=mode.device,
                                 token_dim=config.expert.context_dim, proprio_dim=PROPRIO_DIM,
                                 task_state_dim=TASK_STATE_DIM)
    policies = {}
    for memory in MEMORIES:  # one backbone, two experts
        torch.manual_seed(0)
        policy = RecastPolicy(preset(mode.preset, memory_kind=memory, action_dim=ACTION_DIM), encoder)
        policies[memory] = policy.to(mode.device).eval()
    backbone = sum(p.numel() for p in encoder.vlm.parameters())
    rows = time_calls(policies, label, mode)
    for row in rows:
        row.note = f"random weights, {backbone / 1e9:.2f}B backbone parameters (bf16, frozen)"
        row.values["backbone_parameters"] = backbone
    return rows


# --- 4. torchrun --------------------------------------------------------------------------------------------
def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def torchrun_steps(store_path: Path, qwen_dir: Path, mode: Mode, run_dir: Path, timeout: float) -> Row:
    backend = "nccl" if mode.cuda else "gloo"
    args = [sys.executable, "-m", "torch.distributed.run", "--nproc_per_node=1", f"--master_port={free_port()}",
            str(ROOT / "recipes" / "train.py"), f"data={store_path}", f"out_dir={run_dir}", f"policy={mode.preset}",
            "encoder=hf", f"encoder.name_or_path={qwen_dir}", "encoder.dtype=bfloat16", "encoder.train=all",
            "steps=2", "batch_size=2", "val_fraction=0", "schedule.warmup_steps=1", "checkpoint_every=2",
            "log_every=1", "progress=false", f"device={mode.device.type}", "threads=null"]
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, [str(ROOT), os.environ.get("PYTHONPATH")]))}
    start = time.perf_counter()
    done = subprocess.run(args, cwd=ROOT, env=env, capture_output=True, text=True, timeout=timeout)
    seconds = time.perf_counter() - start
    saved = (run_dir / "checkpoints" / "last").exists()
    setting = (f"recipes/train.py policy={mode.preset} encoder=hf (tiny, bf16), 2 steps, "
               f"device={mode.device.type}, {backend}")
    values = {"seconds": seconds, "returncode": done.returncode, "backend": backend, "checkpoint": saved}
    if done.returncode != 0 or not saved:
        tail = (done.stderr or done.stdout).strip().splitlines()[-1:] or ["no output"]
        return Row("torchrun", setting, f"failed: rc {done.returncode}, checkpoint {saved}: {tail[0][:160]}",
                   status="failed", values=values)
    return Row("torchrun", setting, f"{seconds:.1f} s (rc 0, checkpoint written)",
               "wall time of the whole run: start-up, data, 2 steps, checkpoint", values=values)


# --- the table ----------------------------------------------------------------------------------------------
def header(mode: Mode) -> str:
    where = (torch.cuda.get_device_name(mode.device) if mode.cuda
             else f"no CUDA: CPU fallback ({os.cpu_count()} cores, {torch.get_num_threads()} torch threads)")
    return f"torch {torch.__version__}, Python {platform.python_version()}; {where}"


def table(rows: list[Row], mode: Mode, seconds: float) -> str:
    cells = [(r.check, r.setting, r.result, r.note) for r in rows]
    lines = [f"GPU check: {header(mode)}; {seconds:.0f} s in all", "",
             "| check | setting | result | note |", "|---|---|---|---|"]
    lines += ["| " + " | ".join(c.replace("|", "/") for c in cell) + " |" for cell in cells]
    lines += ["", f"Anchor: {ANCHOR} (the paper-size call's latency to compare with the Qwen3-VL-4B rows).",
              "Policy call: encode (backbone, eager) + K-step generation + memory step; ratio = RecastVLA / Matched "
              f"Base; context padded to {CONTEXT_TOKENS} tokens."]
    return "\n".join(lines) + "\n"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, default=ROOT / "outputs" / "gpu_check",
                        help="folder for gpu_check.md and gpu_check.json")
    parser.add_argument("--store", type=Path, default=None,
                        help="a demo store with a camera (default: 3 PushCube demos collected here)")
    parser.add_argument("--device", default="auto", choices=("auto", "cuda", "cpu"),
                        help="auto: cuda when available, else the CPU fallback")
    parser.add_argument("--preset", default=None, choices=PRESETS,
                        help="policy preset of every part (default: paper on CUDA, tiny in the CPU fallback)")
    parser.add_argument("--no-compile", action="store_true", help="time eager calls only")
    parser.add_argument("--collector-obs-mode", default="rgb+state", choices=("rgb+state", "state"),
                        help="state: the collector without rendering (the small encoder; for a GPU without Vulkan)")
    parser.add_argument("--torchrun-timeout", type=float, default=300.0, help="seconds")
    args = parser.parse_args()
    if args.device == "cuda" and not torch.cuda.is_available():
        parser.error("--device cuda: CUDA is not available here")
    cuda = args.device == "cuda" or (args.device == "auto" and torch.cuda.is_available())
    if cuda:
        mode = Mode(torch.device("cuda"), batch=8, train_repeats=5, call_repeats=20, num_envs=16,
                    backend="physx_cuda", collector_batches=3, compile=not args.no_compile,
                    preset=args.preset or "paper")
    else:
        mode = Mode(torch.device("cpu"), batch=1, train_repeats=2, call_repeats=3, num_envs=1,
                    backend="physx_cpu", collector_batches=1, compile=False, preset=args.preset or "tiny")
    began = time.perf_counter()
    rows: list[Row] = []
    with tempfile.TemporaryDirectory(prefix="gpu_check_") as tmp:
        from recast_rl.model.backbone.tiny_qwen import instruction_words, save_tiny_qwen3_vl

        qwen_dir = save_tiny_qwen3_vl(Path(tmp) / "tiny_qwen", instruction_words(instructions_of()))
        store = args.store
        if store is None:
            with part(rows, "demo store", f"{TASK} rgb+state, 3 scripted demos"):
                store = collect_store(Path(tmp) / "store")
        if store is not None:
            with part(rows, "training step", f"{mode.preset} + tiny Qwen3-VL"):
                rows.append(training_step(store, qwen_dir, mode))
        else:
            rows.append(skipped("training step", f"{mode.preset} + tiny Qwen3-VL", "skipped: no demo store"))
        if not cuda:
            rows.append(skipped("collector (GPU sim)", f"{TASK} physx_cuda x16"))
        with part(rows, f"collector ({'GPU' if cuda else 'CPU'} sim)", f"{TASK} {mode.backend} x{mode.num_envs}"):
            rows.append(collector_rate(qwen_dir, mode, args.collector_obs_mode))
        with part(rows, "policy call (tiny Qwen3-VL)", "batch 1 and 8"):
            rows.extend(tiny_calls(qwen_dir, mode))
        with part(rows, "policy call (Qwen3-VL-4B dims)", "batch 1 and 8"):
            rows.extend(big_calls(qwen_dir, mode))
        if cuda:
            torch.cuda.empty_cache()
        if store is not None:
            with part(rows, "torchrun", "recipes/train.py, 2 steps"):
                rows.append(torchrun_steps(store, qwen_dir, mode, Path(tmp) / "run", args.torchrun_timeout))
        else:
            rows.append(skipped("torchrun", "recipes/train.py, 2 steps", "skipped: no demo store"))
    text = table(rows, mode, time.perf_counter() - began)
    print(text, end="")
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "gpu_check.md").write_text(text)
    record = {"header": header(mode), "device": mode.device.type, "anchor": ANCHOR,
              "rows": [r.to_dict() for r in rows]}
    (args.out / "gpu_check.json").write_text(json.dumps(record, indent=2) + "\n")
    return 1 if any(r.status == "failed" for r in rows) else 0


if __name__ == "__main__":
    sys.exit(main())
