"""Recipes in-process: load a script from ``recipes/`` as a module, or run it with Hydra overrides (a recipe
whose run is one library call, ``train``, runs that call: ``recast_rl.train.run_training``)."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path
from types import ModuleType

from hydra import compose, initialize_config_dir
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, open_dict

from recast_rl.envs.config_groups import register_env_groups

RECIPES = Path(__file__).resolve().parents[2] / "recipes"


def load_recipe(name: str) -> ModuleType:
    """``recipes/<name>.py`` as a module (registered in ``sys.modules``: its dataclasses resolve through it)."""
    spec = importlib.util.spec_from_file_location(f"{name}_recipe", RECIPES / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


def compose_recipe(name: str, overrides: list[str]) -> DictConfig:
    """``recipes/configs/<name>.yaml`` with ``overrides``, as ``hydra.main`` composes it: HydraConfig set
    (it names the chosen ``env``), the ``envs`` group registered, the ``hydra`` node removed."""
    register_env_groups()
    with initialize_config_dir(config_dir=str(RECIPES / "configs"), version_base=None):
        cfg = compose(name, overrides=overrides, return_hydra_config=True)
    HydraConfig.instance().set_config(cfg)
    with open_dict(cfg):
        del cfg["hydra"]
    return cfg


def run_recipe(name: str, overrides: list[str]) -> None:
    """``python recipes/<name>.py *overrides``, in this process (config ``recipes/configs/<name>.yaml``)."""
    if name == "train":  # recipes/train.py only composes the config and calls the library
        from recast_rl.train import run_training

        run_training(compose_recipe(name, overrides))
        return
    recipe = load_recipe(name)
    recipe.main(compose_recipe(name, overrides))


def kill_at_first_checkpoint(args: list[str], run_dir: Path, *, cwd: Path, env: dict, timeout: float = 300) -> int:
    """Start ``args`` (a training run into ``run_dir``), SIGKILL it as soon as ``checkpoints/last`` exists, and
    return the step that checkpoint holds."""
    import os
    import signal
    import subprocess
    import time

    from recast_rl.checkpoint import read_checkpoint_metadata

    proc = subprocess.Popen(args, cwd=cwd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + timeout
    while not (run_dir / "checkpoints" / "last").exists():
        assert proc.poll() is None, proc.stderr.read()[-3000:]
        assert time.monotonic() < deadline, "no checkpoint appeared"
        time.sleep(0.02)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    return read_checkpoint_metadata(run_dir / "checkpoints" / "last")["step"]
