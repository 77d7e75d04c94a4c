"""A training run's directory: its config, step checkpoints and the ``last`` / ``best`` pointers.

::

    <out_dir>/
        config.yaml                      the resolved training config
        logs/                            TorchRL logger output (CSV: logs/train/scalars/<name>.csv)
        checkpoints/step_0000200/        one checkpoint (recast_rl.checkpoint format)
        checkpoints/last -> step_...     symlink, replaced atomically (os.replace) after each save
        checkpoints/best -> step_...     lowest validation loss so far
        curves.json, curves.png          loss history and its plot

Step directories no pointer references are removed after the pointers move, so at most two
checkpoints are kept. A crash at any moment leaves ``last`` pointing at a complete checkpoint.
"""

from __future__ import annotations

import os
import shutil
import uuid
from pathlib import Path

import yaml

from recast_rl.core.atomic import write_text_atomic

CONFIG_FILE = "config.yaml"
POINTERS = ("last", "best")


class RunDir:
    def __init__(self, root: str | os.PathLike) -> None:
        self.root = Path(root)
        self.checkpoints = self.root / "checkpoints"

    @property
    def last(self) -> Path:
        return self.checkpoints / "last"

    @property
    def best(self) -> Path:
        return self.checkpoints / "best"

    def has_checkpoint(self) -> bool:
        return self.last.exists()

    def step_path(self, step: int) -> Path:
        return self.checkpoints / f"step_{step:07d}"

    def point(self, name: str, target: Path) -> None:
        """Make ``checkpoints/<name>`` point at ``target`` (a step directory), atomically."""
        if name not in POINTERS:
            raise ValueError(f"pointer {name!r}: expected one of {POINTERS}")
        link = self.checkpoints / name
        tmp = self.checkpoints / f".{name}.{uuid.uuid4().hex[:8]}"
        os.symlink(target.name, tmp)
        os.replace(tmp, link)

    def prune(self) -> None:
        """Remove step directories no pointer references."""
        keep = {os.readlink(self.checkpoints / n) for n in POINTERS if (self.checkpoints / n).is_symlink()}
        for path in self.checkpoints.glob("step_*"):
            if path.name not in keep:
                shutil.rmtree(path, ignore_errors=True)

    def write_config(self, config: dict) -> None:
        self.root.mkdir(parents=True, exist_ok=True)
        write_text_atomic(self.root / CONFIG_FILE, yaml.safe_dump(config, sort_keys=False))

    def read_config(self) -> dict:
        """The saved run config; a missing, empty or damaged ``config.yaml`` raises naming the file."""
        path = self.root / CONFIG_FILE
        if not path.is_file():
            raise FileNotFoundError(f"{path} is missing: the run in {self.root} cannot be resumed without the "
                                    "config it trained with (start a new out_dir)")
        try:
            config = yaml.safe_load(path.read_text())
        except yaml.YAMLError as err:
            raise ValueError(f"{path} is damaged ({err}); expected the run's config as YAML") from err
        if not isinstance(config, dict) or not config:
            raise ValueError(f"{path} holds {config!r}; expected the run's config (a mapping), as train.py wrote it")
        return config
