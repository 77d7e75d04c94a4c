"""Overlay the train/validation loss curves of several training runs in one PNG (``--success``: their
closed-loop success per task instead, recorded by ``train.py eval.every``).

    python recipes/plot_runs.py outputs/runs/base outputs/runs/layer_local outputs/runs/shared --out curves.png
    python recipes/plot_runs.py runs/exp/curve_mb runs/exp/curve_oracle --success --out success.png

Each RUN_DIR is an ``out_dir`` of ``recipes/train.py`` (its ``curves.json`` and ``config.yaml``);
a run's label is its memory kind and recipe (``shared / paper``) unless ``--labels`` names them.
"""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

from recast_rl.train.curves import LossHistory, plot_curves, plot_success_curves
from recast_rl.train.run_dir import RunDir

logger = logging.getLogger("plot_runs")


def run_label(run_dir: Path) -> str:
    config = RunDir(run_dir).read_config()
    return f"{config['memory']} / {config['recipe']['name']}"


def main(argv: list[str] | None = None) -> Path:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("runs", nargs="+", type=Path, help="training run directories (out_dir)")
    parser.add_argument("--out", type=Path, required=True, help="PNG to write")
    parser.add_argument("--labels", nargs="*", default=None, help="one label per run (default: memory / recipe)")
    parser.add_argument("--title", default="", help="figure title")
    parser.add_argument("--smooth", type=int, default=1, help="moving average of the train loss over N entries")
    parser.add_argument("--success", action="store_true", help="plot closed-loop success per task, not the loss")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    if args.labels is not None and len(args.labels) != len(args.runs):
        parser.error(f"--labels names {len(args.labels)} runs, {len(args.runs)} were given")
    labels = args.labels if args.labels is not None else [run_label(r) for r in args.runs]
    runs = [(label, LossHistory.load(r)) for label, r in zip(labels, args.runs, strict=True)]
    if args.success:
        out = plot_success_curves(runs, args.out, title=args.title)
        for label, history in runs:
            logger.info("%s: %s", label, {t: points for t, points in history.success.items()})
        logger.info("wrote %s", out)
        return out
    out = plot_curves(runs, args.out, title=args.title, smooth=args.smooth)
    for label, history in runs:
        last_val = f"{history.val[-1][1]:.4f} at step {history.val[-1][0]}" if history.val else "-"
        logger.info("%s: %d train points, last val %s", label, len(history.train), last_val)
    logger.info("wrote %s", out)
    return out


if __name__ == "__main__":
    main()
