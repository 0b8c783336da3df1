"""Helpers shared by the verbs: the output option and argument types.

The argument types are the option table's value checks
(:mod:`calibfit.core.options.values`) as argparse ``type`` functions, so a
value is refused with the same words wherever it is given. This module is
light (``calibfit --help`` imports it with every verb).
"""

from __future__ import annotations

import argparse
from collections.abc import Callable
from typing import TypeVar

from calibfit.core.options.values import (
    OptionValueError,
    non_negative,
    numbers,
    positive,
    whole_at_least,
)

__all__ = [
    "add_output",
    "argparse_type",
    "float_list",
    "int_at_least",
    "non_negative_float",
    "positive_float",
]

T = TypeVar("T")


def add_output(parser: argparse.ArgumentParser, help_: str) -> None:
    """Add the required ``-o/--output`` option."""
    parser.add_argument("-o", "--output", required=True, metavar="FILE", help=help_)


def argparse_type(parse: Callable[[str], T]) -> Callable[[str], T]:
    """An argparse ``type`` from a value check (its message becomes argparse's).

    The builtins :class:`int` and :class:`float` are returned as they are, so
    argparse keeps its own ``invalid int value: 'x'``.
    """
    if parse in (int, float):
        return parse

    def convert(text: str) -> T:
        try:
            return parse(text)
        except OptionValueError as exc:
            raise argparse.ArgumentTypeError(str(exc)) from None

    convert.__name__ = getattr(parse, "__name__", "value")
    return convert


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
