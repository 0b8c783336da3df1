"""Helpers shared by the verbs: output checks and input reading."""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable
from pathlib import Path

from calibfit.core.errors import CalibfitError

__all__ = [
    "add_output",
    "check_output_path",
    "float_list",
    "int_at_least",
    "non_negative_float",
    "positive_float",
]


def add_output(parser: argparse.ArgumentParser, help_: str) -> None:
    """Add the required ``-o/--output`` option."""
    parser.add_argument("-o", "--output", required=True, metavar="FILE", help=help_)


def check_output_path(path: str, inputs: list[str] | tuple[str, ...] = ()) -> Path:
    """Refuse an output whose folder is missing or that would overwrite an input.

    Parameters
    ----------
    path
        The output path.
    inputs
        The input paths of the verb.

    Returns
    -------
    Path

    Raises
    ------
    CalibfitError
    """
    out = Path(path)
    folder = out.parent if str(out.parent) else Path(".")
    if not folder.is_dir():
        raise CalibfitError(f"output folder {folder} does not exist", file=out)
    if out.is_dir():
        raise CalibfitError("output is a folder; give a file name", file=out)
    for inp in inputs:
        p = Path(inp)
        if p.exists() and out.exists() and p.resolve() == out.resolve():
            raise CalibfitError("output would overwrite an input file", file=out)
    return out


# --------------------------------------------------------------- argument types
def _number(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a number, got {text!r}") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"must be a finite number, got {text!r}")
    return value


def non_negative_float(text: str) -> float:
    """argparse type: a finite number ≥ 0."""
    value = _number(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be a finite number ≥ 0, got {text!r}")
    return value


def positive_float(text: str) -> float:
    """argparse type: a finite number > 0."""
    value = _number(text)
    if value <= 0:
        raise argparse.ArgumentTypeError(f"must be a positive number, got {text!r}")
    return value


def int_at_least(low: int) -> Callable[[str], int]:
    """argparse type factory: a whole number ≥ ``low``."""

    def parse(text: str) -> int:
        try:
            n = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be a whole number, got {text!r}") from None
        if n < low:
            raise argparse.ArgumentTypeError(f"must be a whole number ≥ {low}, got {text!r}")
        return n

    return parse


def float_list(*, positive: bool = False) -> Callable[[str], tuple[float, ...]]:
    """argparse type factory: comma-separated finite numbers (all > 0 if ``positive``)."""
    what = "positive numbers" if positive else "numbers"

    def parse(text: str) -> tuple[float, ...]:
        try:
            out = tuple(float(x) for x in text.split(",") if x.strip())
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"must be comma-separated {what}, got {text!r}") from None
        if not out or not all(math.isfinite(x) and (x > 0 or not positive) for x in out):
            raise argparse.ArgumentTypeError(f"must be comma-separated {what}, got {text!r}")
        return out

    return parse
