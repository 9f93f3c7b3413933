"""Validation helpers shared by every typed configuration (frozen dataclasses).

Each check raises :class:`ValueError` whose message names the field and the allowed range.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any


def _is_number(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool)


def check_float(
    name: str,
    value: Any,
    *,
    low: float | None = None,
    high: float | None = None,
    low_open: bool = False,
    high_open: bool = False,
    optional: bool = False,
) -> None:
    """A finite real number in the given interval (or None when ``optional``)."""
    if value is None and optional:
        return
    lo = "-inf" if low is None else f"{low:g}"
    hi = "inf" if high is None else f"{high:g}"
    interval = f"{'(' if low_open or low is None else '['}{lo}, {hi}{')' if high_open or high is None else ']'}"
    allowed = f"a finite number in {interval}" + (" or None" if optional else "")
    if not _is_number(value) or not math.isfinite(float(value)):
        raise ValueError(f"{name} must be {allowed}, got {value!r}")
    v = float(value)
    if low is not None and (v < low or (low_open and v == low)):
        raise ValueError(f"{name} must be {allowed}, got {value!r}")
    if high is not None and (v > high or (high_open and v == high)):
        raise ValueError(f"{name} must be {allowed}, got {value!r}")


def check_int(name: str, value: Any, *, low: int | None = None, high: int | None = None) -> None:
    """An integer in [low, high]."""
    lo = "-inf" if low is None else str(low)
    hi = "inf" if high is None else str(high)
    if not isinstance(value, int) or isinstance(value, bool):
        raise ValueError(f"{name} must be an integer in [{lo}, {hi}], got {value!r}")
    if (low is not None and value < low) or (high is not None and value > high):
        raise ValueError(f"{name} must be an integer in [{lo}, {hi}], got {value!r}")


def replace_checked(config: Any, overrides: dict[str, Any], prefix: str = "") -> Any:
    """``dataclasses.replace`` that names unknown fields in its error."""
    names = {f.name for f in dataclasses.fields(config)}
    unknown = sorted(set(overrides) - names)
    if unknown:
        raise ValueError(
            f"unknown {prefix or type(config).__name__} field(s) {unknown}; allowed: {sorted(names)}"
        )
    return dataclasses.replace(config, **overrides)
