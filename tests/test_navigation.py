"""The seed's navigation chain (calibfit.checks.navigation) and the drift check of validate.

Bounds: white noise of σ per sample and component, integrated by the
trapezoidal rule with step Δt, gives velocity σ_v(t) = σ·√(t·Δt) and
position σ_p(t) = σ·√Δt·t^{3/2}/√3 (to O(1/N)); the tests use χ² bands
on the normalised drift over several seeds and the three axes. The
trapezoidal rule's own error is derived in closed form where it is tested.
"""

from __future__ import annotations

import json
import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from conftest import good_calibration, write_recording_file
from scipy import stats

from calibfit.checks.navigation import (
    attitude_from_specific_force,
    dcm_from_quaternion,
    dcm_from_ypr,
    drift_check,
    integrate_trapezoid,
    navigate,
    noise_drift_sigma,
    orientation_matrix,
    quaternion_from_dcm,
    remove_gravity,
    to_ned,
    ypr_from_dcm,
)
from calibfit.core import model
from calibfit.core.calibration import Calibration
from calibfit.core.errors import CalibfitError
from calibfit.core.recording import Recording
from calibfit.io.coefficients import write_coefficients

G = 9.80665
MG = G * 1e-3


def chi2_band(dof: int, p: float = 1e-3) -> tuple[float, float]:
    return float(stats.chi2.ppf(p / 2, dof)), float(stats.chi2.ppf(1 - p / 2, dof))


def exact_cal() -> Calibration:
    return replace(good_calibration(), std=np.zeros((12, 4)), covariance=None)


# -------------------------------------------------------------- integrator
def test_trapezoid_exact_for_constant_and_closed_form_for_linear_acceleration() -> None:
    rng = np.random.default_rng(0)
    t = np.cumsum(np.r_[0.0, rng.uniform(0.002, 0.02, 400)])  # uneven steps
    alpha = np.array([0.3, -1.2, 2.0])
    beta = np.array([0.5, 0.1, -0.7])
    v0, p0 = np.array([1.0, 0.0, -2.0]), np.array([10.0, 5.0, 0.0])
    # constant acceleration: v linear, p quadratic, both exact
    v, p = integrate_trapezoid(t, np.tile(alpha, (t.size, 1)), v0, p0)
    np.testing.assert_allclose(v, v0 + alpha * t[:, None], rtol=0, atol=1e-12)
    np.testing.assert_allclose(p, p0 + v0 * t[:, None] + alpha * t[:, None] ** 2 / 2,
                               rtol=0, atol=1e-10)
    # linear acceleration: v exact; on each step the trapezoid over-integrates the
    # quadratic v by h³·v''/12 = h³·β/12, so P_t = p(t) + β·Σ h³/12 exactly
    a = alpha + beta * t[:, None]
    v, p = integrate_trapezoid(t, a, v0, p0)
    T = t[:, None]
    np.testing.assert_allclose(v, v0 + alpha * T + beta * T**2 / 2, rtol=0, atol=1e-12)
    h3 = np.r_[0.0, np.cumsum(np.diff(t) ** 3)][:, None]
    exact = p0 + v0 * T + alpha * T**2 / 2 + beta * T**3 / 6
    np.testing.assert_allclose(p, exact + beta * h3 / 12, rtol=0, atol=1e-10)
    assert np.max(np.abs(beta * h3 / 12)) > 1e-6  # the correction is really there


def test_trapezoid_is_the_seed_recursion() -> None:
    rng = np.random.default_rng(1)
    t = np.cumsum(np.r_[0.0, rng.uniform(0.001, 0.01, 50)])
    a = rng.normal(size=(51, 3))
    v, p = integrate_trapezoid(t, a)
    V, P = np.zeros(3), np.zeros(3)
    for k in range(1, 51):
        dt = t[k] - t[k - 1]
        Vn = V + dt * (a[k] + a[k - 1]) / 2
        P = P + dt * (Vn + V) / 2
        V = Vn
    np.testing.assert_allclose(v[-1], V, atol=1e-13)
    np.testing.assert_allclose(p[-1], P, atol=1e-13)


# ------------------------------------------------------------ orientation
def _qmul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    w1, x1, y1, z1 = a
    w2, x2, y2, z2 = b
    return np.array([w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2, w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
                     w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2, w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2])


def test_quaternion_ypr_and_dcm_agree() -> None:
    rng = np.random.default_rng(2)
    for _ in range(50):
        yaw, pitch, roll = rng.uniform(-np.pi, np.pi), rng.uniform(-1.5, 1.5), rng.uniform(-3, 3)
        C = dcm_from_ypr(yaw, pitch, roll)
        np.testing.assert_allclose(C @ C.T, np.eye(3), atol=1e-12)
        assert np.linalg.det(C) == pytest.approx(1.0)
        # body-to-NED Hamilton quaternion of the 3-2-1 sequence, built by hand
        qz = np.array([np.cos(yaw / 2), 0, 0, np.sin(yaw / 2)])
        qy = np.array([np.cos(pitch / 2), 0, np.sin(pitch / 2), 0])
        qx = np.array([np.cos(roll / 2), np.sin(roll / 2), 0, 0])
        q = _qmul(_qmul(qz, qy), qx)
        np.testing.assert_allclose(dcm_from_quaternion(q), C, atol=1e-12)
        # rotating a body vector into NED with q ⊗ v ⊗ q* is Cᵀ·v
        vb = rng.normal(size=3)
        qc = q * np.array([1, -1, -1, -1])
        vn = _qmul(_qmul(q, np.r_[0.0, vb]), qc)[1:]
        np.testing.assert_allclose(vn, C.T @ vb, atol=1e-12)
        np.testing.assert_allclose(ypr_from_dcm(C), [yaw, pitch, roll], atol=1e-9)
        qq = quaternion_from_dcm(C)
        np.testing.assert_allclose(dcm_from_quaternion(qq), C, atol=1e-12)
        assert np.allclose(qq, q) or np.allclose(qq, -q)
    ypr = np.array([[30.0, 10.0, -5.0]])
    np.testing.assert_allclose(orientation_matrix(ypr, "ypr", degrees=True),
                               dcm_from_ypr(*np.deg2rad(ypr[0]))[None], atol=1e-14)


def test_orientation_matches_data_synth_and_physics() -> None:
    # level, z down: A = C·[0, 0, −g] = [0, 0, −g]; nose up: +x reads +g·sin θ
    f_ned = np.array([0.0, 0.0, -G])
    np.testing.assert_allclose(dcm_from_ypr(0.0, 0.0, 0.0) @ f_ned, [0, 0, -G])
    np.testing.assert_allclose((dcm_from_ypr(0.3, 0.2, 0.0) @ f_ned)[0], G * np.sin(0.2))
    nav = pytest.importorskip("data_synth.navigation")
    rng = np.random.default_rng(3)
    y, p, r = rng.uniform(-1, 1, (3, 20))
    np.testing.assert_allclose(dcm_from_ypr(y, p, r), nav.dcm_ned_to_platform(y, p, r),
                               atol=1e-14)


def test_levelling_from_specific_force() -> None:
    C = dcm_from_ypr(0.0, np.deg2rad(4.0), np.deg2rad(-7.0))
    f = C @ np.array([0.0, 0.0, -G])
    np.testing.assert_allclose(attitude_from_specific_force(f), C, atol=1e-14)
    # the rotated, gravity-removed specific force is zero
    np.testing.assert_allclose(remove_gravity(to_ned(f[None], C[None]), G), 0.0, atol=1e-14)


# ------------------------------------------------------------- static soak
def soak(cal: Calibration, *, seconds: float, rate: float, sigma: float, seed: int,
         ypr: tuple[float, float, float] = (0.4, 0.01, -0.02)) -> Recording:
    """A still sensor at a fixed attitude with white noise of σ raw units per axis."""
    rng = np.random.default_rng(seed)
    n = int(seconds * rate) + 1
    C = dcm_from_ypr(*ypr)
    f = np.tile(C @ [0.0, 0.0, -G], (n, 1))
    raw = model.inverse(f, cal.terms, 25.0, cal.b_d) + rng.normal(0.0, sigma, (n, 3))
    return Recording(name=f"soak{seed}", sensor_id=cal.sensor_id, sample_rate_hz=rate,
                     raw_units=cal.raw_units, time=np.arange(n) / rate, raw=raw,
                     temperature=np.full(n, 25.0), pose=np.zeros(n, np.int64),
                     b_d=cal.b_d, g_local=G, attitude=np.tile(C, (n, 1, 1)))


def _sigma_ned(cal: Calibration, C: np.ndarray, sigma_raw: float) -> np.ndarray:
    """Per-sample σ of each NED component: Cᵀ·K·(σ²I)·Kᵀ·C."""
    M, S, _ = model.unpack(model.coefficients_at(cal.terms, 25.0))
    K = model.k_from_ms(M, S)
    return np.sqrt(np.diag(C.T @ K @ K.T @ C) * sigma_raw**2)


def test_perfect_soak_drifts_as_the_noise_predicts() -> None:
    cal = exact_cal()
    rate, seconds, sigma = 200.0, 20.0, 3.0
    C = dcm_from_ypr(0.4, 0.01, -0.02)
    sig = _sigma_ned(cal, C, sigma)
    sv, sp = noise_drift_sigma(sig, 1.0 / rate, seconds)
    zv, zp = [], []
    for seed in range(8):
        res = drift_check(cal, soak(cal, seconds=seconds, rate=rate, sigma=sigma, seed=seed),
                          attitude="dataset", times=(seconds,))
        pt = res.segments[0].after[0]
        zv.append(pt.velocity_m_s / sv)
        zp.append(pt.position_m / sp)
        assert res.segments[0].sigma_a_m_s2 == pytest.approx(np.sqrt(np.mean(sig**2)), rel=0.05)
    lo, hi = chi2_band(24)
    assert lo < np.sum(np.square(zv)) < hi
    assert lo < np.sum(np.square(zp)) < hi


def test_bias_drifts_as_half_b_t_squared() -> None:
    truth = exact_cal()
    rate, seconds, sigma = 200.0, 20.0, 3.0
    M, S, _ = model.unpack(model.coefficients_at(truth.terms, 25.0))
    K = model.k_from_ms(M, S)
    dB = np.array([2.0, -1.0, 1.5]) * MG * np.abs(S)  # 2, −1, 1.5 mg of bias error
    terms = np.array(truth.terms)
    terms[9:12, 0] += dB
    wrong = replace(truth, terms=terms)
    C = dcm_from_ypr(0.4, 0.01, -0.02)
    b_ned = C.T @ (K @ dB)  # A_wrong − A_true = K·δB, constant; in NED Cᵀ·K·δB
    _, sp = noise_drift_sigma(_sigma_ned(truth, C, sigma), 1.0 / rate, seconds)
    zp, zp_after = [], []
    for seed in range(8):
        rec = soak(truth, seconds=seconds, rate=rate, sigma=sigma, seed=100 + seed)
        res = drift_check(truth, rec, attitude="dataset", times=(seconds,), nominal=wrong)
        before, after = res.segments[0].before[0], res.segments[0].after[0]
        zp.append((before.position_m - 0.5 * b_ned * seconds**2) / sp)
        zp_after.append(after.position_m / sp)
        np.testing.assert_allclose(before.velocity_m_s - after.velocity_m_s, b_ned * seconds,
                                   rtol=1e-9)
    lo, hi = chi2_band(24)
    assert lo < np.sum(np.square(zp)) < hi
    assert lo < np.sum(np.square(zp_after)) < hi
    assert np.linalg.norm(0.5 * b_ned * seconds**2) > 50 * np.max(sp)  # far above the noise


# -------------------------------------------------------------- trajectory
def test_known_trajectory_integrates_to_true_position() -> None:
    """p(t) = P·sin²(πt/T) per axis, attitude swinging; f = C·(a − g_NED) + noise."""
    rate, T, sigma_a = 200.0, 30.0, 0.02  # σ_a ≈ 2 mg per sample
    t = np.arange(int(T * rate) + 1) / rate
    P = np.array([8.0, -5.0, 1.0])
    w = 2 * np.pi / T
    pos = P * np.sin(np.pi * t[:, None] / T) ** 2  # = P·(1 − cos wt)/2
    vel = P * w * np.sin(w * t[:, None]) / 2
    acc = P * w**2 * np.cos(w * t[:, None]) / 2
    C = dcm_from_ypr(0.5 + 0.8 * np.sin(w * t), 0.3 * np.sin(2 * w * t), -0.2 * np.sin(3 * w * t))
    rng = np.random.default_rng(5)
    f = np.einsum("nij,nj->ni", C, acc - [0.0, 0.0, G]) + rng.normal(0, sigma_a, (t.size, 3))
    sol = navigate(t, f, C, G, v0=vel[0], p0=pos[0])
    # trapezoid error, from the closed forms above: v err ≤ t·h²·max|a''|/12,
    # p err ≤ t²·h²·max|a''|/24 + t·h²·max|a'|/12, with |a'| ≤ |P|w³/2, |a''| ≤ |P|w⁴/2
    h = 1.0 / rate
    disc = T**2 * h**2 * np.abs(P) * w**4 / 48 + T * h**2 * np.abs(P) * w**3 / 24
    _, sp = noise_drift_sigma(sigma_a, h, T)
    err = sol.position[-1] - pos[-1]
    assert np.all(np.abs(err) < 4.0 * sp + disc), (err, sp, disc)
    # and it is not trivially satisfied: without the attitude it is metres off
    bad = navigate(t, f, np.eye(3), G, v0=vel[0], p0=pos[0])
    assert np.max(np.abs(bad.position[-1] - pos[-1])) > 100 * (4 * sp + disc.max())


# ---------------------------------------------------------------- the verb
def test_validate_drift_json_matches_independent_integration(tmp_path: Path, cli) -> None:
    import h5py

    cal = exact_cal()
    coeffs = tmp_path / "c.json"
    write_coefficients(cal, coeffs)
    terms = np.array(cal.terms)
    terms[9, 0] += 20.0
    nominal = replace(cal, terms=terms)
    write_coefficients(nominal, tmp_path / "nominal.json")
    rec = soak(cal, seconds=12.0, rate=100.0, sigma=2.0, seed=9)
    h5 = write_recording_file(tmp_path / "soak.h5", [rec])
    status, out, err = cli("validate", coeffs, h5, "--json", "--attitude", "dataset",
                           "--drift-times", "5,10,60", "--nominal", tmp_path / "nominal.json")
    assert status == 0, err
    drift = json.loads(out)["recordings"]["soak9"]["drift"]
    seg = drift["segments"][0]
    assert [p["time_s"] for p in seg["after"]] == [5.0, 10.0]  # 60 s is beyond the recording
    doc = json.loads(coeffs.read_text())
    with h5py.File(h5, "r") as fh:
        g = fh["recordings/soak9"]
        time, raw, att = g["time"][()], g["raw"][()].astype(float), g["attitude"][()]
    for key, coeff_doc in (("after", doc), ("before", json.loads(
            (tmp_path / "nominal.json").read_text()))):
        c = np.array([coeff_doc["coefficients"][k][0] for k in model.COEFF_NAMES])
        Mm = np.eye(3)
        Mm[0, 1], Mm[0, 2], Mm[1, 0], Mm[1, 2], Mm[2, 0], Mm[2, 1] = c[:6]
        A = ((np.asarray(coeff_doc["B_D"]) + c[9:12] - raw) / c[6:9]) @ Mm.T
        a = np.einsum("nji,nj->ni", att, A) + np.array([0.0, 0.0, G])
        dt = np.diff(time)[:, None]
        v = np.vstack([np.zeros(3), np.cumsum(dt * (a[1:] + a[:-1]) / 2, axis=0)])
        p = np.vstack([np.zeros(3), np.cumsum(dt * (v[1:] + v[:-1]) / 2, axis=0)])
        for row in seg[key]:
            k = round(row["time_s"] * 100)
            np.testing.assert_allclose(row["velocity_error_m_s"], v[k], rtol=1e-9, atol=1e-12)
            np.testing.assert_allclose(row["position_error_m"], p[k], rtol=1e-9, atol=1e-12)
    assert drift["attitude"] == "dataset" and drift["truth"] is False
    assert math.isfinite(seg["noise_position_m"][1])


def test_drift_needs_an_attitude(tmp_path: Path, cli) -> None:
    cal = exact_cal()
    rec = replace(soak(cal, seconds=3.0, rate=100.0, sigma=2.0, seed=1), attitude=None)
    with pytest.raises(CalibfitError, match="attitude"):
        drift_check(cal, rec, attitude="dataset")
    coeffs = tmp_path / "c.json"
    write_coefficients(cal, coeffs)
    h5 = write_recording_file(tmp_path / "s.h5", [rec])
    status, _, err = cli("validate", coeffs, h5, "--attitude", "dataset")
    assert status == 2 and "attitude" in err and "s.h5" in err
    # level and window sources need no dataset; window levelling removes the tilt
    status, out, _ = cli("validate", coeffs, h5, "--attitude", "window", "--drift-times", "2")
    assert status == 0 and "attitude: window" in out
    res = drift_check(cal, rec, attitude="level", times=(2.0,))
    tilt = np.linalg.norm(res.segments[0].after[0].position_m[:2])
    assert tilt > 0.5 * G * 0.01 * 4 * 0.5  # level assumed, 1–2 centirad tilt: ≥ 0.1 m at 2 s
