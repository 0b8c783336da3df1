"""Shared fixtures and builders of the test suite.

Fixtures: ``real_data_dir`` (the shared real recordings, skipped when
absent), ``run_cli`` (the command line in a subprocess), ``cli`` (the command
line in-process, much faster), ``good_files`` (a valid recording file and a
matching coefficient file).

Plain builders (import them with ``from conftest import ...``; pytest puts
``tests/`` on ``sys.path``): :func:`six_face_recording`,
:func:`good_calibration`, :func:`write_recording_file`,
:func:`snapshot_file`, :func:`assert_unchanged` and
:func:`result_or_calibfit_error` (the fuzz tests' oracle: a result or a
CalibfitError, never another exception; reuse it to fuzz the fitters).
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import os
import subprocess
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
from hypothesis import settings

from calibfit.core import model
from calibfit.core.calibration import Calibration
from calibfit.core.recording import Recording

# Hypothesis: the suite is deterministic by default (same examples on every run
# and machine), so a CI run never fails by chance; HYPOTHESIS_PROFILE=explore
# draws fresh random examples, ten times as many, to hunt for new failures.
settings.register_profile("deterministic", derandomize=True, database=None, print_blob=True)
settings.register_profile("explore", derandomize=False, print_blob=True,
                          max_examples=10 * settings.default.max_examples)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "deterministic"))

REPO_ROOT = Path(__file__).resolve().parents[1]
#: Nominal specific force of the six faces, in g (label p is row p).
SIX_FACES = np.array(
    [[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], dtype=float
)


@pytest.fixture
def real_data_dir() -> Path:
    """``../shared/real_data`` beside the project; skips the test when absent."""
    path = REPO_ROOT.parent / "shared" / "real_data"
    if not path.is_dir():
        pytest.skip(f"real data folder {path} is absent")
    return path


@pytest.fixture
def run_cli() -> Callable[..., tuple[int, str, str]]:
    """Run ``python -m calibfit.cli ARGS...`` in a subprocess; return (status, out, err)."""

    def run(*args: str | os.PathLike[str], cwd: str | os.PathLike[str] | None = None,
            timeout: float = 120.0) -> tuple[int, str, str]:
        proc = subprocess.run(
            [sys.executable, "-m", "calibfit.cli", *map(str, args)],
            capture_output=True, text=True, cwd=cwd, timeout=timeout, check=False,
        )
        return proc.returncode, proc.stdout, proc.stderr

    return run


@pytest.fixture
def cli() -> Callable[..., tuple[int, str, str]]:
    """Run :func:`calibfit.cli.main` in-process; return (status, stdout, stderr).

    An exception escaping ``main`` (a traceback at the console) fails the test.
    """
    from calibfit.cli import main

    def run(*args: str | os.PathLike[str]) -> tuple[int, str, str]:
        out, err = io.StringIO(), io.StringIO()
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            try:
                status = main([str(a) for a in args])
            except SystemExit as exc:  # argparse usage errors
                status = int(exc.code or 0)
        return status, out.getvalue(), err.getvalue()

    return run


def good_calibration(
    sensor_id: str = "unit-1", raw_units: str = "counts", b_d: float = 0.0
) -> Calibration:
    """A plausible calibration of a sensor of −2048 counts per g (``S < 0``)."""
    terms = model.identity_terms(scale=-2048 / 9.80665, bias=[12.0, -7.0, 30.0])
    terms[0:6, 0] = [1e-3, -2e-3, 0.5e-3, 1.5e-3, -1e-3, 2e-3]
    terms[9, 1] = 0.05  # bias tempco, counts/°C
    return Calibration(
        sensor_id=sensor_id, raw_units=raw_units, frame="reference", b_d=np.full(3, b_d),
        terms=terms, std=np.full((12, 4), 1e-6), uncertainty_method="laplace",
        valid_temperature_c=(-10.0, 60.0), fit={"n_poses": 6}, provenance={"seed": 0},
    )


def six_face_recording(
    name: str = "tumble",
    *,
    n_per_pose: int = 40,
    rate: float = 100.0,
    seed: int = 0,
    noise_counts: float = 2.0,
    cal: Calibration | None = None,
    temperature_c: float = 25.0,
    with_reference: bool = True,
    source: str = "",
) -> Recording:
    """Six static faces separated by short moving stretches, raw from ``cal``'s inverse model."""
    rng = np.random.default_rng(seed)
    cal = cal or good_calibration()
    g = 9.80665
    labels = []
    for p in range(6):
        labels += [p] * n_per_pose + [-1] * 5
    pose = np.array(labels)
    accel = np.where(pose[:, None] >= 0, g * SIX_FACES[np.maximum(pose, 0)], 0.3 * g)
    raw = model.inverse(accel, cal.terms, temperature_c, cal.b_d)
    raw = np.round(raw + rng.normal(0.0, noise_counts, raw.shape))
    n = pose.size
    return Recording(
        name=name, sensor_id=cal.sensor_id, sample_rate_hz=rate, raw_units=cal.raw_units,
        time=np.arange(n) / rate, raw=raw, temperature=np.full(n, temperature_c), pose=pose,
        reference=SIX_FACES if with_reference else None, b_d=cal.b_d, g_local=g, source=source,
    )


def write_recording_file(path: Path, recordings: Sequence[Recording]) -> Path:
    """Write recordings with :func:`calibfit.io.hdf5.write_hdf5`; return ``path``."""
    from calibfit.io.hdf5 import write_hdf5

    write_hdf5(path, recordings)
    return path


def result_or_calibfit_error(fn: Callable[..., object], *args: object, **kwargs: object) -> object:
    """Call ``fn``; return its result or the :class:`CalibfitError` it raised.

    Any other exception (a crash on bad input) propagates and fails the test,
    with a note saying which call it was.
    """
    from calibfit.core.errors import CalibfitError

    try:
        return fn(*args, **kwargs)
    except CalibfitError as exc:
        msg = str(exc)
        assert msg and "\n" not in msg, f"error message must be one line: {msg!r}"
        return exc
    except Exception as exc:
        exc.add_note(f"raised by {getattr(fn, '__name__', fn)} on fuzzed input; "
                     "bad input must raise a CalibfitError")
        raise


@dataclass(frozen=True)
class Snapshot:
    """Bytes hash and mtime of a file, to prove it was left alone."""

    sha256: str
    mtime_ns: int
    size: int


def snapshot_file(path: Path) -> Snapshot:
    """Content hash, mtime and size of ``path``."""
    st = path.stat()
    return Snapshot(hashlib.sha256(path.read_bytes()).hexdigest(), st.st_mtime_ns, st.st_size)


def assert_unchanged(path: Path, before: Snapshot) -> None:
    """Fail unless ``path`` has the bytes and mtime of ``before``."""
    assert path.exists(), f"{path} disappeared"
    after = snapshot_file(path)
    assert after == before, f"{path} was modified ({before} -> {after})"


@pytest.fixture
def good_files(tmp_path: Path) -> tuple[Path, Path]:
    """A valid recording file and a matching coefficient file: (coeffs.json, good.h5)."""
    from calibfit.io.coefficients import write_coefficients

    coeffs = tmp_path / "good.json"
    write_coefficients(good_calibration(), coeffs)
    rec = write_recording_file(tmp_path / "good.h5", [six_face_recording()])
    return coeffs, rec
