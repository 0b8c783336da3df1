"""A magnetometer fit referred to an accelerometer calibration's frame (``--accel``).

After the field-magnitude fit (frame ``sensor-x-xy``), every static window
the fit used is read again from the same recording twice: the magnetometer's
samples (``mag``) and the accelerometer's (``raw``), over the same sample
range. The accelerometer calibration (``--accel ACCEL.json``) turns the
latter into gravity's direction; :func:`calibfit.fit.align.fit_alignment`
finds the rotation and the dip; the result is the calibration in frame
``accelerometer`` with its covariance carried through (see
:mod:`calibfit.fit.align`). The accelerometer's coefficients are recorded in
``fit.alignment``, so ``validate`` can check the dip on held-out data.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from calibfit.core import model
from calibfit.core.calibration import Calibration
from calibfit.core.errors import CalibfitError, IdentifiabilityError
from calibfit.core.recording import Recording
from calibfit.fit.align import Alignment, aligned_values, fit_alignment, unit_directions
from calibfit.io.coefficients import read_coefficients
from calibfit.io.readers import file_sha256, read_recordings
from calibfit.windows.calibrated import window_vectors

__all__ = ["align_to_accelerometer"]


def _directions(mag: Calibration, accel: Calibration, mags: dict[str, Recording],
                accels: dict[str, Recording], rows: Sequence[dict[str, Any]]
                ) -> tuple[NDArray[np.float64], ...]:
    a, ac, m, mc = [], [], [], []
    for row in rows:
        name = row["recording"]
        va, ca = window_vectors(accel, accels[name], row["start"], row["stop"])
        vm, cm = window_vectors(mag, mags[name], row["start"], row["stop"])
        a.append(va)
        ac.append(ca)
        m.append(vm)
        mc.append(cm)
    a_hat, a_cov = unit_directions(np.array(a), np.array(ac))
    m_hat, m_cov = unit_directions(np.array(m), np.array(mc))
    return a_hat, a_cov, m_hat, m_cov


def _rows(cal: Calibration) -> list[dict[str, Any]]:
    rows = list(cal.fit.get("windows", []))
    if cal.is_thermal or not rows:
        raise CalibfitError(
            "a magnetometer fit with thermal terms cannot be aligned to an accelerometer in "
            "this release: fit it at one temperature, or without --accel (frame sensor-x-xy)",
            field="accel")
    return rows


def _jacobian(f: Any, x0: NDArray[np.float64], std: NDArray[np.float64]) -> NDArray[np.float64]:
    """Central differences of ``f`` at ``x0`` over the coefficients with ``std > 0``."""
    base = f(x0)
    J = np.zeros((base.size, x0.size))
    for k in np.flatnonzero(std > 0):
        h = 1e-2 * std[k]
        up, dn = x0.copy(), x0.copy()
        up[k] += h
        dn[k] -= h
        J[:, k] = (f(up) - f(dn)) / (2 * h)
    return J


def _c0_cov(cal: Calibration) -> NDArray[np.float64]:
    idx = np.arange(len(model.COEFF_NAMES)) * model.N_TERMS
    if cal.covariance is not None:
        return cal.covariance[np.ix_(idx, idx)]
    return np.diag(cal.std[:, 0] ** 2)


def _aligned(mag: Calibration, accel: Calibration, data: tuple[dict, dict, list]
             ) -> tuple[NDArray[np.float64], NDArray[np.float64], Alignment]:
    """Aligned values, their covariance, and the alignment itself."""
    mags, accels, rows = data

    def solve(m_vals: NDArray[np.float64], a_vals: NDArray[np.float64]) -> Alignment:
        m_terms = np.zeros_like(mag.terms)
        m_terms[:, 0] = m_vals
        a_terms = np.zeros_like(accel.terms)
        a_terms[:, 0] = a_vals
        m_cal = replace(mag, terms=m_terms)
        a_cal = replace(accel, terms=a_terms)
        return fit_alignment(*_directions(m_cal, a_cal, mags, accels, rows), where=lambda msg:
                             IdentifiabilityError(msg, field="accel"))

    m0, a0 = mag.terms[:, 0].copy(), accel.values_at(None).copy()
    if accel.is_thermal:  # the windows' own temperatures: constant mag fit, near one T
        a0 = accel.terms[:, 0].copy()
    al = solve(m0, a0)
    values = aligned_values(m0, al.rotvec)
    J_m = _jacobian(lambda x: aligned_values(x, solve(x, a0).rotvec), m0, mag.std[:, 0])
    J_a = _jacobian(lambda x: aligned_values(m0, solve(m0, x).rotvec), a0, accel.std[:, 0])
    J_r = _jacobian(lambda r: aligned_values(m0, r), al.rotvec, np.full(3, 1e-4))
    cov = (J_m @ _c0_cov(mag) @ J_m.T + J_a @ _c0_cov(accel) @ J_a.T
           + J_r @ al.cov[:3, :3] @ J_r.T)
    return values, cov, al


def align_to_accelerometer(cal: Calibration, inputs: Sequence[str | os.PathLike[str]],
                           accel_path: str | os.PathLike[str]) -> Calibration:
    """``cal`` (a magnetometer, frame ``sensor-x-xy``) in the frame of ``accel_path``.

    Parameters
    ----------
    cal : Calibration
        The field-magnitude fit of the recordings in ``inputs``.
    inputs : sequence of path
        The recording files it was fitted from (each recording holds ``raw`` too).
    accel_path : path
        The accelerometer coefficient file.

    Returns
    -------
    Calibration
        Frame ``accelerometer``; ``fit.alignment`` holds the rotation, the dip
        and the accelerometer calibration used.

    Raises
    ------
    CalibfitError
        Not an accelerometer file, another unit, a thermal magnetometer fit,
        or windows that cannot fix the rotation.
    """
    accel = read_coefficients(accel_path)
    if accel.sensor_type != "accelerometer":
        raise CalibfitError(f"is a {accel.sensor_type} calibration; --accel takes an "
                            "accelerometer's", file=accel_path, field="sensor_type")
    if accel.sensor_id != cal.sensor_id:
        raise CalibfitError(f"is for sensor {accel.sensor_id!r}, the magnetometer recordings "
                            f"are {cal.sensor_id!r}", file=accel_path, field="sensor_id")
    rows = _rows(cal)
    mags = {r.name: r for r in read_recordings(inputs, sensor="magnetometer")}
    accels = {r.name: r for r in read_recordings(inputs, sensor="accelerometer")}
    values, cov, al = _aligned(cal, accel, (mags, accels, rows))
    n = len(model.COEFF_NAMES)
    terms = np.zeros((n, model.N_TERMS))
    terms[:, 0] = values
    std = np.zeros_like(terms)
    std[:, 0] = np.sqrt(np.maximum(np.diag(cov), 0.0))
    full = np.zeros((n * model.N_TERMS, n * model.N_TERMS))
    idx = np.arange(n) * model.N_TERMS
    full[np.ix_(idx, idx)] = cov
    dip_std = float(np.degrees(np.sqrt(al.cov[3, 3]) / np.sqrt(max(1 - al.cos_angle**2, 1e-300))))
    alignment = {
        "accelerometer": {"path": Path(accel_path).name, "sha256": file_sha256(accel_path),
                          "sensor_id": accel.sensor_id, "frame": accel.frame,
                          "terms": accel.terms.tolist(), "B_D": accel.b_d.tolist()},
        "rotation_deg": float(np.degrees(np.linalg.norm(al.rotvec))),
        "rotvec_rad": al.rotvec.tolist(),
        "dip_deg": al.dip_deg, "dip_std_deg": dip_std,
        "n_windows": len(rows),
        "dip_residual_deg_rms": float(np.sqrt(np.mean(al.residual_deg**2))),
        "expected_dip_residual_deg_rms": float(np.sqrt(np.mean(al.expected_deg**2))),
    }
    return replace(cal, frame="accelerometer", terms=terms, std=std, covariance=full,
                   fit={**cal.fit, "alignment": alignment})
