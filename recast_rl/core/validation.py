"""The checks every config dataclass shares: one message format naming field, value and expectation."""

from __future__ import annotations

import math
from typing import Any


def is_positive_int(value: Any) -> bool:
    """An ``int`` ≥ 1 (``bool`` is not accepted, though it is an ``int`` subclass)."""
    return isinstance(value, int) and not isinstance(value, bool) and value >= 1


def is_count(value: Any) -> bool:
    """An ``int`` ≥ 0 (not a ``bool``)."""
    return isinstance(value, int) and not isinstance(value, bool) and value >= 0


def is_finite_number(value: Any) -> bool:
    """An ``int`` or ``float`` that is finite (not a ``bool``, not NaN or ±inf)."""
    return isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)


def is_positive_float(value: Any) -> bool:
    """A finite number > 0 (an ``int`` counts)."""
    return is_finite_number(value) and value > 0


def require(condition: bool, name: str, value: Any, expected: str) -> None:
    """Raise ``ValueError("<name>=<value> is invalid: expected <expected>")`` unless ``condition``."""
    if not condition:
        raise ValueError(f"{name}={value!r} is invalid: expected {expected}")
