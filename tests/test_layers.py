"""The import direction of docs/architecture.md ("How the pieces fit"): each layer imports only the
layers before it, read from the source (ast), so an upward import fails here, not in review. Every
module of ``recast_rl/`` belongs to a layer: a new top-level module or package that is in none fails."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "recast_rl"
#: layer -> the top-level ``recast_rl`` modules / packages in it, in the order of docs/architecture.md
LAYERS: dict[str, set[str]] = {
    "foundations": {"__init__", "keys", "core"},
    "model": {"config", "model", "policy", "objectives", "checkpoint"},
    "data": {"data"},
    "envs": {"envs"},
    "recipe support": {"cli", "configs"},
    "loops": {"collection", "train", "evaluation", "benchmarks", "recipes"},
}
FOUNDATIONS = LAYERS["foundations"]
#: layer -> the ``recast_rl`` modules it may import besides its own layer's (a dotted name allows that module
#: and its submodules)
ALLOWED: dict[str, set[str]] = {
    "foundations": set(),
    "model": FOUNDATIONS,
    "data": FOUNDATIONS | {"envs.so101.joints"},  # the LeRobot export names SO-101 joints (imported lazily)
    "envs": FOUNDATIONS,
    "recipe support": FOUNDATIONS | {"envs"},
    "loops": set().union(*(modules for layer, modules in LAYERS.items() if layer != "loops")),
}


def _layer(module: str) -> str | None:
    return next((layer for layer, modules in LAYERS.items() if module in modules), None)


def _imports(path: Path) -> set[str]:
    """The ``recast_rl`` modules a source file imports, dotted below the package (``from recast_rl import keys``
    -> ``keys``, ``from recast_rl.envs.so101.joints import X`` -> ``envs.so101.joints``)."""
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            parts = node.module.split(".")
            if parts[0] != "recast_rl":
                continue
            found |= {".".join(parts[1:])} if len(parts) > 1 else {alias.name for alias in node.names}
        elif isinstance(node, ast.Import):
            found |= {a.name.split(".", 1)[1] for a in node.names if a.name.startswith("recast_rl.")}
    return found


def _allowed(imported: str, layer: str) -> bool:
    top = imported.split(".")[0]
    if top in LAYERS[layer]:
        return True
    return any(imported == name or imported.startswith(f"{name}.") for name in ALLOWED[layer])


def _sources() -> list[Path]:
    return sorted(p for p in PACKAGE.rglob("*.py"))


@pytest.mark.parametrize("path", _sources(), ids=lambda p: str(p.relative_to(PACKAGE)))
def test_no_module_imports_a_layer_above_its_own(path):
    relative = path.relative_to(PACKAGE)
    module = relative.parts[0].removesuffix(".py")
    layer = _layer(module)
    assert layer is not None, (f"recast_rl/{relative}: {module!r} is in no layer of docs/architecture.md; add it to "
                               "one there and in LAYERS")
    upward = sorted(name for name in _imports(path) if not _allowed(name, layer))
    assert not upward, f"recast_rl/{relative} ({layer}) imports {upward}, above its layer (docs/architecture.md)"


def test_a_module_in_no_layer_or_importing_upward_is_caught():
    """The checks above can fail: an unknown top-level module has no layer, an upward import is not allowed."""
    assert _layer("scratch") is None
    assert not _allowed("policy", "data") and not _allowed("train.run", "envs")
    assert not _allowed("envs.factory", "data") and _allowed("envs.so101.joints", "data")
    assert _allowed("core.validation", "envs") and _allowed("envs.config", "loops")
    assert not _allowed("recipes.schemas", "recipe support")  # the schemas read the loops' choices


def test_every_top_level_module_is_in_exactly_one_layer():
    modules = {p.relative_to(PACKAGE).parts[0].removesuffix(".py") for p in _sources()}
    layered = [m for modules_ in LAYERS.values() for m in modules_]
    assert len(layered) == len(set(layered)), layered
    assert modules == set(layered), (sorted(modules - set(layered)), sorted(set(layered) - modules))


def test_the_store_layer_needs_no_simulator():
    for path in (PACKAGE / "data").rglob("*.py"):
        tree = ast.parse(path.read_text())
        imported = {n.module.split(".")[0] for n in ast.walk(tree) if isinstance(n, ast.ImportFrom) and n.module}
        imported |= {a.name.split(".")[0] for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}
        assert not imported & {"mani_skill", "sapien", "gymnasium"}, path
