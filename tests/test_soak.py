"""Soak-only thermal calibration, true headlines and the validate table (issue 14, items 3–4).

Scenarios run with ``bias_rw_mg=0`` where a tolerance comes from the stated
uncertainty, so the window noise is the only error and a correct fit is within
4.5σ of the truth (the stated σ sits at the bound: see test_thermal); short
soaks (20 s settling, 8 s windows) keep the module at a few seconds.
"""

from __future__ import annotations

import dataclasses
import math
import re
import warnings

import numpy as np
import pytest

from calibfit.app.jobs import fit_summary
from calibfit.app.pipeline import FitOptions, collect_windows, fit_recordings
from calibfit.checks.validate import format_validation, validate_recordings, validate_windows
from calibfit.core import model
from calibfit.core.errors import CalibfitError, FitQualityWarning, IdentifiabilityError
from calibfit.core.options import ExportOptions, HoldoutSpec, ThermalOptions, TumbleOptions
from calibfit.fit.orientation import one_g_raw, single_orientation
from calibfit.io.coefficients import write_coefficients
from calibfit.io.hdf5 import write_hdf5
from calibfit.outputs.export import ardupilot, px4, render_checked
from calibfit.outputs.report import fit_report
from data_synth.scenarios import make_scenario

G_LOCAL = 9.8012
QUICK = {"soak_s": 20.0, "soak_window_s": 8.0, "bias_rw_mg": 0.0, "g_local": G_LOCAL}
NOMINAL = "M and S are left nominal"


def _no_reference(recs):
    return [dataclasses.replace(r, reference=None) for r in recs]


def _named(sc, name):
    return [r for r in sc.recordings if r.name == name]


@pytest.fixture(scope="module")
def soak_sc():
    return make_scenario("soak", seed=1, unit_seed=7, **QUICK)


@pytest.fixture(scope="module")
def bias_sc():
    return make_scenario("bias-soak", seed=1, unit_seed=7, **QUICK)


@pytest.fixture(scope="module")
def nominal(soak_sc):
    """The soak-only fit of a soak without reference rows (no base): nominal, relative."""
    with pytest.warns(FitQualityWarning, match=NOMINAL):
        cal = fit_recordings(_no_reference(soak_sc.recordings), FitOptions(mcmc=False))
    return cal


@pytest.fixture(scope="module")
def ramp():
    sc = make_scenario("thermal-ramp", seed=2, unit_seed=3, n_tumbles=4)
    windows = collect_windows(sc.recordings)
    with warnings.catch_warnings():
        warnings.simplefilter("error", FitQualityWarning)  # stage-1 bins: not the user's concern
        cal = fit_recordings(sc.recordings, FitOptions(mcmc=False))
    return sc, windows, cal


def _v(truth, a, t):
    """What a soak at specific force ``a`` reads at ``t``: B − S∘(M⁻¹·a) (B_D = 0)."""
    M, S, B = model.unpack(truth.values_at(t))
    return B - S * np.linalg.solve(M, a)


# ----------------------------------------------------------------------------- orientation
def test_orientation_is_judged_against_the_recording_s_own_1g(soak_sc, bias_sc) -> None:
    ws = collect_windows(_no_reference(soak_sc.recordings))
    one_g = one_g_raw(ws, "counts")
    s_z, b_z = soak_sc.truth.terms[8, 0], soak_sc.truth.terms[11, 0]  # the loaded axis, z
    assert one_g == pytest.approx(abs(s_z) * G_LOCAL, rel=0.05)  # |S|·g up to the bias (3.8 %)
    assert one_g == pytest.approx(abs(b_z + s_z * G_LOCAL), rel=0.01)  # v_z = B_z − S_z·(−g)
    assert single_orientation(ws, one_g)
    spread = float(np.median(np.ptp([w.mean for w in ws], axis=0)) / 2)  # the old estimate
    assert spread < 0.1 * one_g and not single_orientation(ws, spread)
    tumble = collect_windows(_no_reference(_named(bias_sc, "tumble")))
    assert not single_orientation(tumble, one_g_raw(tumble, "counts"))
    assert one_g_raw(ws, "m/s^2") == pytest.approx(G_LOCAL)


# ----------------------------------------------------------------------------- soak alone
def test_soak_alone_fits_the_relative_offset_curve(soak_sc, nominal) -> None:
    cal = nominal
    info = cal.fit["soak"]
    assert cal.fit["mode"] == "soak-only" and info["base"] == "nominal" and info["relative"]
    assert cal.frame == "sensor-x-xy" and cal.fit["grouping"] == "plateaus"
    assert any(NOMINAL in w for w in cal.fit["warnings"])
    t_ref = info["reference_temperature_c"]
    assert t_ref == 25.0
    assert np.all(cal.terms[:6] == 0) and np.all(cal.terms[6:9, 1:] == 0)
    ws = collect_windows(_no_reference(soak_sc.recordings))
    assert np.allclose(np.abs(cal.terms[6:9, 0]), one_g_raw(ws, "counts") / G_LOCAL)
    assert np.allclose(cal.values_at(t_ref)[9:12], 0.0, atol=1e-9)  # B(T_ref) = 0
    a = G_LOCAL * np.array([0.0, 0.0, -1.0])  # the soak lies level, z down
    for g in info["soak_groups"]:
        t = g["temperature_c"]
        if abs(t - t_ref) < 1:
            continue
        x = (np.array([t, t_ref]) - 25.0)[:, None] ** np.arange(4)
        dx = x[0] - x[1]
        want = _v(soak_sc.truth, a, t) - _v(soak_sc.truth, a, t_ref)
        got = cal.values_at(t)[9:12]
        for j, c in enumerate(range(9, 12)):
            sd = math.sqrt(dx @ cal.covariance[c * 4:c * 4 + 4, c * 4:c * 4 + 4] @ dx)
            assert abs(got[j] - want[j]) < 4.5 * sd, (t, j, got[j] - want[j], sd)


def test_soak_alone_with_bias_only_fits_nominal_and_names_what_is_missing(soak_sc,
                                                                          nominal) -> None:
    opts = FitOptions(mcmc=False, thermal=ThermalOptions(bias_only=True))
    with pytest.warns(FitQualityWarning) as rec:
        cal = fit_recordings(_no_reference(soak_sc.recordings), opts)
    msg = next(str(w.message) for w in rec if NOMINAL in str(w.message))
    assert "--base COEFFS.json" in msg and "--bias-only" in msg and "25.0 °C" in msg
    assert "too few poses" not in msg
    np.testing.assert_array_equal(cal.terms, nominal.terms)


def test_soak_with_a_base_file_is_bias_only_with_its_tumble(bias_sc, tmp_path) -> None:
    base = fit_recordings(_named(bias_sc, "tumble"))
    path = tmp_path / "base.json"
    write_coefficients(base, path)
    with warnings.catch_warnings():
        warnings.simplefilter("error", FitQualityWarning)  # nothing nominal, nothing misfit
        cal = fit_recordings(_named(bias_sc, "soak"),
                             FitOptions(mcmc=False, thermal=ThermalOptions(base=str(path))))
    assert cal.fit["soak"]["base"] == "file" and cal.fit["soak"]["base_file"] == "base.json"
    assert cal.frame == base.frame and not cal.fit["soak"]["relative"]
    np.testing.assert_allclose(cal.terms[:9], base.terms[:9])
    both = fit_recordings(bias_sc.recordings,
                          FitOptions(mcmc=False, thermal=ThermalOptions(bias_only=True)))
    np.testing.assert_allclose(cal.terms, both.terms, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(cal.std, both.std, rtol=1e-6, atol=1e-12)


def test_base_file_of_other_units_and_a_base_beside_a_tumble_are_refused(
        bias_sc, tmp_path, cli) -> None:
    base = fit_recordings(_named(bias_sc, "tumble"))
    other = tmp_path / "other.json"
    write_coefficients(dataclasses.replace(base, raw_units="m/s^2"), other)
    with pytest.raises(CalibfitError, match="raw_units is 'm/s\\^2' but the soak's is 'counts'"):
        fit_recordings(_named(bias_sc, "soak"),
                       FitOptions(mcmc=False, thermal=ThermalOptions(base=str(other))))
    good = tmp_path / "base.json"
    write_coefficients(base, good)
    h5 = tmp_path / "both.h5"
    write_hdf5(h5, bias_sc.recordings)
    status, _, err = cli("fit", h5, "--base", good, "-o", tmp_path / "c.json", "--no-mcmc")
    assert status == 2 and err.count("\n") == 1
    assert "--base" in err and "recording 'tumble' holds several orientations" in err
    assert not (tmp_path / "c.json").exists()
    status, _, err = cli("fit", h5, "--base", tmp_path / "nope.json", "-o", tmp_path / "c.json")
    assert status == 2 and "nope.json: no such file" in err  # checked before any work
    status, _, err = cli("fit", h5, "--base", good, "-o", good)
    assert status == 2 and "would overwrite an input" in err


def test_one_orientation_at_one_temperature_is_refused_with_advice() -> None:
    sc = make_scenario("soak", seed=1, unit_seed=7, temperatures=(25.0,), **QUICK)
    with pytest.raises(IdentifiabilityError, match=r"single orientation at one temperature "
                       r"\(25\.0 °C\): M, S and B need a tumble.*offset curve"):
        fit_recordings(sc.recordings, FitOptions(mcmc=False))
    two = make_scenario("soak", seed=1, unit_seed=7, temperatures=(0.0, 40.0), **QUICK)
    with pytest.raises(IdentifiabilityError, match="and --no-thermal asks for constant"):
        fit_recordings(two.recordings, FitOptions(thermal=ThermalOptions(enabled=False)))


def test_ramp_soak_beside_a_tumble_is_binned_not_ignored() -> None:
    sc = make_scenario("bias-soak", seed=1, unit_seed=7, soak_ramp_window_s=10.0, **QUICK)
    with pytest.raises(IdentifiabilityError, match=r"single orientation through .* Use "
                       r"--bias-only with a base tumble"):
        fit_recordings(sc.recordings, FitOptions(mcmc=False))
    cal = fit_recordings(sc.recordings,
                         FitOptions(mcmc=False, thermal=ThermalOptions(bias_only=True)))
    fit = cal.fit
    assert fit["mode"] == "bias-only" and fit["estimate"] == "two-stage"
    assert fit["grouping"] == "bins" and fit["n_temperatures"] >= 10
    noise = fit["residuals"]["noise_mg_rms"]
    assert fit["norm_residual_mg_rms"] < 3 * noise  # the final model, soak windows included
    assert fit["residuals"]["recordings"]["soak"]["windows"] > 50


def test_bias_only_reports_the_soak_windows_residuals_and_warns(bias_sc) -> None:
    """Offsets that jump between plateaus (hysteresis-like) show in the headline and a warning."""
    soak = _named(bias_sc, "soak")[0]
    raw = soak.raw.astype(float).copy()
    labels = np.flatnonzero(np.diff(np.r_[-1, soak.pose]) != 0)  # run starts
    runs = [i for i in labels if soak.pose[i] == 0]
    for k, start in enumerate(runs):  # ±1 count (≈ 0.5 mg) on alternate plateaus
        stop = start + int(np.argmax(soak.pose[start:] != 0)) or raw.shape[0]
        raw[start:stop, 2] += 1.0 if k % 2 else -1.0
    bumped = dataclasses.replace(soak, raw=raw)
    recs = [*_named(bias_sc, "tumble"), bumped]
    with pytest.warns(FitQualityWarning, match="corrected output is not the same at every "
                      "temperature.*thermal hysteresis"):
        cal = fit_recordings(recs, FitOptions(mcmc=False,
                                              thermal=ThermalOptions(bias_only=True)))
    rows = cal.fit["residuals"]["recordings"]
    assert rows["soak"]["norm_residual_mg_rms"] > 0.25 > 3 * rows["tumble"]["norm_residual_mg_rms"]
    assert cal.fit["norm_residual_mg_rms"] > cal.fit["stage1_norm_residual_mg_rms"]
    line = fit_summary(cal, "c.json")
    assert f"norm residual {cal.fit['norm_residual_mg_rms']:.3g} mg RMS" in line
    assert "warning(s)" in line


# ----------------------------------------------------------------------------- headlines
def test_ramp_headline_is_the_final_model_on_every_window(ramp) -> None:
    _sc, windows, cal = ramp
    fit = cal.fit
    v = validate_windows(cal, windows)
    assert fit["windows_used"] == len(windows)  # the stage-1 bins drop nothing
    assert fit["norm_residual_mg_rms"] == pytest.approx(v.norm_rms_mg, rel=0.05)
    assert fit["norm_residual_mg_rms"] < 2 * fit["residuals"]["noise_mg_rms"]
    assert fit["stage1_norm_residual_mg_rms"] > 5 * fit["norm_residual_mg_rms"]
    assert fit["stage1_warnings"] and not any("χ²" in w for w in fit["warnings"])


def test_validate_counts_windows_and_poses_and_bins_a_ramp(ramp) -> None:
    _sc, windows, cal = ramp
    res = validate_windows(cal, windows)
    (rec,) = res.recordings
    assert rec.windows == len(windows) == 4 * 18 and rec.poses == 18 and res.poses == 18
    temps = res.temperatures
    assert len(temps) >= 8
    assert all(t.high_c - t.low_c <= 10.0 for t in temps)
    assert sum(t.windows for t in temps) == len(windows)
    doc = res.to_dict()
    assert doc["overall"]["windows"] == len(windows) and doc["overall"]["poses"] == 18
    text = format_validation(res)
    assert f"overall: {len(windows)} windows, 18 distinct poses" in text


def test_relative_calibration_is_validated_about_its_own_level(nominal) -> None:
    held = make_scenario("soak", seed=2, unit_seed=7, **QUICK)
    with pytest.warns(Warning, match="the calibration is relative"):
        res = validate_recordings(nominal, _no_reference(held.recordings))
    assert res.passed and math.isnan(res.reference_rms_mg)
    assert res.norm_rms_mg < 3 * res.expected_norm_rms_mg
    assert abs(sum(w.norm_mg for w in res.windows)) < 1e-9  # about the recording's level


def test_held_out_windows_of_a_relative_fit_are_judged_against_its_level(soak_sc) -> None:
    opts = FitOptions(mcmc=False, holdout=HoldoutSpec(temperatures=(45.0,)))
    with pytest.warns(Warning, match="the calibration is relative"):
        cal = fit_recordings(_no_reference(soak_sc.recordings), opts)
    val = cal.fit["holdout"]["validation"]["overall"]
    assert val["windows"] == 1 and val["reference_alignment"] is None
    # one window is still a test: against the level of the fitted windows, not its own
    assert 0 < val["norm_residual_mg_rms"] < 3 * val["expected_norm_residual_mg_rms"]
    assert val["pass"]


def test_unknown_orientation_chi2_names_only_its_causes() -> None:
    sc = make_scenario("hand18", seed=4, bumped_hold=5, bump_mg=20.0)
    with pytest.warns(FitQualityWarning) as rec:
        fit_recordings(sc.recordings, FitOptions(tumble=TumbleOptions(drop_outliers=False)))
    (msg,) = [str(w.message) for w in rec if "far above the noise" in str(w.message)]
    assert "colored noise" in msg and "scale nonlinearity" in msg and "bumped" in msg
    assert "trusted as exact orientations" not in msg
    sc = make_scenario("hand-faces6-trusted", seed=4)
    with pytest.warns(FitQualityWarning, match="trusted as exact orientations"):
        fit_recordings(sc.recordings)


# ----------------------------------------------------------------------------- exports
def test_soak_only_fit_exports_to_px4_and_ardupilot(nominal) -> None:
    """A relative fit writes the thermal block alone: the vehicle's own CAL_ACC*/INS_ACC* stay."""
    k = 2048 / 9.80665
    opts = ExportOptions(nominal_scale=k, tc_enable=True, device_id=2490378)
    text, notes, loss = render_checked(nominal, "px4", opts)
    p = px4.parse(text)
    assert not [n for n in p if n.startswith("CAL_")]
    assert p["TC_A_ENABLE"] == 1 and p["TC_A0_TREF"] == 25 and p["TC_A0_ID"] == 2490378
    for j in range(3):
        assert p[f"TC_A0_X0_{j}"] == 0  # B(T_ref) = 0 at T_ref = 25 °C
        for pw in (1, 2, 3):
            assert p[f"TC_A0_X{pw}_{j}"] == pytest.approx(nominal.terms[9 + j, pw] / k,
                                                          rel=1e-6)
    assert any("vehicle keeps its own accelerometer" in n for n in notes)
    # only PX4's 1 °C republish band is lost: at most the drift over 1 °C at the range's ends
    t = np.linspace(*nominal.valid_temperature_c, 200)
    slope = max(np.linalg.norm(nominal.values_at(x + 1)[9:12] - nominal.values_at(x)[9:12])
                for x in t[:-1]) / k / 9.80665e-3
    assert 0 < loss.worst_mg <= slope * 1.001
    text, notes, loss = render_checked(nominal, "ardupilot", ExportOptions(nominal_scale=k))
    a = ardupilot.parse(text)
    assert a["INS_TCAL1_ENABLE"] == 1 and not [n for n in a if n.startswith("INS_ACC")]
    assert loss.worst_mg < 1e-3  # the cubic goes over whole (float32 rounding only)


def test_report_marks_nominal_terms_and_shows_the_final_residual(nominal) -> None:
    text = fit_report(nominal)
    assert "S_Z.0   = " in text and "(nominal, not calibrated: soak-only fit)" in text
    assert "uncertainty could not be estimated" not in text
    assert re.search(rf"RMS norm residual \(mg\) +=\s{nominal.fit['norm_residual_mg_rms']:.4g}\n",
                     text)
