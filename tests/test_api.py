"""The public surface: every name in calibfit.__all__ resolves, lazily."""

from __future__ import annotations

import subprocess
import sys

import calibfit


def test_every_public_name_resolves() -> None:
    for name in calibfit.__all__:
        assert getattr(calibfit, name) is not None, name


def test_import_and_help_do_not_load_heavy_libraries() -> None:
    """``import calibfit`` and ``calibfit --help`` stay light (style rule 7)."""
    code = (
        "import sys, calibfit, calibfit.cli\n"
        "calibfit.cli.build_parser(['--help'])\n"
        "heavy = [m for m in ('numpy', 'scipy', 'matplotlib', 'casadi', 'emcee', 'h5py', 'dask')"
        " if m in sys.modules]\n"
        "print(','.join(heavy))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "", f"heavy imports at start-up: {out.stdout.strip()}"
