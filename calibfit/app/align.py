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
from calibfit.fit.align import (
    Alignment,
    JointFit,
    aligned_values,
    fit_alignment,
    refine_joint,
    unit_directions,
)
from calibfit.io.coefficients import read_coefficients
from calibfit.io.readers import file_sha256, read_recordings
from calibfit.windows.calibrated import window_vectors

__all__ = ["align_to_accelerometer"]


def _raw_window(rec: Recording, start: int, stop: int
                ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    v = rec.raw[start:stop]
    return v.mean(axis=0), np.cov(v, rowvar=False) / len(v)


def _window_data(mags: dict[str, Recording], rows: Sequence[dict[str, Any]]
                 ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Raw means and their covariances of the magnetometer over the fit's windows."""
    got = [_raw_window(mags[r["recording"]], r["start"], r["stop"]) for r in rows]
    return np.array([g[0] for g in got]), np.array([g[1] for g in got])


def _accel_directions(accel: Calibration, accels: dict[str, Recording],
                      rows: Sequence[dict[str, Any]]
                      ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    got = [window_vectors(accel, accels[r["recording"]], r["start"], r["stop"]) for r in rows]
    return unit_directions(np.array([g[0] for g in got]), np.array([g[1] for g in got]))


def _mag_directions(mag: Calibration, means: NDArray[np.float64], covs: NDArray[np.float64]
                    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    M, S, _ = model.unpack(mag.terms[:, 0])
    K = model.k_from_ms(M, S)
    vec = model.forward(means, mag.terms, None, mag.b_d)
    return unit_directions(vec, np.einsum("ij,wjk,lk->wil", K, covs, K))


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


def _with_values(cal: Calibration, values: NDArray[np.float64]) -> Calibration:
    terms = np.zeros_like(cal.terms)
    terms[:, 0] = values
    return replace(cal, terms=terms)


def _aligned(mag: Calibration, accel: Calibration, data: tuple[dict, dict, list]
             ) -> tuple[JointFit, NDArray[np.float64], Alignment]:
    """The joint fit, its covariance with the accelerometer's carried in, and the first rotation."""
    mags, accels, rows = data
    means, covs = _window_data(mags, rows)
    field = float(mags[rows[0]["recording"]].g_local)
    a0 = accel.terms[:, 0].copy()
    a_hat, a_cov = _accel_directions(accel, accels, rows)
    m_hat, m_cov = _mag_directions(mag, means, covs)
    al = fit_alignment(a_hat, a_cov, m_hat, m_cov,
                       where=lambda msg: IdentifiabilityError(msg, field="accel"))
    joint = refine_joint(aligned_values(mag.terms[:, 0], al.rotvec), al.cos_angle, means, covs,
                         mag.b_d, field, a_hat, a_cov)

    def solve(a_vals: NDArray[np.float64]) -> NDArray[np.float64]:
        """The joint fit again with the accelerometer's coefficients ``a_vals``."""
        ah, ac = _accel_directions(_with_values(accel, a_vals), accels, rows)
        return refine_joint(joint.values, joint.cos_angle, means, covs, mag.b_d, field, ah,
                            ac).values

    J_a = _jacobian(solve, a0, accel.std[:, 0])
    return joint, joint.cov[:12, :12] + J_a @ _c0_cov(accel) @ J_a.T, al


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
    joint, cov, al = _aligned(cal, accel, (mags, accels, rows))
    values = joint.values
    n = len(model.COEFF_NAMES)
    terms = np.zeros((n, model.N_TERMS))
    terms[:, 0] = values
    std = np.zeros_like(terms)
    std[:, 0] = np.sqrt(np.maximum(np.diag(cov), 0.0))
    full = np.zeros((n * model.N_TERMS, n * model.N_TERMS))
    idx = np.arange(n) * model.N_TERMS
    full[np.ix_(idx, idx)] = cov
    dip_std = float(np.degrees(np.sqrt(joint.cov[12, 12])
                               / np.sqrt(max(1 - joint.cos_angle**2, 1e-300))))
    alignment = {
        "method": "joint magnitude and dip (Gauss-Newton), from the magnitude fit rotated by "
                  "the dip constraint",
        "accelerometer": {"path": Path(accel_path).name, "sha256": file_sha256(accel_path),
                          "sensor_id": accel.sensor_id, "frame": accel.frame,
                          "terms": accel.terms.tolist(), "B_D": accel.b_d.tolist()},
        "rotation_deg": float(np.degrees(np.linalg.norm(al.rotvec))),
        "rotvec_rad": al.rotvec.tolist(),
        "dip_deg": joint.dip_deg, "dip_std_deg": dip_std,
        "n_windows": len(rows),
        "chi2": joint.chi2, "dof": 2 * len(rows) - 13,
        "norm_residual_ut_rms": float(np.sqrt(np.mean(joint.norm_residual**2))),
        "dip_residual_deg_rms": float(np.sqrt(np.mean(joint.dip_residual_deg**2))),
        "expected_dip_residual_deg_rms": float(np.sqrt(np.mean(al.expected_deg**2))),
    }
    return replace(cal, frame="accelerometer", terms=terms, std=std, covariance=full,
                   fit={**cal.fit, "alignment": alignment})
