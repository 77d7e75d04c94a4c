"""The recipe's window and loss settings, resolved once: every window buffer and loss of a run is made from it."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import torch
from omegaconf import DictConfig

from recast_rl import keys
from recast_rl.core.validation import require
from recast_rl.envs.tasks.programs import next_press_table
from recast_rl.objectives import SequentialFlowMatchingLoss
from recast_rl.train.setup import window_data

if TYPE_CHECKING:
    from torchrl.data import TensorDictReplayBuffer

    from recast_rl.data import DemoStore
    from recast_rl.policy import RecastPolicy


def trains_next_press(cfg: DictConfig) -> bool:
    """Whether the run's loss has the next-press term (``recipe.next_press_weight`` a number > 0): the policy
    then needs its head, the windows the progress and the loss the labels."""
    weight = cfg.recipe.next_press_weight
    return isinstance(weight, int | float) and not isinstance(weight, bool) and weight > 0


@dataclass(frozen=True)
class RecipeSpec:
    """The recipe's window and loss settings, resolved once (``recipe.stride=null`` -> H): every window
    buffer (train, validation, the freezing probe) and every loss of the run is made from it."""

    window: int  # T: windows of T calls (a window_schedule's T are <= it)
    batch_size: int  # B: windows per optimiser step, per rank
    stride: int  # frames between a window's consecutive calls
    anchor: str  # where windows start: "random", "start" (episode starts) or "call" (decision frames)
    strict_length: bool  # True: episodes shorter than a window are skipped; False: one padded, masked window
    replicas: int  # noise draws per window in the flow-matching loss
    write_source: str  # what the memory writes: "noised" or "generated" actions
    burn_in: int  # leading calls of a window written to memory but not in the loss
    write_repeats: int  # the training loss applies each write 1 .. this many times (1: once, as deployed)
    next_press_weight: float = 0.0  # λ of the next-press loss (0: none; docs/objectives.md)
    # its labels by (instruction id, correct presses so far), from the store's instructions
    next_press_table: torch.Tensor | None = field(default=None, compare=False, repr=False)

    @classmethod
    def from_config(cls, cfg: DictConfig, *, chunk_size: int, store: DemoStore | None = None) -> RecipeSpec:
        """``cfg.recipe`` and ``cfg.batch_size``; ``chunk_size`` (the policy's H) is the default stride; ``store``
        labels the next press when ``recipe.next_press_weight`` > 0."""
        recipe = cfg.recipe
        weight = recipe.next_press_weight  # its form is checked by the loss, which names it
        table = None
        if trains_next_press(cfg):
            require(store is not None, "recipe.next_press_weight", weight, "0 without a demo store to label")
            table = torch.from_numpy(next_press_table(store.instructions))
        return cls(window=recipe.window, batch_size=cfg.batch_size,
                   stride=recipe.stride if recipe.stride is not None else chunk_size, anchor=recipe.anchor,
                   strict_length=recipe.strict_length, replicas=recipe.replicas, write_source=recipe.write_source,
                   burn_in=recipe.burn_in, write_repeats=recipe.write_repeats, next_press_weight=weight,
                   next_press_table=table)

    def windows(self, store: DemoStore, policy: RecastPolicy, episodes: torch.Tensor, generator: torch.Generator,
                *, window: int | None = None, balance_by: dict[int, str] | None = None) -> TensorDictReplayBuffer:
        """The [B, T] window buffer over ``episodes`` (T = ``window``, default :attr:`window`)."""
        return window_data(store, policy, window=self.window if window is None else window,
                           batch_size=self.batch_size, stride=self.stride, anchor=self.anchor,
                           strict_length=self.strict_length, episodes=episodes, generator=generator,
                           balance_by=balance_by, labels=[keys.PROGRESS] if self.next_press_weight > 0 else [])

    def loss(self, policy: torch.nn.Module, generator: torch.Generator, *, training: bool,
             compile_step: bool = False) -> SequentialFlowMatchingLoss:
        """The sequential flow-matching loss of ``policy``, drawing its noise with ``generator``. ``training``:
        the optimised loss, with the recipe's ``write_repeats`` (validation measures one write per call, as
        deployed); ``compile_step``: through ``torch.compile``, for the training loss only."""
        return SequentialFlowMatchingLoss(policy, replicas=self.replicas, write_source=self.write_source,
                                          burn_in=self.burn_in, generator=generator, compile_step=compile_step,
                                          write_repeats=self.write_repeats if training else 1,
                                          next_press_weight=self.next_press_weight,
                                          next_press_table=self.next_press_table)
