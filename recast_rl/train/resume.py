"""Resuming a run: the config it may change, the recipe fields added since runs were saved, and the state
read back from ``checkpoints/last``."""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import torch
from omegaconf import DictConfig

from recast_rl.checkpoint import load_training_state, read_checkpoint_metadata
from recast_rl.train.curves import LossHistory
from recast_rl.train.distributed import DistInfo
from recast_rl.train.rng import restore_rng
from recast_rl.train.run_dir import RunDir
from recast_rl.train.setup import store_fingerprint

if TYPE_CHECKING:
    from torch.optim.lr_scheduler import LRScheduler
    from torch.optim.swa_utils import AveragedModel

    from recast_rl.data import DemoStore
    from recast_rl.policy import RecastPolicy

logger = logging.getLogger(__name__)

#: config entries a resumed run may change (everything else must equal the saved config)
RESUME_MAY_CHANGE = ("resume", "progress", "log_level", "logger", "eval", "threads", "compile_step")
#: recipe fields added after runs were saved, with the value those runs trained with (a resume compares them so)
RECIPE_FIELDS_ADDED: dict[str, Any] = {"write_repeats": 1, "next_press_weight": 0.0}


def check_run_dir(cfg: DictConfig, run: RunDir, config: dict) -> None:
    """A new run needs an empty run dir; a resumed one its checkpoint and the same config."""
    if not cfg.resume:
        if run.has_checkpoint():
            raise FileExistsError(f"out_dir={run.root} already holds a run (checkpoints/last); pass resume=true "
                                  "to continue it or choose another out_dir")
        return
    if not run.has_checkpoint():
        raise FileNotFoundError(f"resume=true but {run.last} does not exist: nothing to resume in out_dir={run.root}")
    saved = run.read_config()
    if isinstance(saved.get("recipe"), dict):  # a run saved before a recipe field existed trained without it
        saved["recipe"] = {**RECIPE_FIELDS_ADDED, **saved["recipe"]}
    changed = sorted(k for k in set(saved) | set(config)
                     if k not in RESUME_MAY_CHANGE and saved.get(k) != config.get(k))
    if changed:
        details = "; ".join(f"{k}: saved {saved.get(k)!r}, now {config.get(k)!r}" for k in changed)
        raise ValueError(f"resume=true with another config than the run in {run.root} ({details}); "
                         "resume with the saved config (config.yaml) or start a new out_dir")


@dataclass
class Progress:
    """Where the run stands: the step it starts after, the loss history, the best validation loss."""

    start_step: int = 0
    history: LossHistory = field(default_factory=LossHistory)
    best_val: float = math.inf


def check_resumed_store(run: RunDir, store: DemoStore) -> None:
    """A resumed run trains on the store it was saved with: its episodes, rows and commit record unchanged (a
    store that grew since would give another train/validation split, an episode trained on could become a
    validation one)."""
    saved = (read_checkpoint_metadata(run.last).get("extra") or {}).get("store") or {}
    now = store_fingerprint(store)
    changed = [f"{k}: saved {saved[k]!r}, now {now[k]!r}" for k in ("num_episodes", "num_rows", "metadata_sha256")
               if k in saved and saved[k] != now[k]]
    if changed:
        raise ValueError(f"resume=true: the demo store {store.path} changed since {run.last} was saved "
                         f"({'; '.join(changed)}); resume on the store the run trained on (its train/validation "
                         "split would change) or start a new out_dir")


def resume_progress(run: RunDir, info: DistInfo, policy: RecastPolicy, ema: AveragedModel,
                    optimizer: torch.optim.Optimizer, scheduler: LRScheduler,
                    generators: dict[str, torch.Generator]) -> Progress:
    """Load ``checkpoints/last`` into the policy, EMA, optimiser, schedule and this rank's generators."""
    state = load_training_state(run.last, policy=policy, ema_policy=ema, optimizer=optimizer,
                                scheduler=scheduler)
    progress = Progress(start_step=state["step"], history=LossHistory.from_dict(state["extra"]["history"]),
                        best_val=state["extra"]["best_val"] if state["extra"]["best_val"] is not None else math.inf)
    rank_states = state["extra"]["rng_ranks"]
    if rank_states != info.world_size:
        raise ValueError(f"the checkpoint was written by {rank_states} ranks, this run has {info.world_size}: "
                         "resume with the same number of processes")
    prefix = f"rank{info.rank}."
    restore_rng({k[len(prefix):]: v for k, v in state["rng_state"].items() if k.startswith(prefix)}, generators)
    logger.info("resumed %s at step %d", run.last.resolve().name, progress.start_step)
    return progress
