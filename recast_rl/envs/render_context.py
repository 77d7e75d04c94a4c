"""Keep SAPIEN's renderer alive in a process that renders, so each camera env does not rebuild it.

SAPIEN frees its Vulkan renderer (and the pipelines it compiled) when the last ``RenderSystem`` in
the process is destroyed. On lavapipe (the CPU Vulkan driver, ``recast_rl/envs/vulkan.py``) building
them again costs ~11 s of CPU in the first camera picture of the next env: the evaluation built one
rendered env per video episode and closed it, so every video paid that again (``make demo``: 3 per
evaluated policy). :func:`hold_render_context` keeps one empty ``RenderSystem`` per render device
for the life of the process, and later camera envs start in ~0.3 s (``benchmarks/render_context.py``
measures both side by side). :func:`release_render_contexts` lets it go (memory back to the driver).
"""

from __future__ import annotations

import logging

import sapien

logger = logging.getLogger(__name__)

_held: dict[str, sapien.render.RenderSystem] = {}


def hold_render_context(device: sapien.Device) -> None:
    """Keep an empty ``RenderSystem`` on ``device`` (a ManiSkill env's render device) until released."""
    if not isinstance(device, sapien.Device):
        raise TypeError(f"device={device!r}: expected a sapien.Device (a ManiSkill env's render device)")
    key = str(device)
    if key not in _held:
        _held[key] = sapien.render.RenderSystem(device)
        logger.debug("holding SAPIEN's render context on %s for this process", key)


def held_render_devices() -> tuple[str, ...]:
    """The render devices whose context this process holds."""
    return tuple(_held)


def release_render_contexts() -> None:
    """Drop the held contexts; the renderer is freed once no env uses it either."""
    _held.clear()
