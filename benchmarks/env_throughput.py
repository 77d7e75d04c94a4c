"""Env throughput, side by side in one process (a script, not a test).

1. State observations, one CPU env: env steps/s of raw ManiSkill (``gym.make(obs_mode="state")``)
   vs recast-rl's ``ManiSkillEnv`` (step + step_mdp, what a collector does) vs the full
   ``make_env`` stack (StepCounter + ChunkedActions + InitTracker, one H-step chunk per call) vs the
   same stack with the chunk run inside the env (``chunk_execution="env"``: ChunkedManiSkillEnv +
   InitTracker). Target: the full stack <= 1.05x raw ManiSkill (docs/envs.md has the measured
   ratios).
2. A 64x64 camera at H=8: time per policy call of the ``make_env`` stack (renders the chunk's last
   frame only; both chunk executions) vs the same stack with torchrl's plain ``MultiAction`` (renders
   every env step) and raw ManiSkill ``obs_mode="rgb"`` (renders every step). Target: >= 4x faster.

Variants alternate over ``--rounds`` rounds and the best round is kept (the machine is shared).

    .venv/bin/python benchmarks/env_throughput.py [--task PickCube-v1] [--steps 600] [--calls 16]
"""

from __future__ import annotations

import argparse
import functools
import logging
import time
from collections.abc import Callable

import gymnasium as gym
import torch
from torchrl.envs import Compose, InitTracker, MultiAction, StepCounter, TransformedEnv

from recast_rl import keys
from recast_rl.envs.config import EnvConfig
from recast_rl.envs.factory import make_base_env, make_env

CONTROL = "pd_ee_delta_pos"
LONG = 10_000  # episode limit (env steps) long enough that the timed section never truncates


def best_of(rounds: int, variants: dict[str, Callable[[], float]]) -> dict[str, float]:
    """Run the variants alternately ``rounds`` times; the smallest seconds per variant."""
    best = {name: float("inf") for name in variants}
    for _ in range(rounds):
        for name, fn in variants.items():
            best[name] = min(best[name], fn())
    return best


def raw_state(task: str, steps: int, actions: torch.Tensor) -> Callable[[], float]:
    env = gym.make(task, obs_mode="state", control_mode=CONTROL, sim_backend="physx_cpu", reward_mode="sparse")
    env.reset(seed=0)

    def run() -> float:
        env.reset(seed=0)
        t0 = time.perf_counter()
        for i in range(steps):
            _, _, terminated, truncated, _ = env.step(actions[i])
            if bool(terminated | truncated):
                env.reset()
        return time.perf_counter() - t0

    return run


def torchrl_base_state(task: str, steps: int, actions: torch.Tensor) -> Callable[[], float]:
    env = make_base_env(EnvConfig(task_id=task, obs_mode="state", control_mode=CONTROL))

    def run() -> float:
        env.set_seed(0)
        td = env.reset()
        t0 = time.perf_counter()
        for i in range(steps):
            td.set(keys.ACTION, actions[i])
            _, td = env.step_and_maybe_reset(td)
        return time.perf_counter() - t0

    return run


def torchrl_stack_state(task: str, steps: int, actions: torch.Tensor, H: int,
                        chunk_execution: str = "transform") -> Callable[[], float]:
    env = make_env(EnvConfig(task_id=task, obs_mode="state", control_mode=CONTROL, chunk_size=H,
                             max_episode_steps=LONG, chunk_execution=chunk_execution))
    chunks = actions[: steps - steps % H].reshape(-1, H, actions.shape[-1])  # [calls, H, d_a]

    def run() -> float:
        env.set_seed(0)
        td = env.reset()
        t0 = time.perf_counter()
        for chunk in chunks:
            td.set(keys.ACTION, chunk)
            _, td = env.step_and_maybe_reset(td)
        return (time.perf_counter() - t0) * steps / (len(chunks) * H)

    return run


def stubbed_sim(env_base, steps: int, step_fn: Callable[[], None], rounds: int) -> float:
    """Seconds per env step of the TorchRL layers alone (best of ``rounds``): the ManiSkill step
    is replaced by a constant result, so what remains is the wrapper + TorchRL cost."""
    sim = env_base._sim
    result = sim.step(torch.zeros(env_base.action_spec.shape[-1]))
    real_step, sim.step = sim.step, (lambda action: result)
    try:
        step_fn()  # warm-up
        best = float("inf")
        for _ in range(rounds):
            t0 = time.perf_counter()
            step_fn()
            best = min(best, time.perf_counter() - t0)
        return best / steps
    finally:
        sim.step = real_step


def wrapper_cost(task: str, steps: int, H: int, rounds: int) -> dict[str, float]:
    base = make_base_env(EnvConfig(task_id=task, obs_mode="state", control_mode=CONTROL))
    stacks = {execution: make_env(EnvConfig(task_id=task, obs_mode="state", control_mode=CONTROL, chunk_size=H,
                                            max_episode_steps=LONG, chunk_execution=execution))
              for execution in ("transform", "env")}
    a, chunk = torch.zeros(base.action_spec.shape[-1]), torch.zeros(H, base.action_spec.shape[-1])

    def run_base() -> None:
        td = base.reset()
        for _ in range(steps):
            _, td = base.step_and_maybe_reset(td.set(keys.ACTION, a))

    def run_stack(stack) -> None:
        td = stack.reset()
        for _ in range(steps // H):
            _, td = stack.step_and_maybe_reset(td.set(keys.ACTION, chunk))

    return {
        "ManiSkillEnv step_and_maybe_reset": stubbed_sim(base, steps, run_base, rounds),
        **{f"make_env stack, H={H} chunks, chunk_execution={execution}":
           stubbed_sim(stack.base_env, steps - steps % H, functools.partial(run_stack, stack), rounds)
           for execution, stack in stacks.items()},
    }


def camera_stack(task: str, calls: int, H: int, every_step: bool,
                 chunk_execution: str = "transform") -> Callable[[], float]:
    cfg = EnvConfig(task_id=task, obs_mode="rgb", control_mode=CONTROL, chunk_size=H, max_episode_steps=LONG,
                    chunk_execution=chunk_execution)
    if every_step:  # torchrl's MultiAction: no "_render" hint, the base env renders every step
        env = TransformedEnv(make_base_env(cfg), Compose(StepCounter(max_steps=LONG), MultiAction(), InitTracker()))
    else:
        env = make_env(cfg)
    chunk = torch.zeros(H, env.base_env.action_spec.shape[-1])

    def run() -> float:
        env.set_seed(0)
        td = env.reset()
        t0 = time.perf_counter()
        for _ in range(calls):
            td.set(keys.ACTION, chunk)
            _, td = env.step_and_maybe_reset(td)
        return (time.perf_counter() - t0) / calls

    return run


def raw_camera(task: str, calls: int, H: int) -> Callable[[], float]:
    env = gym.make(
        task,
        obs_mode="rgb",
        control_mode=CONTROL,
        sim_backend="physx_cpu",
        reward_mode="sparse",
        sensor_configs=dict(width=64, height=64),
    )
    action = torch.zeros(env.unwrapped.single_action_space.shape)

    def run() -> float:
        env.reset(seed=0)
        t0 = time.perf_counter()
        for _ in range(calls * H):
            env.step(action)
        return (time.perf_counter() - t0) / calls

    return run


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--task", default="PickCube-v1")
    parser.add_argument("--steps", type=int, default=600, help="env steps per state-obs round")
    parser.add_argument("--calls", type=int, default=16, help="policy calls per camera round")
    parser.add_argument("--chunk", type=int, default=8, help="H")
    parser.add_argument("--rounds", type=int, default=3)
    args = parser.parse_args()
    logging.basicConfig(level=logging.WARNING)
    torch.set_num_threads(1)
    gen = torch.Generator().manual_seed(0)
    actions = torch.rand(args.steps, 4, generator=gen) * 2 - 1  # [steps, d_a], in the action box

    state = best_of(
        args.rounds,
        {
            "raw ManiSkill (obs_mode=state)": raw_state(args.task, args.steps, actions),
            "ManiSkillEnv step_and_maybe_reset": torchrl_base_state(args.task, args.steps, actions),
            f"make_env stack, H={args.chunk} chunks": torchrl_stack_state(args.task, args.steps, actions, args.chunk),
            f"make_env stack, H={args.chunk} chunks, chunk_execution=env":
                torchrl_stack_state(args.task, args.steps, actions, args.chunk, "env"),
        },
    )
    raw = state["raw ManiSkill (obs_mode=state)"]
    print(f"\n## state obs, {args.task}, {CONTROL}, {args.steps} env steps, best of {args.rounds}")
    print("| variant | env steps/s | time vs raw |\n|---|---:|---:|")
    for name, secs in state.items():
        print(f"| {name} | {args.steps / secs:.0f} | {secs / raw:.3f} |")

    cost = wrapper_cost(args.task, args.steps, args.chunk, args.rounds)
    print("\n## wrapper + TorchRL cost alone (ManiSkill step stubbed out)")
    print("| variant | ms per env step | share of a raw step |\n|---|---:|---:|")
    raw_step = raw / args.steps
    for name, secs in cost.items():
        print(f"| {name} | {1e3 * secs:.3f} | {secs / raw_step:.1%} |")

    cam = best_of(
        max(1, args.rounds - 1),
        {
            "make_env stack (renders last frame of chunk)": camera_stack(args.task, args.calls, args.chunk, False),
            "make_env stack, chunk_execution=env (last frame)":
                camera_stack(args.task, args.calls, args.chunk, False, "env"),
            "same stack, MultiAction (renders every step)": camera_stack(args.task, args.calls, args.chunk, True),
            "raw ManiSkill obs_mode=rgb (every step)": raw_camera(args.task, args.calls, args.chunk),
        },
    )
    ours = cam["make_env stack (renders last frame of chunk)"]
    print(f"\n## 64x64 rgb camera, H={args.chunk}, {args.calls} policy calls, best of {max(1, args.rounds - 1)}")
    print("| variant | ms per policy call | slowdown vs make_env |\n|---|---:|---:|")
    for name, secs in cam.items():
        print(f"| {name} | {1e3 * secs:.1f} | {secs / ours:.2f}x |")


if __name__ == "__main__":
    main()
