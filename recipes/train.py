"""Train a RecastVLA policy (or Matched Base) on a demo store with sequential flow matching.

    python recipes/train.py data=demos/buttons env=ButtonSequence policy=small memory=shared out_dir=outputs/runs/shared
    python recipes/train.py data=demos/buttons env=ButtonSequence memory=none recipe=memory out_dir=outputs/runs/base
    python recipes/train.py ... env=ButtonSequence env.obs_mode=state eval.every=100  # closed-loop eval, state obs
    python recipes/train.py ... out_dir=outputs/runs/shared resume=true           # continue a killed run
    torchrun --nproc_per_node=2 recipes/train.py data=... device=cuda     # DistributedDataParallel

The run itself is :func:`recast_rl.train.run_training` (checks, data, policy and EMA, windows and loss,
optimiser, resume, loop): this script composes ``recipes/configs/train.yaml`` with the command line's
overrides and calls it. Validation uses the EMA weights on held-out episodes with fixed windows and noise;
``checkpoints/last`` is written every ``checkpoint_every`` steps and at the end, ``checkpoints/best`` at
each validation improvement. See docs/training.md.
"""

from __future__ import annotations

import hydra
from omegaconf import DictConfig

from recast_rl.cli import recipe_help
from recast_rl.train import run_training

recipe_help.register()


@hydra.main(config_path="configs", config_name="train", version_base=None)
def main(cfg: DictConfig) -> None:
    """One training run of the composed config (:func:`recast_rl.train.run_training`)."""
    run_training(cfg)


if __name__ == "__main__":
    main()
