"""Helpers shared by the verbs: the output option and argument types.

The argument types are the option table's converters
(:mod:`calibfit.core.options.table`) as argparse ``type`` functions, so a
value is refused with the same words wherever it is given.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable

from calibfit.cli.options import argparse_type
from calibfit.core.options.table import non_negative, numbers, positive, whole_at_least
from calibfit.io.paths import check_output_path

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


#: argparse type: a finite number ≥ 0.
non_negative_float: Callable[[str], float] = argparse_type(non_negative)
#: argparse type: a finite number > 0.
positive_float: Callable[[str], float] = argparse_type(positive)


def int_at_least(low: int) -> Callable[[str], int]:
    """argparse type factory: a whole number ≥ ``low``."""
    return argparse_type(whole_at_least(low))


def float_list(*, positive: bool = False) -> Callable[[str], tuple[float, ...]]:
    """argparse type factory: comma-separated finite numbers (all > 0 if ``positive``)."""
    return argparse_type(numbers(positive=positive))
