"""``calibfit fit`` on the two real sessions of ``../shared/real_data`` (skipped when absent).

Both fits go through the command line on the CSV files as published, and are
compared with the second opinion stored beside each session. Neither is
truth; the tolerances below say how close two honest fits of the same data
must come and why.

- imucal_annotated: six faces (x_p, x_a, …) placed against a table, plus
  rotations. Labels but no reference: with gravity's magnitude only, six
  windows cannot determine the 9 unknowns, so the file as published is
  refused. Declared as exact faces (``# reference: faces``, written to a
  copy in a temporary folder), it fits with known orientation and is
  compared with imucal's Ferraris result. Both estimate the scale from the
  same face pairs, so the scales must agree to well within 1 %: the only
  systematic difference is imucal's ``grav = 9.81`` against calibfit's
  standard gravity (0.034 %). The faces are not exact, so the χ² warning
  must fire.
- mpu6050_tomisuarez2: an initial still period and ten hand-placed poses, no
  labels: automatic detection and unknown orientation, compared with the
  author's imu_tk-style fit. The author's scale file is in m/s² per count
  (its values, ≈ 6.0e-4, are 9.81/16384; in g per count they would mean
  1,660 counts per g, a tenth of the part's 16,384), so ``|S| · scale ≈ 1``.
  A different model (imu_tk's triangular misalignment, its own windows and
  optimiser) and ten poses: within 2 % is a fair demand; we see 0.3 %.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from calibfit.core import model
from calibfit.core.gravity import MG
from calibfit.io.coefficients import read_coefficients

pytestmark = pytest.mark.real_data

IMUCAL = Path("imucal_annotated")
MPU = Path("mpu6050_tomisuarez2")
#: A calibrated MEMS part at rest: |A| within a few mg of g on every window.
NORM_RESIDUAL_LIMIT_MG = 5.0


def _fit(cli, inp: Path, out: Path) -> tuple[dict, str]:
    status, stdout, stderr = cli("fit", inp, "-o", out)
    assert status == 0, stderr
    assert stdout.startswith("wrote ")
    read_coefficients(out)  # passes the strict reader
    return json.loads(out.read_text()), stderr


def test_imucal_session_without_reference_is_refused(cli, real_data_dir: Path,
                                                     tmp_path: Path) -> None:  # fmt: skip
    src = real_data_dir / IMUCAL / "annotated_session.csv"
    status, _, stderr = cli("fit", src, "-o", tmp_path / "c.json")
    assert status == 2
    assert "too few poses: 6 static windows" in stderr and str(src) in stderr
    assert not (tmp_path / "c.json").exists()


def test_imucal_session_as_exact_faces(cli, real_data_dir: Path, tmp_path: Path) -> None:
    src = real_data_dir / IMUCAL / "annotated_session.csv"
    inp = tmp_path / "annotated_session.csv"
    inp.write_text("# reference: faces\n" + src.read_text())
    doc, stderr = _fit(cli, inp, tmp_path / "c.json")
    fit = doc["fit"]
    assert doc["frame"] == "reference"
    assert fit["windows_used"] == 6
    # faces placed by hand are not exact: the χ² warning says so, on stderr and in the file
    assert "far above the noise" in stderr
    assert any("far above the noise" in w for w in fit["warnings"])
    norm = np.array([w["norm_residual_mg"] for w in fit["windows"]])
    assert np.sqrt(np.mean(norm**2)) == pytest.approx(fit["norm_residual_mg_rms"])
    assert fit["norm_residual_mg_rms"] < NORM_RESIDUAL_LIMIT_MG

    ref = json.loads((real_data_dir / IMUCAL / "imucal_reference_calibration.json").read_text())
    S = np.array([doc["coefficients"][n][0] for n in ("S_X", "S_Y", "S_Z")])
    assert np.all(S < 0)  # raw rises with specific force: the contract's negative S
    k_a = np.diag(np.asarray(ref["K_a"]))  # counts per m/s², positive
    assert np.all(np.abs(np.abs(S) / k_a - 1) < 0.01)
    # imucal's calibration mapped exactly into calibfit's coefficients
    K = -np.linalg.inv(np.asarray(ref["R_a"])) @ np.linalg.inv(np.asarray(ref["K_a"]))
    M_ref, S_ref = model.ms_from_k(K)
    assert np.all(np.abs(S / S_ref - 1) < 0.01)
    M = np.array([doc["coefficients"][n][0] for n in model.COEFF_NAMES[:6]])
    m_ref = model.pack(M_ref, S_ref, np.zeros(3))[:6]
    assert np.all(np.abs(M - m_ref) < np.radians(0.1))  # misalignment within 0.1°
    print(f"imucal session: norm residual {fit['norm_residual_mg_rms']:.2f} mg RMS, "
          f"|S|/K_a − 1 = {np.round(np.abs(S) / k_a - 1, 5)}")


def test_mpu6050_session_detected_unknown_orientation(cli, real_data_dir: Path,
                                                      tmp_path: Path) -> None:  # fmt: skip
    src = real_data_dir / MPU / "calibration_session.csv"
    doc, stderr = _fit(cli, src, tmp_path / "c.json")
    # residuals at the noise, but ten hand poses determine M_YX poorly (it comes out
    # −0.08 ± 0.1): that, and only that, is warned about
    lines = stderr.splitlines()
    assert len(lines) == 1 and "poorly conditioned design" in lines[0], stderr
    assert "M_YX is determined" in lines[0]
    fit = doc["fit"]
    assert doc["frame"] == "sensor-x-xy"
    for n in model.GAUGE_FIXED:
        assert doc["coefficients"][n] == [0.0, 0.0, 0.0, 0.0]
        assert doc["uncertainty"]["std"][n] == [0.0, 0.0, 0.0, 0.0]
    # the initial still period and the ten hand poses (the author found ten intervals)
    author = np.loadtxt(real_data_dir / MPU / "author_static_intervals.csv", delimiter=",")
    assert fit["windows_used"] >= author.shape[1]
    assert fit["norm_residual_mg_rms"] < NORM_RESIDUAL_LIMIT_MG
    params = np.loadtxt(real_data_dir / MPU / "author_fit_params_acc.csv")
    scale = params[3:6]  # m/s² per count (see the module docstring)
    S = np.array([doc["coefficients"][n][0] for n in ("S_X", "S_Y", "S_Z")])
    assert np.all(S < 0)
    assert np.all(np.abs(np.abs(S) * scale - 1) < 0.02)
    # |S| in counts per g lies near the part's nominal 16,384
    assert np.all(np.abs(np.abs(S) * 9.80665 / 16384 - 1) < 0.05)
    std_mg = np.array([doc["uncertainty"]["std"][n][0] for n in ("B_X", "B_Y", "B_Z")])
    std_mg = std_mg / np.abs(S) / MG
    print(f"MPU-6050 session: {fit['windows_used']} windows, norm residual "
          f"{fit['norm_residual_mg_rms']:.3f} mg RMS, |S|·scale − 1 = "
          f"{np.round(np.abs(S) * scale - 1, 5)}, bias std {np.round(std_mg, 2)} mg")
