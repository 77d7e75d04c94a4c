"""Loss and success history of a run (``curves.json``) and curve PNGs (one run or several overlaid)."""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

from recast_rl.core.atomic import write_text_atomic

CURVES_FILE = "curves.json"


@dataclass
class LossHistory:
    """(step, value) pairs of the train loss, the validation loss (EMA weights) and, per task, the
    closed-loop success rate of the EMA policy (``eval.every``)."""

    train: list[tuple[int, float]] = field(default_factory=list)
    val: list[tuple[int, float]] = field(default_factory=list)
    success: dict[str, list[tuple[int, float]]] = field(default_factory=dict)

    def to_dict(self) -> dict:
        return {"train": [list(p) for p in self.train], "val": [list(p) for p in self.val],
                "success": {task: [list(p) for p in points] for task, points in self.success.items()}}

    @classmethod
    def from_dict(cls, data: dict) -> LossHistory:
        """``data`` from :meth:`to_dict`; files written before success was recorded have no "success"."""
        return cls([(int(s), float(v)) for s, v in data["train"]], [(int(s), float(v)) for s, v in data["val"]],
                   {str(t): [(int(s), float(v)) for s, v in points] for t, points in data.get("success", {}).items()})

    def truncate(self, step: int) -> LossHistory:
        """Entries up to ``step`` (a resumed run drops what the killed run logged past its checkpoint)."""
        return LossHistory([p for p in self.train if p[0] <= step], [p for p in self.val if p[0] <= step],
                           {t: [p for p in points if p[0] <= step] for t, points in self.success.items()})

    def save(self, run_dir: str | Path) -> Path:
        return write_text_atomic(Path(run_dir) / CURVES_FILE, json.dumps(self.to_dict()))

    @classmethod
    def load(cls, run_dir: str | Path) -> LossHistory:
        path = Path(run_dir) / CURVES_FILE
        if not path.is_file():
            raise FileNotFoundError(f"{path} does not exist: {run_dir} is not a training run directory")
        return cls.from_dict(json.loads(path.read_text()))


def plot_curves(runs: Sequence[tuple[str, LossHistory]], out: str | Path, *, title: str = "",
                smooth: int = 1) -> Path:
    """Train (thin) and validation (thick, markers) loss of each ``(label, history)`` on one log-scale PNG.

    ``smooth`` > 1 averages the train loss over that many consecutive entries.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.5))
    for i, (label, history) in enumerate(runs):
        color = f"C{i % 10}"
        if history.train:
            steps, values = zip(*history.train, strict=True)
            if smooth > 1:
                values = [sum(values[max(0, j - smooth + 1): j + 1]) / len(values[max(0, j - smooth + 1): j + 1])
                          for j in range(len(values))]
            ax.plot(steps, values, color=color, alpha=0.45, lw=1, label=f"{label} train")
        if history.val:
            steps, values = zip(*history.val, strict=True)
            ax.plot(steps, values, color=color, lw=2, marker="o", ms=3, label=f"{label} val (EMA)")
    ax.set_xlabel("optimiser step")
    ax.set_ylabel("flow-matching loss")
    ax.set_yscale("log")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8)
    if title:
        ax.set_title(title, fontsize=10)
    return _save(fig, out)


def plot_success_curves(runs: Sequence[tuple[str, LossHistory]], out: str | Path, *, title: str = "") -> Path:
    """Closed-loop success vs optimiser step: one panel per task, one line per ``(label, history)``.

    Raises ``ValueError`` when no run recorded a success rate (train.py ``eval.every`` was 0)."""
    tasks = sorted({task for _, history in runs for task in history.success})
    if not tasks:
        raise ValueError("no run recorded a closed-loop success rate: train with eval.every > 0")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(tasks), figsize=(4.2 * len(tasks), 3.6), squeeze=False, sharey=True)
    for ax, task in zip(axes[0], tasks, strict=True):
        for i, (label, history) in enumerate(runs):
            if history.success.get(task):
                steps, rates = zip(*history.success[task], strict=True)
                ax.plot(steps, [100 * r for r in rates], color=f"C{i % 10}", marker="o", ms=3, label=label)
        ax.set_title(task, fontsize=9)
        ax.set_xlabel("optimiser step")
        ax.set_ylim(-3, 103)
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel("closed-loop success (%)")
    axes[0][-1].legend(fontsize=8)
    if title:
        fig.suptitle(title, fontsize=10)
    return _save(fig, out)


def _save(fig, out: str | Path) -> Path:
    """Lay out, write ``out`` (PNG, parents created) and close ``fig``."""
    import matplotlib.pyplot as plt

    fig.tight_layout()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=120)
    plt.close(fig)
    return out
