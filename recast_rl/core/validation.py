"""The checks every config dataclass shares: one message format naming field, value and expectation."""

from __future__ import annotations

from typing import Any


def is_positive_int(value: Any) -> bool:
    """An ``int`` ≥ 1 (``bool`` is not accepted, though it is an ``int`` subclass)."""
    return isinstance(value, int) and not isinstance(value, bool) and value >= 1


def require(condition: bool, name: str, value: Any, expected: str) -> None:
    """Raise ``ValueError("<name>=<value> is invalid: expected <expected>")`` unless ``condition``."""
    if not condition:
        raise ValueError(f"{name}={value!r} is invalid: expected {expected}")


def refuse_renamed(config: Any, old: str, new: str) -> None:
    """Refuse a recipe config that still sets the option ``old``, renamed ``new`` (an error, never
    silently ignored); ``config`` is a mapping or a DictConfig whose ``old`` defaults to null."""
    value = config.get(old)
    if value is not None:
        raise ValueError(f"{old}={value!r} is no longer an option: it was renamed {new}= (every recipe names its "
                         f"output directory {new}=); pass {new}={value}")
