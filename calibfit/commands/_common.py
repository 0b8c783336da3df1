"""Helpers shared by the verbs: output checks and input reading."""

from __future__ import annotations

import argparse
from pathlib import Path

from calibfit.errors import CalibfitError

__all__ = ["add_output", "check_output_path"]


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
