"""The import direction of docs/architecture.md ("How the pieces fit"): each layer imports only the
layers before it, read from the source (ast), so an upward import fails here, not in review."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "recast_rl"
FOUNDATIONS = {"keys", "validation", "atomic", "threads", "so101_joints"}
MODEL = {"config", "model", "policy", "objectives", "checkpoint"}
#: layer -> the top-level recast_rl modules / packages it may import (besides its own)
ALLOWED: dict[str, set[str]] = {
    "foundations": {"keys"},
    "model": FOUNDATIONS | MODEL,
    "data": FOUNDATIONS,
    "envs": FOUNDATIONS,
}


def _layer(module: str) -> str | None:
    if module in FOUNDATIONS:
        return "foundations"
    if module in MODEL:
        return "model"
    return module if module in ("data", "envs") else None


def _imports(path: Path) -> set[str]:
    """The top-level recast_rl modules a source file imports (``from recast_rl import keys`` -> keys)."""
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            parts = node.module.split(".")
            if parts[0] != "recast_rl":
                continue
            found |= {parts[1]} if len(parts) > 1 else {alias.name for alias in node.names}
        elif isinstance(node, ast.Import):
            found |= {a.name.split(".")[1] for a in node.names if a.name.startswith("recast_rl.")}
    return found


def _sources() -> list[Path]:
    return sorted(p for p in PACKAGE.rglob("*.py"))


@pytest.mark.parametrize("path", _sources(), ids=lambda p: str(p.relative_to(PACKAGE)))
def test_no_module_imports_a_layer_above_its_own(path):
    relative = path.relative_to(PACKAGE)
    module = relative.parts[0].removesuffix(".py")
    layer = _layer(module)
    if layer is None:  # collect, train, evaluation: the loops that join the layers
        return
    upward = sorted(_imports(path) - ALLOWED[layer] - {module})
    assert not upward, f"recast_rl/{relative} ({layer}) imports {upward}, above its layer (docs/architecture.md)"


def test_the_store_layer_needs_no_simulator():
    for path in (PACKAGE / "data").rglob("*.py"):
        tree = ast.parse(path.read_text())
        imported = {n.module.split(".")[0] for n in ast.walk(tree) if isinstance(n, ast.ImportFrom) and n.module}
        imported |= {a.name.split(".")[0] for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}
        assert not imported & {"mani_skill", "sapien", "gymnasium"}, path
