"""Point SAPIEN at a Vulkan driver before it is imported.

SAPIEN needs a Vulkan device even for state observations. On CPU machines the project brings
lavapipe from Mesa 25 into ``third_party/vulkan/`` (``scripts/install_vulkan.sh``, run by
``make install``). :func:`ensure_vulkan` must run before ``import sapien`` / ``mani_skill``:

- ``VK_ICD_FILENAMES`` already set by the user: kept as is (an explicit choice).
- the project's lavapipe present: ``VK_ICD_FILENAMES`` points at its ICD json, its lib folder is
  prepended to ``LD_LIBRARY_PATH`` (for child processes) and its newer ``libdrm`` is preloaded
  (the dynamic loader reads ``LD_LIBRARY_PATH`` only at process start, so setting it here would
  not reach ``libvulkan_lvp.so``'s dependencies in this process).
- a system ICD registered (``/usr/share/vulkan/icd.d``, ``/etc/vulkan/icd.d``, e.g. NVIDIA's): used,
  and logged.
- none of these: :class:`VulkanNotFoundError` saying how to install lavapipe.

The Vulkan loader itself (``libvulkan1``) is not needed: SAPIEN ships one and falls back to it.
"""

from __future__ import annotations

import ctypes
import logging
import os
from pathlib import Path

logger = logging.getLogger(__name__)

PROJECT_ROOT = Path(__file__).resolve().parents[2]
VULKAN_DIR_ENV = "RECAST_VULKAN_DIR"
_LIB_SUBDIR = Path("root/usr/lib/x86_64-linux-gnu")
_ICD_NAME = "lvp_icd.json"
# lavapipe 25 needs libdrm >= 2.4.121; Debian 12 ships 2.4.114.
_PRELOAD = ("libdrm.so.2", "libdrm_amdgpu.so.1")
_SYSTEM_ICD_DIRS = (Path("/usr/share/vulkan/icd.d"), Path("/etc/vulkan/icd.d"))

_configured: str | None = None


class VulkanNotFoundError(RuntimeError):
    """No Vulkan driver SAPIEN could use was found."""


def vulkan_dir() -> Path:
    """Folder the install script unpacks lavapipe into (``$RECAST_VULKAN_DIR`` overrides)."""
    return Path(os.environ.get(VULKAN_DIR_ENV, PROJECT_ROOT / "third_party" / "vulkan"))


def ensure_vulkan() -> str:
    """Configure the process for SAPIEN's Vulkan renderer; returns the ICD json path used.

    Idempotent; call it before the first ``import sapien`` in a process.
    """
    global _configured
    if _configured is not None:
        return _configured
    user_icd = os.environ.get("VK_ICD_FILENAMES")
    folder = vulkan_dir()
    icd = folder / _ICD_NAME
    lib_dir = folder / _LIB_SUBDIR
    if user_icd:
        logger.info("Vulkan: keeping VK_ICD_FILENAMES=%s set by the caller", user_icd)
        _configured = user_icd
    elif icd.is_file() and (lib_dir / "libvulkan_lvp.so").is_file():
        os.environ["VK_ICD_FILENAMES"] = str(icd)
        old = os.environ.get("LD_LIBRARY_PATH", "")
        if str(lib_dir) not in old.split(":"):
            os.environ["LD_LIBRARY_PATH"] = f"{lib_dir}:{old}" if old else str(lib_dir)
        for name in _PRELOAD:
            ctypes.CDLL(str(lib_dir / name), mode=ctypes.RTLD_GLOBAL)
        logger.info("Vulkan: using the project's lavapipe at %s", icd)
        _configured = str(icd)
    else:
        system = sorted(str(p) for d in _SYSTEM_ICD_DIRS if d.is_dir() for p in d.glob("*.json"))
        if not system:
            raise VulkanNotFoundError(
                f"no Vulkan driver found: expected the project's lavapipe ICD at {icd} (or "
                f"${VULKAN_DIR_ENV}), VK_ICD_FILENAMES, or a system ICD in "
                f"{[str(d) for d in _SYSTEM_ICD_DIRS]}. Install lavapipe with `make install` or "
                "`bash scripts/install_vulkan.sh`."
            )
        logger.info("Vulkan: using the system ICDs %s", system)
        _configured = ":".join(system)
    return _configured
