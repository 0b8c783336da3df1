"""Checks of output paths, made before any work (by the verbs and by recipe steps)."""

from __future__ import annotations

from pathlib import Path

from calibfit.core.errors import CalibfitError

__all__ = ["check_output_path"]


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
