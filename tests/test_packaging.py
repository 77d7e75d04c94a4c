"""The installed package (a wheel, not the source tree) reaches the env and recipe configs,
and the declared dependencies cover the code's imports."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
#: what the wheel is built from (the rest of the tree is not packaged)
SOURCES = ("pyproject.toml", "README.md", "recast_rl", "envs", "recipes/configs")
#: run with the installed copy first on the path, from a folder that is not the project
INSTALLED_CHECK = """
import sys
from pathlib import Path
site = Path(sys.argv[1])
import recast_rl
assert Path(recast_rl.__file__).resolve().is_relative_to(site.resolve()), recast_rl.__file__
from hydra import compose, initialize_config_dir
from recast_rl.envs.config import CONFIGS_DIR, available_env_configs, load_env_config
from recast_rl.envs.config_groups import selected_env_config
from hydra.core.hydra_config import HydraConfig
from omegaconf import open_dict
assert CONFIGS_DIR.resolve().is_relative_to(site.resolve()), CONFIGS_DIR
assert load_env_config("PushCube").task_id == "PushCube-v1"
with initialize_config_dir(config_dir=str(CONFIGS_DIR / "recipes"), version_base=None):
    cfg = compose("train", ["data=x", "out_dir=y", "env=PushCube", "env.max_episode_steps=80"],
                  return_hydra_config=True)
HydraConfig.instance().set_config(cfg)
assert cfg.recipe.name == "paper" and selected_env_config(cfg).max_episode_steps == 80
print("envs", len(available_env_configs()))
"""


def _copy_sources(dest: Path) -> None:
    ignore = shutil.ignore_patterns("__pycache__", "*.egg-info")
    for name in SOURCES:
        src = ROOT / name
        if src.is_dir():
            shutil.copytree(src, dest / name, symlinks=True, ignore=ignore)
        else:
            (dest / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, dest / name)


def test_an_installed_wheel_loads_an_env_config_and_a_recipe_config(tmp_path):
    src, dist, site, elsewhere = (tmp_path / d for d in ("src", "dist", "site", "elsewhere"))
    _copy_sources(src)
    elsewhere.mkdir()
    pip = [sys.executable, "-m", "pip", "--disable-pip-version-check", "--no-input", "-q"]
    subprocess.run([*pip, "wheel", "--no-deps", "--no-build-isolation", "--no-index", "-w", str(dist), str(src)],
                   check=True, cwd=tmp_path, capture_output=True, timeout=120)
    (wheel,) = dist.glob("recast_rl-*.whl")
    subprocess.run([*pip, "install", "--no-deps", "--no-index", "--target", str(site), str(wheel)], check=True,
                   cwd=tmp_path, capture_output=True, timeout=120)
    shipped = {p.relative_to(site / "recast_rl" / "configs").as_posix()
               for p in (site / "recast_rl" / "configs").rglob("*.yaml")}
    assert {f"env/{p.name}" for p in (ROOT / "envs").glob("*.yaml")} <= shipped
    assert {f"recipes/{p.relative_to(ROOT / 'recipes' / 'configs').as_posix()}"
            for p in (ROOT / "recipes" / "configs").rglob("*.yaml")} <= shipped
    assert not (site / "recast_rl" / "configs" / "env").is_symlink()  # a copy, not a link back into the tree
    env = {**os.environ, "PYTHONPATH": str(site)}  # the installed copy first; the venv supplies the dependencies
    done = subprocess.run([sys.executable, "-c", INSTALLED_CHECK, str(site)], cwd=elsewhere, env=env,
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert done.stdout.split() == ["envs", str(len(list((ROOT / "envs").glob("*.yaml"))))]


def test_pytest_hides_only_named_third_party_deprecations():
    """No blanket ``ignore::DeprecationWarning``: each ignored deprecation names its message or module, and
    none is the project's own (its FutureWarnings are never ignored)."""
    filters = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["pytest"]["ini_options"]["filterwarnings"]
    for entry in filters:
        action, message, category, module = [*entry.split(":"), "", "", ""][:4]
        if action == "ignore":
            assert "Deprecation" in category and (message or module), entry
            assert not module.startswith(("recast_rl", "recipes", "tests")), entry


def test_the_extras_install_the_optional_loggers():
    """``logger=tensorboard|wandb`` (``recast_rl.train.checks.LOGGERS``) each have an extra that installs
    their package."""
    extras = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["optional-dependencies"]
    for name in ("tensorboard", "wandb"):
        assert any(req.startswith(name) for req in extras[name]), extras.get(name)
