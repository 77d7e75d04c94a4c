"""ensure_vulkan's choices and the task-hook registry."""

from __future__ import annotations

import pytest
import torch

from recast_rl.envs import hooks, vulkan


@pytest.fixture
def fresh_vulkan(monkeypatch, tmp_path):
    monkeypatch.setattr(vulkan, "_configured", None)
    monkeypatch.setattr(vulkan, "_SYSTEM_ICD_DIRS", (tmp_path / "icd.d",))
    monkeypatch.setenv(vulkan.VULKAN_DIR_ENV, str(tmp_path / "vk"))
    monkeypatch.delenv("VK_ICD_FILENAMES", raising=False)
    yield tmp_path
    monkeypatch.setattr(vulkan, "_configured", None)


def test_missing_vulkan_says_how_to_install(fresh_vulkan):
    with pytest.raises(vulkan.VulkanNotFoundError, match="make install"):
        vulkan.ensure_vulkan()


def test_user_icd_is_kept(fresh_vulkan, monkeypatch):
    monkeypatch.setenv("VK_ICD_FILENAMES", "/opt/my_icd.json")
    assert vulkan.ensure_vulkan() == "/opt/my_icd.json"


def test_system_icd_used_when_no_project_lavapipe(fresh_vulkan):
    icd_dir = fresh_vulkan / "icd.d"
    icd_dir.mkdir()
    (icd_dir / "nvidia_icd.json").write_text("{}")
    assert vulkan.ensure_vulkan() == str(icd_dir / "nvidia_icd.json")


def test_project_lavapipe_is_installed_here():
    # make install brings it; the rest of tests/envs relies on it
    assert (vulkan.vulkan_dir() / "lvp_icd.json").is_file()


def test_hooks_registry(monkeypatch):
    monkeypatch.setattr(hooks, "_REGISTRY", {})
    assert hooks.task_hooks("Unknown-v1") is hooks.MARKOV_HOOKS
    mine = hooks.TaskHooks(task_state=hooks.whitelist_method("state_vec"))
    hooks.register_task_hooks("Mine-v1", mine)
    hooks.register_task_hooks("Mine-v1", mine)  # same hooks again: fine (module re-import)
    with pytest.raises(ValueError, match="already registered"):
        hooks.register_task_hooks("Mine-v1", hooks.MARKOV_HOOKS)

    class Env:
        num_envs = 2
        instruction = "press blue"

        def state_vec(self):
            return torch.ones(2, 3, dtype=torch.float64)

    assert hooks.task_hooks("Mine-v1").task_state(Env(), {}, {}).dtype == torch.float32
    assert hooks.instruction_attribute("instruction")(Env()) == ["press blue", "press blue"]
