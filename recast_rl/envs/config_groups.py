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
:class:`~recast_rl.envs.config.EnvConfig` s.
"""

from __future__ import annotations

from typing import Any

from hydra.core.config_store import ConfigStore
from hydra.core.hydra_config import HydraConfig
from hydra.core.override_parser.overrides_parser import OverridesParser
from omegaconf import DictConfig, OmegaConf

from recast_rl.core.validation import require
from recast_rl.envs.config import (
    ENVS_DIR,
    EnvConfig,
    available_env_configs,
    env_configs_from_fields,
)

#: the group of one env (``env=NAME``) and of several (``envs=[NAME, ...]``)
ENV_GROUP = "env"
ENVS_GROUP = "envs"


def register_env_groups() -> None:
    """Register the ``envs`` group's options (one per ``envs/*.yaml``) in Hydra's ConfigStore.

    Call it before Hydra composes a recipe config (the recipes call it at import); idempotent."""
    store = ConfigStore.instance()
    for name in available_env_configs(ENVS_DIR):
        store.store(group=ENVS_GROUP, name=name, node={"defaults": [{f"/{ENV_GROUP}@{name}": name}]})


def selected_env_name() -> str:
    """The option of the ``env`` group Hydra composed (``env=PushCube`` -> ``"PushCube"``)."""
    require(HydraConfig.initialized(), "env", None, "a config composed by Hydra (HydraConfig names the chosen env)")
    choice = HydraConfig.get().runtime.choices.get(ENV_GROUP)
    require(isinstance(choice, str), ENV_GROUP, choice,
            f"one env config name (recipes of several envs take {ENVS_GROUP}=[A,B]); "
            f"available: {available_env_configs(ENVS_DIR)}")
    return choice


def selected_env_config(cfg: DictConfig) -> EnvConfig | None:
    """``cfg.env`` (the ``env`` group's composed node) as an EnvConfig named after the chosen option;
    None when the recipe's ``env`` is unset."""
    node = cfg.get(ENV_GROUP)
    if node is None:
        return None
    require(isinstance(node, DictConfig), ENV_GROUP, node, "a composed env config (env=NAME selects envs/NAME.yaml)")
    return EnvConfig.from_dict({"name": selected_env_name(), **OmegaConf.to_container(node, resolve=True)})


def composed_env_configs(cfg: DictConfig, node: str = ENVS_GROUP, example: str = "envs=[ButtonSequence-T1,PushCube]",
                         with_env: bool = False) -> dict[str, EnvConfig]:
    """``{name: EnvConfig}`` of the envs a multi-task recipe composed at ``cfg.<node>``, in order.

    ``with_env``: the recipe also takes ``env=NAME`` (the ``env`` group: one env, listed first)."""
    composed = OmegaConf.to_container(cfg[node], resolve=True) if cfg.get(node) else {}
    fields = {name: {"name": name, **f} for name, f in composed.items()}
    if with_env and cfg.get(ENV_GROUP) is not None:
        one = selected_env_fields(cfg, node)
        twice = sorted(set(one) & set(fields))
        require(not twice, ENV_GROUP, twice, f"env configs not also in {node}={list(fields)}")
        fields = {**one, **fields}
    require(bool(fields), node, [], f"at least one env config, e.g. {example}; "
            f"available: {available_env_configs(ENVS_DIR)}")
    return env_configs_from_fields(fields)


def selected_env_fields(cfg: DictConfig, node: str) -> dict[str, dict[str, Any]]:
    """``{name: fields}`` of ``env=NAME``; ``env=[A,B]`` (which Hydra merges into one node) is refused,
    naming ``<node>=[A,B]``, the spelling of several envs."""
    choice = HydraConfig.get().runtime.choices.get(ENV_GROUP)
    if not isinstance(choice, str):
        overrides = OverridesParser.create().parse_overrides(list(HydraConfig.get().overrides.task))
        names = [str(n) for o in overrides if o.key_or_group == ENV_GROUP for n in o.value()]
        require(False, ENV_GROUP, names, f"one env config name; several envs are {node}=[{','.join(names)}] "
                f"with {node}.NAME.FIELD=VALUE")
    return {choice: {"name": choice, **OmegaConf.to_container(cfg[ENV_GROUP], resolve=True)}}
