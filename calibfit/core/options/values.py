"""Value checks of the option table: command-line text or a recipe's TOML value → a value.

Each raises :class:`OptionValueError` with a message that shows what was
given (``must be a finite number ≥ 0, got '-1'``). The command line wraps them
as argparse types (:mod:`calibfit.cli.commands._common`), recipes call them on
TOML values. Only :mod:`math` here: every verb's parser module imports this.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

__all__ = [
    "OptionValueError",
    "labels",
    "non_negative",
    "numbers",
    "positive",
    "whole_at_least",
]


class OptionValueError(ValueError):
    """A value an option refuses; the message says what was expected and what came."""


def _finite(value: str | float) -> float:
    if isinstance(value, str):
        try:
            x = float(value)
        except ValueError:
            raise OptionValueError(f"must be a number, got {value!r}") from None
    else:
        x = float(value)
    if not math.isfinite(x):
        raise OptionValueError(f"must be a finite number, got {value!r}")
    return x


def non_negative(value: str | float) -> float:
    """A finite number ≥ 0."""
    x = _finite(value)
    if x < 0:
        raise OptionValueError(f"must be a finite number ≥ 0, got {value!r}")
    return x


def positive(value: str | float) -> float:
    """A finite number > 0."""
    x = _finite(value)
    if x <= 0:
        raise OptionValueError(f"must be a positive number, got {value!r}")
    return x


def whole_at_least(low: int) -> Callable[[str | int], int]:
    """A whole number ≥ ``low``."""

    def parse(value: str | int) -> int:
        try:
            n = int(value)
        except ValueError:
            raise OptionValueError(f"must be a whole number, got {value!r}") from None
        if n < low:
            raise OptionValueError(f"must be a whole number ≥ {low}, got {value!r}")
        return n

    parse.__name__ = f"whole_at_least_{low}"
    return parse


def numbers(*, positive: bool = False) -> Callable[[str | Sequence[float]], tuple[float, ...]]:
    """Finite numbers (all > 0 if ``positive``): comma-separated text, or an array."""
    what = "positive numbers" if positive else "numbers"

    def parse(value: str | Sequence[float]) -> tuple[float, ...]:
        shape = "comma-separated " if isinstance(value, str) else "an array of finite "
        try:
            items = value.split(",") if isinstance(value, str) else value
            out = tuple(float(x) for x in items if not isinstance(x, str) or x.strip())
        except ValueError:
            raise OptionValueError(f"must be {shape}{what}, got {value!r}") from None
        if not out or not all(math.isfinite(x) and (x > 0 or not positive) for x in out):
            raise OptionValueError(f"must be {shape}{what}, got {value!r}")
        return out

    return parse


def labels(value: str | Sequence[int]) -> tuple[int, ...]:
    """Pose labels ≥ 0: comma-separated text, or an array of integers."""
    try:
        items = value.split(",") if isinstance(value, str) else value
        out = tuple(int(x) for x in items if not isinstance(x, str) or x.strip())
    except ValueError:
        raise OptionValueError(f"must be comma-separated integers, got {value!r}") from None
    if not out or any(x < 0 for x in out):
        raise OptionValueError(f"must be labels ≥ 0, got {value!r}")
    return out
