"""``python recipes/NAME.py --help``: the recipe's docstring, its options with their comments, its config groups.

Each recipe config sets ``hydra.help.template: ${recipe_help:NAME}``; the ``recipe_help`` resolver
(:func:`register`, which each recipe calls at import) builds the text from

- the docstring of the running script (``__main__``);
- ``recipes/configs/NAME.yaml`` as written, comments included (its ``hydra`` block and Hydra's own defaults left out);
- the config groups of that file's defaults list, each with its default and the options Hydra finds
  (the env configs for ``env`` / ``envs``), not every group of the shared config folder.
"""

from __future__ import annotations

import sys
from pathlib import Path

import yaml
from omegaconf import OmegaConf

from recast_rl.envs.config import CONFIGS_DIR

RESOLVER = "recipe_help"
RECIPE_CONFIGS = CONFIGS_DIR / "recipes"
#: top-level blocks of a recipe config the help leaves out, and defaults entries (Hydra's own groups)
HIDDEN_BLOCKS = ("hydra:",)
HIDDEN_DEFAULTS = ("  - override hydra/",)


def recipe_config_path(recipe: str) -> Path:
    return RECIPE_CONFIGS / f"{recipe}.yaml"


def option_lines(text: str) -> list[str]:
    """The config's lines, without its leading comment (the usage lines the docstring repeats), its
    ``hydra`` block and the defaults entries of Hydra's own groups."""
    lines = text.splitlines()
    while lines and (lines[0].startswith("#") or not lines[0].strip()):
        lines.pop(0)
    kept, hidden = [], False
    for line in lines:
        if line and not line[0].isspace() and not line.startswith("#"):
            hidden = line.startswith(HIDDEN_BLOCKS)
        if not hidden and not line.startswith(HIDDEN_DEFAULTS):
            kept.append(line)
    while kept and not kept[-1].strip():
        kept.pop()
    return kept


def config_groups(text: str) -> list[tuple[str, str, object]]:
    """``(group, package, default)`` for each config group of the config's defaults list (Hydra's own left out)."""
    groups = []
    for entry in (yaml.safe_load(text) or {}).get("defaults", []):
        if not isinstance(entry, dict):
            continue  # _self_
        ((key, default),) = entry.items()
        if key.startswith("override ") or key.startswith("hydra/"):
            continue
        group, _, package = key.partition("@")
        groups.append((group, package or group, default))
    return groups


def group_options(group: str) -> list[str]:
    """The options of ``group``: the YAML files under the recipe folder and ``recast_rl/configs`` (the env
    configs), and those Hydra's config loader finds (the ConfigStore's ``envs`` options, when initialised)."""
    from hydra.core.global_hydra import GlobalHydra

    options = {p.stem for folder in (RECIPE_CONFIGS, CONFIGS_DIR) for p in (folder / group).glob("*.yaml")}
    if GlobalHydra.instance().is_initialized():
        options |= set(GlobalHydra.instance().config_loader().get_group_options(group))
    return sorted(options)


def shown(default: object) -> str:
    """A defaults-list value as the command line spells it (``null``, ``paper``, ``[A,B]``)."""
    if default is None:
        return "null (none)"
    return f"[{','.join(map(str, default))}]" if isinstance(default, list) else str(default)


def group_lines(text: str) -> list[str]:
    lines = []
    for group, package, default in config_groups(text):
        key = group if package == group else f"{group}@{package}"
        several = isinstance(default, list)
        lines.append(f"  {key} ({key}={'[A,B]' if several else 'OPTION'}, then "
                     f"{package}{'.A' if several else ''}.FIELD=VALUE; default: {shown(default)}):")
        lines.append("    " + ", ".join(group_options(group)))
    return lines


def recipe_help(recipe: str) -> str:
    """The help text of ``recipes/<recipe>.py`` (``$`` doubled: Hydra passes it through ``string.Template``)."""
    text = recipe_config_path(recipe).read_text()
    doc = (getattr(sys.modules.get("__main__"), "__doc__", None) or "").strip()
    groups = group_lines(text)
    parts = [f"{recipe}: {doc}" if doc else recipe, "",
             f"== Options (recipes/configs/{recipe}.yaml; override any with KEY=VALUE) ==", *option_lines(text)]
    if groups:
        parts += ["", "== Config groups ==", *groups]
    parts += ["", "Print the composed config: --cfg job (add --resolve to resolve interpolations); "
              "Hydra's own options: --hydra-help"]
    return "\n".join(parts).replace("$", "$$") + "\n"


def register() -> None:
    """Register the ``recipe_help`` resolver (idempotent)."""
    OmegaConf.register_new_resolver(RESOLVER, recipe_help, replace=True)
