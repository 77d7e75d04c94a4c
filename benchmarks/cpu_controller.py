"""The button tasks' ``pd_ee_delta_pos`` on the CPU simulator: ManiSkill's controller vs
:class:`recast_rl.envs.cpu_controller.CpuEEDeltaPosController`, side by side in one process (a script, not a test).

Two ``ButtonSequence-v1`` envs (state observations, ManiSkill's gym API, no TorchRL layers) step the same actions;
in one of them the arm controller runs ManiSkill's own ``set_action`` (the CPU shortcut switched off on that
instance). The variants alternate over ``--rounds`` rounds; the table gives the median ms per env step and the
ratio. tests/envs/test_cpu_controller.py checks that both give the same drive targets.

    .venv/bin/python benchmarks/cpu_controller.py [--steps 400] [--rounds 7]
"""

from __future__ import annotations

import argparse
import logging
import statistics
import time
from collections.abc import Callable

import gymnasium as gym
import torch

import recast_rl.envs.tasks  # noqa: F401  (registers the tasks)


def stepper(actions: torch.Tensor, maniskill_set_action: bool) -> Callable[[], float]:
    env = gym.make("ButtonSequence-v1", obs_mode="state", sim_backend="physx_cpu", reward_mode="sparse", sequence="T1")
    env.reset(seed=0)
    if maniskill_set_action:
        env.unwrapped.agent.controller.controllers["arm"].shortcut_applies = lambda: False

    def run() -> float:
        env.reset(seed=0)
        t0 = time.perf_counter()
        for action in actions:
            _, _, terminated, truncated, _ = env.step(action)
            if bool(terminated | truncated):
                env.reset()
        return (time.perf_counter() - t0) / len(actions)

    return run


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=400, help="env steps per round")
    parser.add_argument("--rounds", type=int, default=7)
    args = parser.parse_args()
    logging.basicConfig(level=logging.WARNING)
    torch.set_num_threads(1)
    actions = (torch.rand(args.steps, 4, generator=torch.Generator().manual_seed(0)) * 2 - 1) * 0.3  # [steps, 4]
    variants = {"ManiSkill's PDEEPosController.set_action": stepper(actions, True),
                "CpuEEDeltaPosController (recast-rl)": stepper(actions, False)}
    seconds: dict[str, list[float]] = {name: [] for name in variants}
    for _ in range(args.rounds):
        for name, run in variants.items():
            seconds[name].append(run())
    reference = statistics.median(seconds["ManiSkill's PDEEPosController.set_action"])
    print(f"\n## ButtonSequence-T1, state obs, pd_ee_delta_pos, {args.steps} env steps x {args.rounds} rounds (median)")
    print("| controller | ms per env step | time vs ManiSkill's |\n|---|---:|---:|")
    for name, values in seconds.items():
        median = statistics.median(values)
        print(f"| {name} | {1e3 * median:.2f} | {median / reference:.3f} |")


if __name__ == "__main__":
    main()
