"""Held-out validation (calibfit.checks.validate), the held-out options of fit and cross-validation.

Bounds: a residual of a perfect calibration is noise. Each window's norm
residual has the standard deviation ``expected_norm_mg`` that
:func:`calibfit.checks.validate.validate_windows` derives from the window's
covariance; the tests check that claim against the simulated noise (whose
σ they know) and then use χ² bands on ``Σ (r/σ)²`` (``W`` degrees of
freedom, two-sided 99.9 %), so a wrong σ, a wrong model or a wrong
average fails.
"""

from __future__ import annotations

import argparse
import json
import math
import warnings
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from conftest import good_calibration, write_recording_file
from scipy import stats

from calibfit.app.pipeline import FitOptions, collect_windows, fit_recordings
from calibfit.checks.holdout import (
    HoldoutSpec,
    cross_validate_temperatures,
    format_cross_validation,
    split_windows,
)
from calibfit.checks.validate import (
    AcceptanceLimits,
    format_validation,
    group_temperatures,
    validate_windows,
)
from calibfit.cli.commands.fit import add_holdout_arguments, holdout_from_args
from calibfit.core import model
from calibfit.core.calibration import Calibration
from calibfit.core.errors import CalibfitError, ExtrapolationWarning
from calibfit.core.gravity import MG
from calibfit.core.recording import Recording
from calibfit.io.coefficients import write_coefficients

G = 9.80665
#: 6 faces and 8 corners: a well-conditioned 14-pose design.
POSES = np.vstack([
    np.eye(3), -np.eye(3),
    np.array([[x, y, z] for x in (1, -1) for y in (1, -1) for z in (1, -1)]) / np.sqrt(3),
])


def chi2_band(dof: int, p: float = 1e-3) -> tuple[float, float]:
    """Two-sided ``1 − p`` interval of a χ² with ``dof`` degrees of freedom."""
    return float(stats.chi2.ppf(p / 2, dof)), float(stats.chi2.ppf(1 - p / 2, dof))


def exact_cal(cal: Calibration) -> Calibration:
    """The same coefficients with zero stated uncertainty (a truth file)."""
    return replace(cal, std=np.zeros((12, 4)), covariance=None)


def tumble(
    cal: Calibration, *, name: str = "tumble", temperature_c: float | tuple[float, float] = 25.0,
    n_per_pose: int = 200, rate: float = 100.0, sigma: float = 2.0, seed: int = 0,
    poses: np.ndarray = POSES, reference: bool = True, g: float = G, first_label: int = 0,
) -> Recording:
    """A rig tumble: each pose held ``n_per_pose`` samples, 10 moving samples between.

    ``temperature_c`` a pair: a linear ramp over the recording.
    """
    rng = np.random.default_rng(seed)
    labels: list[int] = []
    for p in range(len(poses)):
        labels += [first_label + p] * n_per_pose + [-1] * 10
    pose = np.array(labels)
    n = pose.size
    if isinstance(temperature_c, tuple):
        temp = np.linspace(*temperature_c, n)
    else:
        temp = np.full(n, float(temperature_c))
    table = np.zeros((first_label + len(poses), 3))
    table[:first_label] = [0.0, 0.0, 1.0]
    table[first_label:] = poses
    f = np.where(pose[:, None] >= 0, g * table[np.maximum(pose, 0)], 0.2 * g)
    raw = model.inverse(f, cal.terms, temp, cal.b_d) + rng.normal(0.0, sigma, (n, 3))
    return Recording(
        name=name, sensor_id=cal.sensor_id, sample_rate_hz=rate, raw_units=cal.raw_units,
        time=np.arange(n) / rate, raw=raw, temperature=temp, pose=pose,
        reference=table if reference else None, b_d=cal.b_d, g_local=g,
    )


# ------------------------------------------------------------------ residuals
def test_expected_norm_sigma_matches_simulated_noise() -> None:
    """The σ the validation claims per window equals the spread over repeated noise draws."""
    cal = exact_cal(good_calibration())
    res = []
    for seed in range(200):
        w = collect_windows([tumble(cal, seed=seed, poses=POSES[:6])])
        res.append([(r.norm_mg, r.expected_norm_mg) for r in validate_windows(cal, w).windows])
    arr = np.array(res)  # (seeds, windows, 2)
    # analytic σ of the norm residual: u·K·(σ²/n·I)·Kᵀ·u with u the pose direction
    M, S, _ = model.unpack(model.coefficients_at(cal.terms, 25.0))
    K = model.k_from_ms(M, S)
    n = 200 - 2 * 20  # 0.2 s trimmed from each end of a 200-sample hold at 100 Hz
    sig = np.array([math.sqrt(u @ K @ K.T @ u * 4.0 / n) / MG for u in POSES[:6]])
    np.testing.assert_allclose(arr[:, :, 1].mean(axis=0), sig, rtol=0.05)
    # spread over 200 draws: the χ² of Σ r²/σ² with 1200 dof
    lo, hi = chi2_band(arr.shape[0] * arr.shape[1])
    assert lo < np.sum((arr[:, :, 0] / sig) ** 2) < hi


def test_perfect_calibration_passes_within_noise() -> None:
    cal = exact_cal(good_calibration())
    recs = [tumble(cal, name=f"r{s}", seed=10 + s) for s in range(4)]
    res = validate_windows(cal, collect_windows(recs), recordings=recs)
    z2 = sum(r.norm_mg**2 / r.expected_norm_mg**2 for r in res.windows)
    lo, hi = chi2_band(len(res.windows))
    assert lo < z2 < hi
    # reference residual: |e|² with e ~ N(0, Σ), E|e|² = trace Σ = expected²
    ref2 = np.mean([r.reference_mg**2 / r.expected_reference_mg**2 for r in res.windows])
    assert 0.8 < ref2 < 1.2  # 168 windows × 3 components: sd of the mean ≈ 0.06
    assert res.passed and all(r.passed for r in res.recordings)
    assert [r.poses for r in res.recordings] == [14] * 4


def test_bias_error_shows_as_its_size_and_fails() -> None:
    truth = exact_cal(good_calibration())
    terms = np.array(truth.terms)
    M, S, _ = model.unpack(model.coefficients_at(truth.terms, 25.0))
    delta_counts = 5.0 * MG * abs(S[0])  # 5 mg of bias on x
    terms[9, 0] += delta_counts
    wrong = replace(truth, terms=terms)
    rec = tumble(truth, seed=3)
    res = validate_windows(wrong, collect_windows([rec]))
    # A_wrong − A_true = K·δB exactly (a constant vector), so |Ā − g·r| = |K·δB + noise|
    shift = np.linalg.norm(model.k_from_ms(M, S) @ np.array([delta_counts, 0, 0])) / MG
    sd = max(r.expected_reference_mg for r in res.windows)
    for r in res.windows:
        assert abs(r.reference_mg - shift) < 4 * sd
    assert not res.passed and res.reference_rms_mg > AcceptanceLimits().max_reference_mg


def test_temperature_varying_inside_window_is_averaged_over_samples() -> None:
    cal = exact_cal(good_calibration())
    terms = np.array(cal.terms)
    terms[6:9, 2] = terms[6:9, 0] * 2e-5  # a strong quadratic scale tempco: curvature matters
    cal = replace(cal, terms=terms)
    rec = tumble(cal, temperature_c=(0.0, 50.0), sigma=0.0, poses=POSES[:6])
    wins = collect_windows([rec])
    with_rec = validate_windows(cal, wins, recordings=[rec])
    alone = validate_windows(cal, wins)
    for w, a, b in zip(wins, with_rec.windows, alone.windows, strict=True):
        assert a.per_sample and not b.per_sample
        A = model.forward(rec.raw[w.start:w.stop], cal.terms, rec.temperature[w.start:w.stop],
                          cal.b_d)
        np.testing.assert_allclose(a.accel, A.mean(axis=0), rtol=0, atol=1e-12)
        # noise-free data: averaged over samples, A equals g·r to rounding
        assert abs(a.norm_mg) < 1e-6
    assert max(abs(b.norm_mg) for b in alone.windows) > 1e-4  # the mean-raw shortcut is biased


def test_group_temperatures() -> None:
    g = group_temperatures([25.1, -40.0, 24.6, 85.0, np.nan, -39.2, 26.9], tolerance_c=2.0)
    assert list(g) == [1, 0, 1, 2, 3, 0, 1]


def test_noise_limited_data_lifts_the_limit_with_a_warning() -> None:
    cal = exact_cal(good_calibration())
    rec = tumble(cal, sigma=100.0, seed=1)  # ≈ 3.9 mg per window mean
    with pytest.warns(UserWarning, match="too large to test"):
        res = validate_windows(cal, collect_windows([rec]))
    r = res.recordings[0]
    assert r.norm_limit_mg == pytest.approx(3.0 * r.expected_norm_rms_mg)
    assert r.passed
    strict = AcceptanceLimits(noise_factor=0.0)
    assert not validate_windows(cal, collect_windows([rec]), limits=strict).passed


# ------------------------------------------------------------- the verb, JSON
def _independent(h5: Path, coeffs: Path, trim: float = 0.2) -> dict[str, dict[str, float]]:
    """Residual RMS per recording straight from the files, with h5py and numpy only."""
    import h5py

    doc = json.loads(coeffs.read_text())
    names = ["M_XY", "M_XZ", "M_YX", "M_YZ", "M_ZX", "M_ZY", "S_X", "S_Y", "S_Z",
             "B_X", "B_Y", "B_Z"]
    terms = np.array([doc["coefficients"][k] for k in names])
    bd = np.asarray(doc["B_D"], dtype=float)

    def accel(v: np.ndarray, t: np.ndarray) -> np.ndarray:
        dt = t[:, None] - 25.0
        c = terms[:, 0] + terms[:, 1] * dt + terms[:, 2] * dt**2 + terms[:, 3] * dt**3
        mat = np.zeros((t.size, 3, 3))
        mat[:, [0, 1, 2], [0, 1, 2]] = 1.0
        for k, (i, j) in enumerate([(0, 1), (0, 2), (1, 0), (1, 2), (2, 0), (2, 1)]):
            mat[:, i, j] = c[:, k]
        u = (bd + c[:, 9:12] - v) / c[:, 6:9]
        return np.einsum("nij,nj->ni", mat, u)

    out = {}
    with h5py.File(h5, "r") as fh:
        for name, g in fh["recordings"].items():
            time, raw = g["time"][()], g["raw"][()].astype(float)
            temp, pose, ref = g["temperature"][()], g["pose"][()], g["reference"][()]
            gl = float(g.attrs["g_local"])
            norm, refr = [], []
            edges = np.flatnonzero(np.diff(pose)) + 1
            for a, b in zip(np.r_[0, edges], np.r_[edges, pose.size], strict=True):
                if pose[a] < 0:
                    continue
                keep = np.arange(a, b)[(time[a:b] >= time[a] + trim)
                                       & (time[a:b] <= time[b - 1] - trim)]
                A = accel(raw[keep], temp[keep]).mean(axis=0)
                r = ref[pose[a]] / np.linalg.norm(ref[pose[a]])
                norm.append((np.linalg.norm(A) - gl) / 9.80665e-3)
                refr.append(np.linalg.norm(A - gl * r) / 9.80665e-3)
            out[name] = {"poses": len(norm), "norm": float(np.sqrt(np.mean(np.square(norm)))),
                         "ref": float(np.sqrt(np.mean(np.square(refr))))}
    return out


def test_validate_json_matches_independent_computation(tmp_path: Path, cli) -> None:
    cal = good_calibration()  # thermal (bias tempco), std 1e-6
    coeffs = tmp_path / "c.json"
    write_coefficients(cal, coeffs)
    recs = [tumble(cal, name="hot", temperature_c=40.0, seed=1),
            tumble(cal, name="ramp", temperature_c=(10.0, 30.0), seed=2, g=9.7963)]
    h5 = write_recording_file(tmp_path / "held.h5", recs)
    status, out, err = cli("validate", coeffs, h5, "--json")
    assert status == 0, err
    doc = json.loads(out)
    ind = _independent(h5, coeffs)
    assert set(doc["recordings"]) == {"hot", "ramp"}
    for name, want in ind.items():
        got = doc["recordings"][name]
        assert got["poses"] == want["poses"] == 14
        assert got["norm_residual_mg_rms"] == pytest.approx(want["norm"], rel=1e-9, abs=1e-9)
        assert got["reference_residual_mg_rms"] == pytest.approx(want["ref"], rel=1e-9, abs=1e-9)
        assert got["extrapolated"] is False
    assert doc["recordings"]["hot"]["temperature_c"] == [40.0, 40.0]
    lo, hi = doc["recordings"]["ramp"]["temperature_c"]
    assert 10.0 < lo < 11.0 and 29.0 < hi < 30.0
    allnorm = np.sqrt((ind["hot"]["norm"] ** 2 + ind["ramp"]["norm"] ** 2) / 2)
    assert doc["overall"]["norm_residual_mg_rms"] == pytest.approx(allnorm, rel=1e-9)
    assert doc["overall"]["pass"] is True
    assert {"windows", "temperatures", "limits"} <= set(doc)
    assert len(doc["windows"]) == 28


def test_validate_table_strict_and_limits(tmp_path: Path, cli) -> None:
    cal = good_calibration()
    coeffs = tmp_path / "c.json"
    write_coefficients(cal, coeffs)
    h5 = write_recording_file(tmp_path / "held.h5", [tumble(cal, seed=4)])
    status, out, _ = cli("validate", coeffs, h5)
    assert status == 0
    assert "tumble" in out and "PASS" in out and "limit" in out
    # a limit below the noise, with the noise allowance off: fails; --strict makes it status 1
    args = ("validate", coeffs, h5, "--max-norm-mg", "0.001", "--max-reference-mg", "0.001",
            "--noise-factor", "0")
    status, out, _ = cli(*args)
    assert status == 0 and "FAIL" in out
    status, out, _ = cli(*args, "--strict", "--json")
    assert status == 1
    doc = json.loads(out)
    assert doc["overall"]["pass"] is False and doc["limits"]["max_norm_mg"] == 0.001


def test_raw_units_mismatch_is_exit_2(tmp_path: Path, cli) -> None:
    coeffs = tmp_path / "c.json"
    write_coefficients(good_calibration(raw_units="V"), coeffs)
    h5 = write_recording_file(tmp_path / "held.h5", [tumble(good_calibration(), seed=0)])
    status, out, err = cli("validate", coeffs, h5, "--json")
    assert status == 2 and out == ""
    assert err.startswith("calibfit: error:") and err.count("\n") == 1
    assert "held.h5" in err and "tumble" in err and "raw_units" in err


def test_extrapolated_temperature_flagged_and_warned(tmp_path: Path, cli) -> None:
    cal = good_calibration()  # fitted −10 … 60 °C
    coeffs = tmp_path / "c.json"
    write_coefficients(cal, coeffs)
    h5 = write_recording_file(tmp_path / "hot.h5", [tumble(cal, name="hot", temperature_c=75.0)])
    status, out, err = cli("validate", coeffs, h5, "--json")
    assert status == 0
    doc = json.loads(out)
    assert doc["recordings"]["hot"]["extrapolated"] is True
    assert "outside the fitted range" in err and doc["warnings"]
    with pytest.warns(ExtrapolationWarning):
        validate_windows(cal, collect_windows([tumble(cal, temperature_c=75.0)]))


def test_format_validation_lists_windows() -> None:
    cal = exact_cal(good_calibration())
    res = validate_windows(cal, collect_windows([tumble(cal, poses=POSES[:6])]))
    text = format_validation(res, windows=True)
    assert text.count("tumble[") == 6 and "overall: 6 windows, 6 distinct poses" in text


# ---------------------------------------------------------------- held out
def _windows(cal: Calibration, temps: tuple[float, ...] = (25.0,), seed: int = 0):
    recs = [tumble(cal, name=f"t{i}", temperature_c=t, seed=seed + i)
            for i, t in enumerate(temps)]
    return recs, collect_windows(recs)


def test_split_windows_rules() -> None:
    cal = exact_cal(good_calibration())
    _, wins = _windows(cal, (0.0, 25.0, 50.0))
    fit, held = split_windows(wins, HoldoutSpec(every=3))
    assert len(held) == 14 and len(fit) == 28
    assert held == tuple(wins[2::3])
    fit, held = split_windows(wins, HoldoutSpec(labels=(3, 7)))
    assert len(held) == 6 and {w.label for w in held} == {3, 7}
    fit, held = split_windows(wins, HoldoutSpec(temperatures=(50.0,)))
    assert {w.temperature_c for w in held} == {50.0} and len(fit) == 28
    _, held2 = split_windows(wins, HoldoutSpec(every=3, temperatures=(50.0,)))
    assert len(held2) == 14 + 14 - sum(1 for w in wins[2::3] if w.temperature_c == 50.0)
    with pytest.raises(CalibfitError, match="label 99"):
        split_windows(wins, HoldoutSpec(labels=(99,)))
    with pytest.raises(CalibfitError, match="matches no static window"):
        split_windows(wins, HoldoutSpec(temperatures=(85.0,)))
    with pytest.raises(CalibfitError, match="nothing is left"):
        split_windows(wins, HoldoutSpec(temperatures=(0.0, 25.0, 50.0)))
    with pytest.raises(CalibfitError, match="holdout-every"):
        HoldoutSpec(every=1)


def test_holdout_arguments_round_trip() -> None:
    p = argparse.ArgumentParser()
    add_holdout_arguments(p)
    assert holdout_from_args(p.parse_args([])) is None
    spec = holdout_from_args(p.parse_args(["--holdout-every", "4", "--holdout-labels", "3,7",
                                           "--holdout-temperatures", "45,85"]))
    assert spec == HoldoutSpec(every=4, labels=(3, 7), temperatures=(45.0, 85.0))
    with pytest.raises(SystemExit):
        p.parse_args(["--holdout-every", "1"])


def test_fit_with_holdout_reports_validation_of_held_windows() -> None:
    truth = exact_cal(good_calibration())
    recs = [tumble(truth, temperature_c=25.0, seed=7, sigma=2.0)]
    spec = HoldoutSpec(every=4)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        cal = fit_recordings(recs, FitOptions(mcmc=False, holdout=spec))
    ho = cal.fit["holdout"]
    assert ho["n_held_windows"] == 3 and ho["n_fit_windows"] == 11
    assert ho["spec"]["every"] == 4
    val = ho["validation"]
    rows = val["windows"]
    assert [r["label"] for r in rows] == [3, 7, 11]
    # the held windows are predicted within their noise plus the fit's stated uncertainty
    z2 = sum(r["norm_residual_mg"] ** 2 / r["expected_norm_mg"] ** 2 for r in rows)
    assert z2 < chi2_band(len(rows))[1]
    assert val["overall"]["pass"] is True


def test_fit_verb_holdout_options(tmp_path: Path, cli) -> None:
    from calibfit.cli.commands import fit as fit_cmd

    p = argparse.ArgumentParser()
    fit_cmd.add_arguments(p)
    if not any(a.dest == "holdout_every" for a in p._actions):
        pytest.skip("the fit verb has no held-out options in this build")
    truth = exact_cal(good_calibration())
    h5 = write_recording_file(tmp_path / "t.h5", [tumble(truth, seed=8)])
    out = tmp_path / "c.json"
    status, _, err = cli("fit", h5, "-o", out, "--no-mcmc", "--holdout-labels", "2,12")
    assert status == 0, err
    doc = json.loads(out.read_text())
    assert [r["label"] for r in doc["fit"]["holdout"]["validation"]["windows"]] == [2, 12]


# --------------------------------------------------------- cross-validation
def test_cross_validation_predicts_each_plateau() -> None:
    truth = exact_cal(good_calibration())
    terms = np.array(truth.terms)
    terms[:, 1:] = 0.0  # no temperature dependence: every fold must predict within noise
    truth = replace(truth, terms=terms)
    recs, wins = _windows(truth, (5.0, 25.0, 45.0), seed=20)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        cv = cross_validate_temperatures(wins, FitOptions(mcmc=False), sensor=recs[0],
                                         recordings=recs)
    assert [round(f.temperature_c) for f in cv.folds] == [5, 25, 45]
    rows = [w for f in cv.folds for w in f.validation.windows]
    assert all(f.error is None and f.n_held == 14 and f.n_fit == 28 for f in cv.folds)
    z2 = sum(w.norm_mg**2 / w.expected_norm_mg**2 for w in rows)
    assert z2 < chi2_band(len(rows))[1]
    text = format_cross_validation(cv)
    assert "5.0" in text and "45.0" in text and "all plateaus" in text
    assert json.dumps(cv.to_dict())


def test_cross_validation_needs_two_plateaus() -> None:
    truth = exact_cal(good_calibration())
    recs, wins = _windows(truth, (25.0,))
    with pytest.raises(CalibfitError, match="two plateaus"):
        cross_validate_temperatures(wins, sensor=recs[0])


def test_cross_validation_thermal_interior_plateaus() -> None:
    truth = exact_cal(good_calibration())
    terms = np.array(truth.terms)
    _, S, _ = model.unpack(model.coefficients_at(truth.terms, 25.0))
    terms[9:12, 1] = 0.5 * MG * np.abs(S)  # 0.5 mg/°C bias tempco, linear
    terms[9:12, 2:] = 0.0
    truth = replace(truth, terms=terms, valid_temperature_c=(-40.0, 85.0))
    temps = (-40.0, -15.0, 10.0, 35.0, 60.0, 85.0)
    recs, wins = _windows(truth, temps, seed=30)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        cv = cross_validate_temperatures(wins, FitOptions(mcmc=False), sensor=recs[0],
                                         recordings=recs)
    interior = [f for f in cv.folds if -40.0 < f.temperature_c < 85.0]
    assert len(interior) == 4
    for f in interior:
        assert f.validation is not None, f.error
        rows = f.validation.windows
        z2 = sum(w.norm_mg**2 / w.expected_norm_mg**2 for w in rows)
        assert z2 < chi2_band(len(rows))[1], (f.temperature_c, z2)


def test_sensor_frame_calibration_is_aligned_to_the_rig_for_reference_residuals() -> None:
    """A fit without orientation lives in the sensor-x-xy frame, not the rig's.

    Its reference residuals are taken after the best rotation onto the rig
    frame, so a good calibration passes; directly, the frame rotation
    (misalignment ~ 1e-2 rad ≈ 10 mg) would be counted as error.
    """
    import warnings as _w

    import data_synth
    from calibfit.app.pipeline import FitOptions, fit_recordings
    from calibfit.checks.validate import validate_recordings
    from calibfit.fit.tumble import TumbleOptions

    kw = {"unit_seed": 77, "bias_rw_mg": 0, "temperature_c": 25.0}
    fit_on = data_synth.make_scenario("rig26", seed=1, **kw)
    held = data_synth.make_scenario("rig26", seed=2, **kw)
    out = {}
    with _w.catch_warnings():
        _w.simplefilter("ignore")
        for orient in ("known", "unknown"):
            cal = fit_recordings(
                fit_on.recordings, FitOptions(tumble=TumbleOptions(orientation=orient))
            )
            out[orient] = validate_recordings(cal, held.recordings)
    aligned = out["unknown"]
    assert aligned.reference_alignment is not None and out["known"].reference_alignment is None
    assert aligned.passed
    # same data, same noise: aligned residuals are within the noise of the rig-frame ones
    exp = aligned.expected_reference_rms_mg
    assert abs(aligned.reference_rms_mg - out["known"].reference_rms_mg) < 3 * exp
    assert aligned.reference_rms_mg <= 3 * exp
    assert aligned.to_dict()["overall"]["reference_alignment"].startswith("the calibration")
