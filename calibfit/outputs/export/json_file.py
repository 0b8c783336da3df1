"""JSON: the contract coefficient file itself (a copy, normalised by the writer)."""

from __future__ import annotations

import os

from calibfit.core.calibration import Calibration
from calibfit.io.coefficients import read_coefficients, write_coefficients
from calibfit.outputs.export._common import ExportOptions

NAME = "json"
SUFFIX = ".json"
SUMMARY = "the contract coefficient file (calibfit.coefficients, format_version 1)"
OPTIONS: frozenset[str] = frozenset()
LOSSY = False
DRIVER_UNITS = False


def write(cal: Calibration, path: str | os.PathLike[str], opts: ExportOptions) -> list[str]:
    """Write ``cal`` with :func:`calibfit.io.coefficients.write_coefficients` (atomic)."""
    write_coefficients(cal, path)
    return []


def read(path: str | os.PathLike[str]) -> Calibration:
    """Read it back."""
    return read_coefficients(path)
