"""Command-line arguments generated from the option table, and option objects from them.

Each option field declares its flag, converter and help text once
(:mod:`calibfit.core.options.table`); :func:`add_options` turns the fields of
an option class into ``argparse`` arguments and :func:`options_from_args`
turns the parsed arguments back into the option object. An option not given
on the command line keeps its field's default (argparse's own default is
None, so "not given" is never confused with a value).
"""

from __future__ import annotations

import argparse
from collections.abc import Iterator, Mapping, Sequence
from typing import TypeVar

from calibfit.cli.commands._common import argparse_type
from calibfit.core.options.table import Leaf, Switch, build, leaves

__all__ = ["add_options", "dest", "options_from_args", "values_from_args"]

T = TypeVar("T")
#: What ``add_argument`` accepts as a target: a parser or an argument group.
Target = argparse.ArgumentParser | argparse._ArgumentGroup


def dest(flag: str) -> str:
    """The namespace attribute of ``flag``, by argparse's rule (``--min-duration``)."""
    return flag.lstrip("-").replace("-", "_")


def _flagged(cls: type, under: str, first: Sequence[str], exclude: Sequence[str]) -> Iterator[Leaf]:
    chosen = [leaf for leaf in leaves(cls) if leaf.opt.flag is not None
              and leaf.path.startswith(under) and not any(map(leaf.path.startswith, exclude))]
    rank = {path: i for i, path in enumerate(first)}
    yield from sorted(chosen, key=lambda leaf: rank.get(leaf.path, len(rank)))


def add_options(target: Target, cls: type, *, under: str = "", first: Sequence[str] = (),
                exclude: Sequence[str] = ()) -> None:
    """Add the command-line arguments of the option fields of ``cls``.

    Parameters
    ----------
    target : argparse.ArgumentParser or argument group
    cls : type
        An option class of :mod:`calibfit.core.options`.
    under : str
        Only the fields whose path starts with this (``"thermal."``).
    first : sequence of str
        Field paths added first, in this order; the others follow in field order.
    exclude : sequence of str
        Leave out the fields whose path starts with one of these.
    """
    for leaf in _flagged(cls, under, first, exclude):
        _add(target, leaf)


def _add(target: Target, leaf: Leaf) -> None:
    opt, conv = leaf.opt, leaf.opt.conv
    assert conv is not None and opt.flag is not None  # a flag has a converter (tested)
    text = opt.help.format(default=leaf.default)
    if isinstance(conv, Switch):
        target.add_argument(opt.flag, action="store_true", help=text)
        return
    kw: dict[str, object] = {"default": None, "help": text}
    if opt.metavar is not None:
        kw["metavar"] = opt.metavar
    if conv.parse is not None:
        kw["type"] = argparse_type(conv.parse)
    elif conv.choices is not None:
        kw["choices"] = conv.choices
    if conv.nargs is not None:
        kw["nargs"] = conv.nargs
    if getattr(conv, "const", None) is not None:  # the flag alone means that choice
        kw["nargs"] = "?"
        kw["const"] = conv.const
    target.add_argument(opt.flag, **kw)
    if opt.off_flag is not None:
        target.add_argument(opt.off_flag, action="store_true", help=opt.off_help)


def values_from_args(cls: type, args: argparse.Namespace) -> dict[str, object]:
    """The option values given on the command line, by field path.

    Fields whose flag is not in ``args`` (a verb without it) and flags not
    given are left out; an ``off_flag`` given sets its field to None.
    """
    out: dict[str, object] = {}
    for leaf in leaves(cls):
        opt, conv = leaf.opt, leaf.opt.conv
        if opt.flag is None or conv is None or not hasattr(args, dest(opt.flag)):
            continue
        value = getattr(args, dest(opt.flag))
        if opt.off_flag is not None and getattr(args, dest(opt.off_flag), False):
            out[leaf.path] = None
        elif isinstance(conv, Switch):
            if value:
                out[leaf.path] = conv.on
        elif value is not None:
            out[leaf.path] = conv.from_cli(value)
    return out


def options_from_args(cls: type[T], args: argparse.Namespace,
                      defaults: Mapping[str, object] | None = None) -> T:
    """The option object of ``cls`` that ``args`` ask for.

    Parameters
    ----------
    cls : type
    args : argparse.Namespace
        Parsed by a parser given :func:`add_options` for ``cls``.
    defaults : mapping, optional
        Field path → value used when the command line does not give it
        (a verb's own default, such as the samples file beside ``-o``).

    Returns
    -------
    cls

    Raises
    ------
    CalibfitError
        A value the option class refuses (its ``__post_init__``).
    """
    return build(cls, {**(defaults or {}), **values_from_args(cls, args)})
