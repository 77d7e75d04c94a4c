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
