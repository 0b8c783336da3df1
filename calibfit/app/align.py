"""A magnetometer fit referred to an accelerometer calibration's frame (``--accel``).

After the field-magnitude fit (frame ``sensor-x-xy``), every static window
the fit used is read again from the same recording twice: the magnetometer's
samples (``mag``) and the accelerometer's (``raw``), over the same sample
range. The accelerometer calibration (``--accel ACCEL.json``) turns the
latter into gravity's direction; :func:`calibfit.fit.align.fit_alignment`
finds the rotation and the dip, and :func:`calibfit.fit.align.refine_joint`
fits the magnetometer's terms (constant or thermal) and the dip jointly from
magnitude and dip; the accelerometer calibration's covariance is carried in
by a numerical Jacobian. The result is the calibration in frame
``accelerometer`` (Laplace uncertainty). The accelerometer's coefficients are
recorded in ``fit.alignment``, so ``validate`` can check the dip on held-out
data. The recordings are read whole (not streamed).
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from calibfit.core import model
from calibfit.core.calibration import Calibration
from calibfit.core.errors import CalibfitError, IdentifiabilityError
from calibfit.core.options import FitOptions
from calibfit.core.recording import Recording
from calibfit.fit.align import (
    Alignment,
    JointData,
    JointFit,
    aligned_terms,
    fit_alignment,
    joint_residuals,
    refine_joint,
    unit_directions,
)
from calibfit.io.coefficients import read_coefficients
from calibfit.io.readers import file_sha256, read_recordings

__all__ = ["align_to_accelerometer", "aligned_if_asked", "sensor_fit_options"]

_N = len(model.COEFF_NAMES)


def _window_data(mags: dict[str, Recording], rows: Sequence[dict[str, Any]]
                 ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64] | None]:
    """Raw means, their covariances and the temperatures of the magnetometer's windows."""
    means, covs, temps = [], [], []
    for r in rows:
        rec = mags[r["recording"]]
        v = rec.raw[r["start"]:r["stop"]]
        means.append(v.mean(axis=0))
        covs.append(np.cov(v, rowvar=False) / len(v))
        temps.append(np.nan if rec.temperature is None
                     else float(np.mean(rec.temperature[r["start"]:r["stop"]])))
    t = np.array(temps)
    return np.array(means), np.array(covs), None if np.any(np.isnan(t)) else t


def _accel_directions(accel: Calibration, raw: tuple[NDArray[np.float64], ...]
                      ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Gravity's direction per window from the accelerometer's raw means (and covariances)."""
    means, covs, temps = raw
    M, S, _ = model.unpack(model.coefficients_at(accel.terms, temps))
    K = np.broadcast_to(model.k_from_ms(M, S), covs.shape)
    vec = model.forward(means, accel.terms, temps, accel.b_d)
    return unit_directions(vec, np.einsum("wij,wjk,wlk->wil", K, covs, K))


def _mag_directions(mag: Calibration, means: NDArray[np.float64], covs: NDArray[np.float64],
                    temps: NDArray[np.float64] | None
                    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    M, S, _ = model.unpack(model.coefficients_at(mag.terms, temps))
    K = np.broadcast_to(model.k_from_ms(M, S), covs.shape)
    vec = model.forward(means, mag.terms, temps, mag.b_d)
    return unit_directions(vec, np.einsum("wij,wjk,wlk->wil", K, covs, K))


def _rows(cal: Calibration) -> list[dict[str, Any]]:
    rows = list(cal.fit.get("windows", []))
    if not rows:
        raise CalibfitError("the magnetometer fit lists no windows to align", field="accel")
    return rows


def _order(cal: Calibration) -> int:
    """The highest power of ΔT the magnetometer fit used (0 for a constant fit)."""
    used = np.flatnonzero(np.any((cal.terms != 0) | (cal.std > 0), axis=0))
    return int(used.max()) if used.size else 0


def _jacobian(f: Callable[[NDArray[np.float64]], NDArray[np.float64]], x0: NDArray[np.float64],
              std: NDArray[np.float64]) -> NDArray[np.float64]:
    """Central differences of ``f`` at ``x0`` over the entries with ``std > 0``."""
    base = f(x0)
    J = np.zeros((base.size, x0.size))
    for k in np.flatnonzero(std > 0):
        h = 1e-2 * std[k]
        up, dn = x0.copy(), x0.copy()
        up[k] += h
        dn[k] -= h
        J[:, k] = (f(up) - f(dn)) / (2 * h)
    return J


def _term_cov(cal: Calibration) -> NDArray[np.float64]:
    """Covariance over the 48 terms (``TERM_NAMES`` order); diagonal from ``std`` without one."""
    if cal.covariance is not None:
        return np.array(cal.covariance)
    return np.diag(cal.std.ravel() ** 2)


def _aligned(mag: Calibration, accel: Calibration,
             data: tuple[dict[str, Recording], dict[str, Recording], list[dict[str, Any]]]
             ) -> tuple[JointFit, NDArray[np.float64], Alignment]:
    """The joint fit, the covariance of its free terms with the accelerometer's carried in,
    and the first rotation."""
    mags, accels, rows = data
    means, covs, temps = _window_data(mags, rows)
    a_raw = _window_data(accels, rows)
    field = float(mags[rows[0]["recording"]].g_local)
    a_hat, a_cov = _accel_directions(accel, a_raw)
    m_hat, m_cov = _mag_directions(mag, means, covs, temps)
    al = fit_alignment(a_hat, a_cov, m_hat, m_cov,
                       where=lambda msg: IdentifiabilityError(msg, field="accel"))
    order = _order(mag)
    free = np.zeros((_N, model.N_TERMS), dtype=bool)
    free[:, : order + 1] = True
    terms0 = aligned_terms(mag.terms, al.rotvec, mag.valid_temperature_c, order)

    def data_for(a_flat: NDArray[np.float64]) -> JointData:
        ah, ac = _accel_directions(replace(accel, terms=a_flat.reshape(accel.terms.shape)),
                                   a_raw)
        return JointData(means, covs, temps, mag.b_d, field, ah, ac)

    a0 = accel.terms.ravel().copy()
    joint = refine_joint(terms0, free, al.cos_angle, data_for(a0))
    # the solution's sensitivity to the accelerometer's terms, by the implicit function
    # theorem: dθ/da = −(JᵀJ)⁻¹·Jᵀ·∂r/∂a, with ∂r/∂a by central differences
    dr_da = _jacobian(lambda a: joint_residuals(joint, data_for(a)), a0, accel.std.ravel())
    J_a = -(joint.cov @ joint.jacobian.T @ dr_da)[:-1]
    cov = joint.cov[:-1, :-1] + J_a @ _term_cov(accel) @ J_a.T
    return joint, cov, al


def align_to_accelerometer(cal: Calibration, inputs: Sequence[str | os.PathLike[str]],
                           accel_path: str | os.PathLike[str]) -> Calibration:
    """``cal`` (a magnetometer, frame ``sensor-x-xy``) in the frame of ``accel_path``.

    Parameters
    ----------
    cal : Calibration
        The field-magnitude fit of the recordings in ``inputs`` (constant or
        thermal); its ``fit.windows`` name the windows used.
    inputs : sequence of path
        The recording files it was fitted from (each recording holds ``raw`` too).
    accel_path : path
        The accelerometer coefficient file.

    Returns
    -------
    Calibration
        Frame ``accelerometer``, uncertainty ``laplace``; ``fit.alignment``
        holds the rotation, the dip and the accelerometer calibration used.

    Raises
    ------
    CalibfitError
        Not an accelerometer file, another unit, or windows that cannot fix
        the rotation.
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
    std = np.zeros((_N, model.N_TERMS))
    std[joint.free] = np.sqrt(np.maximum(np.diag(cov), 0.0))
    full = np.zeros((_N * model.N_TERMS, _N * model.N_TERMS))
    idx = np.flatnonzero(joint.free.ravel())
    full[np.ix_(idx, idx)] = cov
    dip_std = float(np.degrees(np.sqrt(joint.cov[-1, -1])
                               / np.sqrt(max(1 - joint.cos_angle**2, 1e-300))))
    alignment = {
        "method": "joint magnitude and dip (Gauss-Newton), from the magnitude fit rotated by "
                  "the dip constraint",
        "accelerometer": {"path": Path(accel_path).name, "sha256": file_sha256(accel_path),
                          "sensor_id": accel.sensor_id, "frame": accel.frame,
                          "terms": accel.terms.tolist(), "B_D": accel.b_d.tolist()},
        "order": _order(cal),
        "uncertainty": "laplace: the curvature of the joint fit, the accelerometer's "
                       "covariance carried in; no MCMC for an aligned magnetometer",
        "rotation_deg": float(np.degrees(np.linalg.norm(al.rotvec))),
        "rotvec_rad": al.rotvec.tolist(),
        "dip_deg": joint.dip_deg, "dip_std_deg": dip_std,
        "n_windows": len(rows),
        "chi2": joint.chi2, "dof": 2 * len(rows) - int(joint.free.sum()) - 1,
        "norm_residual_ut_rms": float(np.sqrt(np.mean(joint.norm_residual**2))),
        "dip_residual_deg_rms": float(np.sqrt(np.mean(joint.dip_residual_deg**2))),
        "expected_dip_residual_deg_rms": float(np.sqrt(np.mean(al.expected_deg**2))),
    }
    return replace(cal, frame="accelerometer", terms=joint.terms, std=std, covariance=full,
                   uncertainty_method="laplace", fit={**cal.fit, "alignment": alignment})


def sensor_fit_options(opts: FitOptions) -> FitOptions:
    """The options of the fit before an alignment: no MCMC when one follows.

    An aligned magnetometer's uncertainty is the joint fit's (Laplace): an
    MCMC posterior of the magnitude fit, in the other frame, would only
    mislead (and its samples file with it).

    Parameters
    ----------
    opts : FitOptions

    Returns
    -------
    FitOptions

    Raises
    ------
    CalibfitError
        ``--accel`` for an accelerometer fit (before any work).
    """
    if opts.sensor == "accelerometer" and opts.accel is not None:
        raise CalibfitError("is for referring a gyroscope or a magnetometer to an "
                            "accelerometer; an accelerometer fit has no use for it",
                            field="--accel")
    if opts.sensor == "magnetometer" and opts.accel is not None:
        return replace(opts, mcmc=False, thermal=replace(opts.thermal, samples=None))
    return opts


def aligned_if_asked(cal: Calibration, inputs: Sequence[str | os.PathLike[str]],
                     opts: FitOptions) -> Calibration:
    """``cal`` aligned to ``opts.accel`` for a magnetometer (:func:`align_to_accelerometer`).

    Parameters
    ----------
    cal : Calibration
    inputs : sequence of path
        The recording files ``cal`` was fitted from.
    opts : FitOptions

    Returns
    -------
    Calibration
        ``cal`` itself unless it is a magnetometer and ``opts.accel`` is set
        (or ``cal`` is already in frame ``accelerometer``).

    Raises
    ------
    CalibfitError
        ``--accel`` given for a gyroscope on a rate table or an accelerometer
        (nothing to align: the rate table fixes the gyroscope's frame).
    """
    if opts.accel is None or cal.frame == "accelerometer":  # none asked, or already referred
        return cal
    if cal.sensor_type != "magnetometer":
        raise CalibfitError(f"is for referring a magnetometer to an accelerometer; a "
                            f"{cal.sensor_type} fit here has no use for it (a rate table "
                            "fixes the gyroscope's frame)", field="--accel")
    return align_to_accelerometer(cal, inputs, opts.accel)
