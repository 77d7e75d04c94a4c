"""The env configs as Hydra config groups, for every recipe.

Every recipe config puts ``pkg://recast_rl.configs`` on its ``hydra.searchpath``; that folder's ``env/``
is the top-level ``envs/`` folder, so each ``envs/NAME.yaml`` is an option of two groups:

- ``env`` (recipes of one env, ``train.py``, ``so101_rollout.py``): ``env=PushCube
  env.max_episode_steps=80`` places ``envs/PushCube.yaml`` at ``cfg.env``;
- ``envs`` (multi-task recipes, ``collect_demos.py``, ``evaluate.py``, ``state_interventions.py``):
  ``envs=[PushCube,ButtonSequence-T1] envs.PushCube.max_episode_steps=80`` places each at
  ``cfg.envs.<NAME>``. Its options live in Hydra's ConfigStore (:func:`register_env_groups`): one per
  env config, a defaults list that selects ``env/<NAME>`` at ``<NAME>``.

An unknown name is Hydra's error, which lists the available options; ``--help`` lists them too.
:func:`selected_env_config` and :func:`composed_env_configs` validate the composed nodes as
:class:`~recast_rl.envs.config.EnvConfig` s. The side dicts of earlier versions (``env_overrides``,
``task_overrides``, a list of names under the recipe's old key) are still read, with a ``FutureWarning``.
"""

from __future__ import annotations

import warnings
from collections.abc import Mapping
from typing import Any

from hydra.core.config_store import ConfigStore
from hydra.core.hydra_config import HydraConfig
from hydra.core.override_parser.overrides_parser import OverridesParser
from omegaconf import DictConfig, ListConfig, OmegaConf

from recast_rl.core.validation import require
from recast_rl.envs.config import (
    ENVS_DIR,
    EnvConfig,
    available_env_configs,
    env_configs_from_fields,
    read_env_fields,
)

#: the group of one env (``env=NAME``) and of several (``envs=[NAME, ...]``)
ENV_GROUP = "env"
ENVS_GROUP = "envs"
#: the side dicts of earlier versions, read with a FutureWarning
LEGACY_OVERRIDES = ("env_overrides", "task_overrides")


def register_env_groups() -> None:
    """Register the ``envs`` group's options (one per ``envs/*.yaml``) in Hydra's ConfigStore.

    Call it before Hydra composes a recipe config (the recipes call it at import); idempotent."""
    store = ConfigStore.instance()
    for name in available_env_configs(ENVS_DIR):
        store.store(group=ENVS_GROUP, name=name, node={"defaults": [{f"/{ENV_GROUP}@{name}": name}]})


def deprecated(old: str, new: str) -> None:
    warnings.warn(f"{old} is deprecated and will be removed: use {new}", FutureWarning, stacklevel=3)


def selected_env_name() -> str:
    """The option of the ``env`` group Hydra composed (``env=PushCube`` -> ``"PushCube"``)."""
    require(HydraConfig.initialized(), "env", None, "a config composed by Hydra (HydraConfig names the chosen env)")
    choice = HydraConfig.get().runtime.choices.get(ENV_GROUP)
    require(isinstance(choice, str), ENV_GROUP, choice,
            f"one env config name (recipes of several envs take {ENVS_GROUP}=[A,B]); "
            f"available: {available_env_configs(ENVS_DIR)}")
    return choice


def selected_env_config(cfg: DictConfig, legacy_overrides: Mapping[str, Any] | None = None,
                        legacy_key: str = "env_overrides") -> EnvConfig | None:
    """``cfg.env`` (the ``env`` group's composed node) as an EnvConfig named after the chosen option;
    None when the recipe's ``env`` is unset. ``legacy_overrides`` (the old ``legacy_key`` side dict) go
    on top, with a FutureWarning."""
    node = cfg.get(ENV_GROUP)
    if node is None:
        return None
    require(isinstance(node, DictConfig), ENV_GROUP, node, "a composed env config (env=NAME selects envs/NAME.yaml)")
    overrides = (OmegaConf.to_container(legacy_overrides, resolve=True) if isinstance(legacy_overrides, DictConfig)
                 else dict(legacy_overrides or {}))
    if overrides:
        deprecated(f"{legacy_key}={overrides}", "env.FIELD=VALUE, e.g. env.obs_mode=state")
    return EnvConfig.from_dict({"name": selected_env_name(), **OmegaConf.to_container(node, resolve=True),
                                **overrides})


def composed_env_configs(cfg: DictConfig, node: str = ENVS_GROUP, legacy_names: str | None = None,
                         example: str = "envs=[ButtonSequence-T1,PushCube]", legacy_replaces: bool = False,
                         with_env: bool = False) -> dict[str, EnvConfig]:
    """``{name: EnvConfig}`` of the envs a multi-task recipe composed at ``cfg.<node>``, in order.

    ``with_env``: the recipe also takes ``env=NAME`` (the ``env`` group: one env, listed first). Deprecated
    spellings, read with a FutureWarning: ``env=[A,B]`` there, ``cfg.<legacy_names>`` (env config names in
    place of ``cfg.<node>``; a mapping names them by its keys, as state_interventions' ``groups``; with
    ``legacy_replaces`` they replace the node's default envs, else both set is refused), and
    ``env_overrides`` / ``task_overrides`` (fields for every env / for one env) on top."""
    composed = OmegaConf.to_container(cfg[node], resolve=True) if cfg.get(node) else {}
    fields = {name: {"name": name, **f} for name, f in composed.items()}
    names = cfg.get(legacy_names) if legacy_names else None
    if isinstance(names, DictConfig):
        names = list(names) if not composed else None
    if names is not None:
        require(isinstance(names, ListConfig | list | tuple), legacy_names, names,
                f"a list, not a {type(names).__name__}, e.g. {example}")
        require(legacy_replaces or not composed, legacy_names, list(names),
                f"unset when {node}={list(composed)} names the envs")
        deprecated(f"naming the envs by {legacy_names}={list(names)}", f"{node}=[{','.join(map(str, names))}]"
                   + (f" (it replaces {node}={list(composed)})" if composed else ""))
        fields = {str(n): read_env_fields(str(n)) for n in names}
    if with_env and cfg.get(ENV_GROUP) is not None:
        one = selected_env_fields(cfg, node)
        twice = sorted(set(one) & set(fields))
        require(not twice, ENV_GROUP, twice, f"env configs not also in {node}={list(fields)}")
        fields = {**one, **fields}
    require(bool(fields), node, [], f"at least one env config, e.g. {example}; "
            f"available: {available_env_configs(ENVS_DIR)}")
    legacy = {k: OmegaConf.to_container(cfg[k], resolve=True) for k in LEGACY_OVERRIDES if cfg.get(k)}
    for key, value in legacy.items():
        deprecated(f"{key}={value}", f"{node}.NAME.FIELD=VALUE for each env, e.g. {node}.PushCube.obs_mode=state")
    return env_configs_from_fields(fields, legacy.get("env_overrides"), legacy.get("task_overrides"))


def selected_env_fields(cfg: DictConfig, node: str) -> dict[str, dict[str, Any]]:
    """``{name: fields}`` of ``env=NAME``; ``env=[A,B]`` (Hydra merges the files into one node) is the old
    spelling of ``<node>=[A,B]``: its names are read from their files, with a FutureWarning."""
    choice = HydraConfig.get().runtime.choices.get(ENV_GROUP)
    if isinstance(choice, str):
        return {choice: {"name": choice, **OmegaConf.to_container(cfg[ENV_GROUP], resolve=True)}}
    overrides = OverridesParser.create().parse_overrides(list(HydraConfig.get().overrides.task))
    (names,) = [[str(n) for n in o.value()] for o in overrides if o.key_or_group == ENV_GROUP]  # Hydra lists no choice
    fields_set = [o.input_line for o in overrides if o.key_or_group.startswith(f"{ENV_GROUP}.")]
    require(not fields_set, ENV_GROUP, names, f"one name when env fields are set ({fields_set}); for several envs "
            f"use {node}=[{','.join(names)}] and {node}.NAME.FIELD=VALUE")
    deprecated(f"env=[{','.join(names)}]", f"{node}=[{','.join(names)}]")
    return {n: read_env_fields(n) for n in names}
