"""ManiSkill3 environments as TorchRL envs (wrapper, configs, factory), custom tasks and experts.

Importing this package configures Vulkan for SAPIEN (see :mod:`recast_rl.envs.vulkan`) before any
submodule imports ``sapien`` or ``mani_skill``.
"""

from recast_rl.envs.vulkan import ensure_vulkan

ensure_vulkan()
