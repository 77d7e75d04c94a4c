"""One result row per job of a Hydra sweep (``-m``), and the sweep's table from every row of its folder.

A job computes its row (a JSON object) through :func:`run_row`, which writes it atomically to
``ROWS/<digest of the job's config>.json``: a killed sweep leaves whole rows only, and the same command
run again skips the grid points whose row is there. :class:`TableCallback` (a ``hydra.callbacks`` entry)
formats every row of the folder with the script's table function when the run or the sweep ends, logs
the table and writes it beside the rows. Hydra's basic launcher runs the jobs one after another in one
process, so the callback sees every row the sweep wrote.
"""

from __future__ import annotations

import hashlib
import json
import logging
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

from hydra.experimental.callback import Callback
from hydra.utils import get_method
from omegaconf import DictConfig, OmegaConf

from recast_rl.core.atomic import write_text_atomic

logger = logging.getLogger(__name__)

#: a sweep's table from its rows
TableFn = Callable[[list[dict]], str]


def row_key(cfg: DictConfig, ignore: Iterable[str] = ("out",)) -> str:
    """A digest of the job's resolved config without ``ignore`` (the folder): the same grid point, the same key."""
    values = {k: v for k, v in OmegaConf.to_container(cfg, resolve=True).items() if k not in set(ignore)}
    return hashlib.sha256(json.dumps(values, sort_keys=True).encode()).hexdigest()[:16]


def run_row(cfg: DictConfig, folder: str | Path, compute: Callable[[], dict[str, Any]]) -> dict[str, Any]:
    """The job's row: read back if ``folder`` has it, else ``compute()`` written there atomically."""
    path = Path(folder) / f"{row_key(cfg)}.json"
    if path.is_file():
        logger.info("%s: this grid point's row is there, skipped", path)
        return json.loads(path.read_text())
    record = compute()
    path.parent.mkdir(parents=True, exist_ok=True)
    write_text_atomic(path, json.dumps(record) + "\n")
    return record


def read_rows(paths: Iterable[str | Path]) -> list[dict]:
    """The rows of sweep folders (their ``rows/`` or the folder itself, in the order written) and of JSON-lines
    files (one row a line), in the order given."""
    records = []
    for path in map(Path, paths):
        if path.is_dir():
            folder = path / "rows" if (path / "rows").is_dir() else path
            files = sorted(folder.glob("*.json"), key=lambda p: (p.stat().st_mtime_ns, p.name))
            records += [json.loads(p.read_text()) for p in files]
        elif path.is_file():
            records += [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
        else:
            raise FileNotFoundError(f"no rows at {path}: expected a sweep folder or a JSON-lines file")
    return records


class TableCallback(Callback):
    """At the end of a run or a sweep: the table of every row in ``rows``, written to ``out`` and logged
    (:meth:`emit`; a script's subclass may print it instead).

    ``table`` is the dotted name of the script's ``rows -> str`` function (``__main__.table``)."""

    def __init__(self, table: str, rows: str, out: str) -> None:
        self.table, self.rows, self.out = table, Path(rows), Path(out)

    def emit(self, text: str) -> None:
        """Show the table (logged here)."""
        logger.info("%s", text)

    def write(self) -> str:
        """Format, write and show the table; return it."""
        fn: TableFn = get_method(self.table)
        text = fn(read_rows([self.rows]) if self.rows.is_dir() else [])
        self.out.parent.mkdir(parents=True, exist_ok=True)
        write_text_atomic(self.out, text + "\n")
        self.emit(text)
        return text

    def on_run_end(self, config: DictConfig, **kwargs: Any) -> None:
        self.write()

    def on_multirun_end(self, config: DictConfig, **kwargs: Any) -> None:
        self.write()
