"""Thermal hysteresis modelled: a bias offset between heating and cooling (issue 14).

``data_synth``'s ``thermal-hysteresis`` unit reads ``+h/2`` along a fixed
direction on the heating branch and ``−h/2`` on the cooling one (h = 2 mg),
nine plateaus −20→80→−20 °C, an 18-pose rig tumble at each; its first
plateau is on the heating branch, which the temperatures cannot tell.
"""

from __future__ import annotations

import dataclasses
import json
import warnings

import numpy as np
import pytest

from calibfit.app.pipeline import FitOptions, collect_windows, fit_recordings
from calibfit.checks.branches import branch_offset, held_out_branches
from calibfit.checks.residuals import window_accel
from calibfit.checks.validate import validate_windows
from calibfit.core import model, stats
from calibfit.core.errors import CalibfitError
from calibfit.core.gravity import MG
from calibfit.core.options import ThermalOptions
from calibfit.fit.hysteresis_model import label_windows, pooled_offset, to_midline
from calibfit.fit.thermal_check import Hysteresis
from calibfit.io.coefficients import read_coefficients, write_coefficients
from data_synth import make_scenario

H_MG = 2.0  # the scenario's branch difference


def _fit(seed: int = 11, **thermal):
    sc = make_scenario("thermal-hysteresis", seed=seed, unit_seed=seed, bias_rw_mg=0.0)
    with warnings.catch_warnings(record=True) as rec:
        warnings.simplefilter("always")
        cal = fit_recordings(sc.recordings, FitOptions(
            progress=False, mcmc=False, seed=seed,
            thermal=ThermalOptions(samples=None, **thermal)))
    return sc, cal, [str(w.message) for w in rec]


@pytest.fixture(scope="module")
def modelled():
    return _fit()


@pytest.fixture(scope="module")
def not_modelled():
    return _fit(hysteresis="off")


def test_the_offset_is_modelled_and_measured(modelled) -> None:
    _, cal, msgs = modelled
    hy = cal.fit["hysteresis"]
    d = np.asarray(hy["h_mg_xyz"])
    sd = np.asarray(hy["h_mg_xyz_std"])
    # |h| from 90 heating and 72 cooling windows: within 4 σ of the simulated 2 mg
    assert abs(hy["h_mg"] - H_MG) < 4 * float(np.linalg.norm(sd)), hy
    assert hy["heating_windows"] == 90 and hy["cooling_windows"] == 72
    # the first plateau (before any turn) is heating in the simulation: found from the data
    assert [r["branch"] for r in hy["inferred"]] == ["heating"]
    assert hy["check_after"]["flagged"] == 0
    assert hy["consistency"]["p_value"] > 1e-3  # one constant offset explains every group
    # the branches no longer need an extra scatter: τ off in every stage-1 group
    assert not any(s["on"] for s in cal.fit["extra_scatter"]["stage1"])
    note = [m for m in msgs if "modelled as a bias offset between the branches" in m]
    assert len(note) == 1 and "mid-line" in note[0] and "took the heating branch" in note[0]
    assert not any("residuals sit far above the noise" in m for m in msgs), msgs
    # the headline is the model with its branches; the mid-line alone is the larger figure
    assert cal.fit["norm_residual_mg_rms"] < 0.2 < hy["midline_norm_residual_mg_rms"]
    assert np.all(np.isfinite(d))


def test_the_midline_is_the_truth_within_the_stated_uncertainty(modelled) -> None:
    """C(T) at each plateau against the unit's true coefficients: |error| ≤ 4σ."""
    sc, cal, _ = modelled
    cov = np.asarray(cal.covariance)
    worst = 0.0
    for t in (-20.0, 5.0, 30.0, 55.0, 80.0):
        p = np.vander([t - model.REFERENCE_TEMPERATURE_C], 4, increasing=True)[0]
        for c in range(12):
            sl = slice(4 * c, 4 * c + 4)
            sd = float(np.sqrt(p @ cov[sl, sl] @ p))
            if sd > 0:
                worst = max(worst, abs((cal.terms[c] - sc.truth.terms[c]) @ p) / sd)
    assert worst < 4.0


def test_the_offset_uncertainty_is_carried_into_the_terms(modelled, monkeypatch) -> None:
    """The 80 °C plateau is heating only: its mid-line bias is its value less h/2, so the
    cubic's value there gains var(h)/4 times the square of its leverage (≈ 0.97 for the
    end of five plateaus: 1 − 1/70 with equal weights), and nowhere much else."""
    from calibfit.fit import hysteresis_model  # the step replaced below

    _, cal, _ = modelled
    monkeypatch.setattr(hysteresis_model, "with_offset_uncertainty",
                        lambda fit, *_a, **_k: fit)
    _, bare, _ = _fit()
    cov_h = np.asarray(cal.fit["hysteresis"]["h_cov_raw"])
    for t, low, high in ((80.0, 0.8, 1.1), (30.0, -0.05, 0.1)):
        p = np.vander([t - model.REFERENCE_TEMPERATURE_C], 4, increasing=True)[0]
        for j in range(3):
            sl = slice(4 * (9 + j), 4 * (10 + j))
            added = float(p @ (np.asarray(cal.covariance) - np.asarray(bare.covariance))[sl, sl]
                          @ p)
            assert low < added / (cov_h[j, j] / 4) < high, (t, j, added, cov_h[j, j])


def test_validate_expects_the_branch_offset(modelled) -> None:
    """Held-out: a fresh session of the same unit; residuals about the branch offset ~ χ²(3)."""
    _, cal, _ = modelled
    held = make_scenario("thermal-hysteresis", seed=511, unit_seed=11, bias_rw_mg=0.0)
    windows = collect_windows(held.recordings)
    labels = held_out_branches(cal, windows)
    assert labels is not None and np.all(labels != 0)
    d2 = []
    for w, b in zip(windows, labels, strict=True):
        a, c, _ = window_accel(cal, w, None)
        mu, cmu = branch_offset(cal, w, b)
        e = a - w.g_local * w.reference - mu
        d2.append(float(e @ np.linalg.solve(c + cmu, e)))
    d2 = np.asarray(d2)
    # χ²(3): half below its median 2.366 (162 windows: ±0.039, so 0.35–0.65 is ±3.8σ); a
    # two-valued error judged as Gaussian puts nearly all on one side
    below = float(np.mean(d2 <= float(stats.chi2_ppf(0.5, 3))))
    assert 0.35 < below < 0.65, below
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = validate_windows(cal, windows)
    rows = res.to_dict()["windows"]
    assert {r["branch"] for r in rows} == {"heating", "cooling"}
    assert any("models thermal hysteresis" in m for m in res.warnings)
    # the expected RMS now holds the ±h/2 offset: observed over expected near 1
    assert 0.85 < res.reference_rms_mg / res.expected_reference_rms_mg < 1.15
    assert res.passed and res.to_dict()["hysteresis"]["overall"]["pass"]
    about = res.to_dict()["hysteresis"]["overall"]
    assert 0.85 < about["reference_residual_mg_rms"] / about[
        "expected_reference_residual_mg_rms"] < 1.15
    # the same unit judged with the offset's sign wrong: off the branches, and it fails
    fit = dict(cal.fit)
    fit["hysteresis"] = {**fit["hysteresis"], "h_raw": [-x for x in fit["hysteresis"]["h_raw"]]}
    wrong = dataclasses.replace(cal, fit=fit)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        bad = validate_windows(wrong, windows)
    assert not bad.passed
    assert any("off the branches the calibration's hysteresis predicts" in m
               for m in bad.warnings)


def test_off_keeps_the_extra_scatter(not_modelled) -> None:
    _, cal, msgs = not_modelled
    assert "hysteresis" not in cal.fit
    assert any(s["on"] for s in cal.fit["extra_scatter"]["stage1"])
    assert any("the extra scatter carries it" in m for m in msgs)
    held = make_scenario("thermal-hysteresis", seed=511, unit_seed=11, bias_rw_mg=0.0)
    assert held_out_branches(cal, collect_windows(held.recordings)) is None


def test_nothing_changes_without_hysteresis() -> None:
    """White plateaus: the branch test passes, so 'auto' fits exactly what 'off' fits."""
    sc = make_scenario("thermal-hysteresis", seed=3, unit_seed=3, bias_rw_mg=0.0,
                       hysteresis_mg=0.0)
    cals = []
    for mode in ("auto", "off"):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            cals.append(fit_recordings(sc.recordings, FitOptions(
                progress=False, mcmc=False, seed=3,
                thermal=ThermalOptions(samples=None, hysteresis=mode))))
    assert "hysteresis" not in cals[0].fit
    assert np.array_equal(cals[0].terms, cals[1].terms)
    assert np.array_equal(cals[0].covariance, cals[1].covariance)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        on = fit_recordings(sc.recordings, FitOptions(
            progress=False, mcmc=False, seed=3,
            thermal=ThermalOptions(samples=None, hysteresis="on")))
    hy = on.fit["hysteresis"]  # 'on' models it anyway: an offset of 0 within its error
    h, cov = np.asarray(hy["h_raw"]), np.asarray(hy["h_cov_raw"])
    assert float(h @ np.linalg.solve(cov, h)) < float(stats.chi2_ppf(0.999, 3))


def test_bias_only_soak_offset_is_modelled(tmp_path) -> None:
    """Base tumble + soak: the tumble's branch cannot be told (its own bias absorbs the
    shift), so it stays unknown and its ±h/2 is in the uncertainty of B(25 °C)."""
    for seed in (1, 2, 3, 4, 5):
        sc = make_scenario("bias-soak", seed=seed, unit_seed=seed, bias_rw_mg=0.0,
                           hysteresis_mg=3.0,
                           temperatures=(-20.0, 10.0, 40.0, 70.0, 40.0, 10.0, -20.0))
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            cal = fit_recordings(sc.recordings, FitOptions(
                progress=False, mcmc=False, seed=seed,
                thermal=ThermalOptions(bias_only=True, samples=None)))
        hy = cal.fit["hysteresis"]
        assert abs(hy["h_mg"] - 3.0) < 4 * float(np.linalg.norm(hy["h_mg_xyz_std"])), hy
        assert hy["check_after"]["flagged"] == 0
        assert "unknown" in [r["branch"] for r in hy["inferred"]]
        # the mid-line at 25 °C against the truth's (which is the simulated mid-line)
        b_est, b_true = cal.terms[9:12, 0], sc.truth.terms[9:12, 0]
        sd = np.sqrt(np.diag(np.asarray(cal.covariance))[[36, 40, 44]])
        assert np.all(np.abs(b_est - b_true) < 4 * sd), (seed, (b_est - b_true) / sd)
    write_coefficients(cal, tmp_path / "c.json")  # and the coefficient file holds it
    back = read_coefficients(tmp_path / "c.json")
    assert back.fit["hysteresis"]["h_raw"] == pytest.approx(hy["h_raw"])
    assert json.loads((tmp_path / "c.json").read_text())["fit"]["hysteresis"]["modelled"]


def test_pooled_offset_weights_and_scales() -> None:
    a = Hysteresis(np.array([1.0, 0.0, 0.0]), np.eye(3) * 0.01, 1.0, 0.0, 5, 5)
    b = Hysteresis(np.array([1.2, 0.0, 0.0]), np.eye(3) * 0.04, 1.0, 0.0, 5, 5)
    h, cov, cons = pooled_offset([a, b])
    assert h[0] == pytest.approx((1.0 / 0.01 + 1.2 / 0.04) / (1 / 0.01 + 1 / 0.04))
    assert cons["dof"] == 3 and cons["chi2"] == pytest.approx(0.2**2 / 0.05)
    assert cov[0, 0] == pytest.approx(1 / (1 / 0.01 + 1 / 0.04))  # consistent: no scaling
    far = Hysteresis(np.array([3.0, 0.0, 0.0]), np.eye(3) * 0.01, 1.0, 0.0, 5, 5)
    _, cov2, cons2 = pooled_offset([a, far])
    assert cons2["p_value"] < 1e-6
    assert cov2[0, 0] == pytest.approx(0.005 * cons2["chi2"] / 3)  # Birge ratio


def test_first_windows_take_the_branch_their_residuals_favour(modelled) -> None:
    sc, cal, _ = modelled
    windows = collect_windows(sc.recordings)
    h = np.asarray(cal.fit["hysteresis"]["h_raw"])
    labels, rows, undetermined = label_windows(windows, np.asarray(cal.terms), h, True)
    assert not undetermined
    assert rows[0]["branch"] == "heating" and rows[0]["delta_chi2"] > 100
    moved = to_midline(windows, labels, h)
    i = int(np.flatnonzero(labels > 0)[0])
    assert np.allclose(moved[i].mean, windows[i].mean - 0.5 * h)
    # flipping h flips the inference
    flipped, rows2, _ = label_windows(windows, np.asarray(cal.terms), -h, True)
    changed = flipped != labels
    assert rows2[0]["branch"] == "cooling" and int(changed.sum()) == rows[0]["windows"]
    assert np.array_equal(flipped[changed], -labels[changed])


def test_an_unknown_mode_is_refused() -> None:
    with pytest.raises(CalibfitError, match="auto, on, off"):
        ThermalOptions(hysteresis="model")


def test_offset_is_in_specific_force_units(modelled) -> None:
    """``h_mg_xyz`` is ``−K·h`` in mg: the same as the residual a heating window shows."""
    _, cal, _ = modelled
    hy = cal.fit["hysteresis"]
    M, S, _ = model.unpack(model.coefficients_at(cal.terms, 25.0))
    d = -model.k_from_ms(M, S) @ np.asarray(hy["h_raw"]) / MG
    assert np.allclose(d, hy["h_mg_xyz"])


def test_exports_without_fit_say_what_the_midline_leaves(modelled, tmp_path) -> None:
    from calibfit.outputs.export import export_calibration  # the export front end

    _, cal, _ = modelled
    with warnings.catch_warnings(record=True) as rec:
        warnings.simplefilter("always")
        csv = export_calibration(cal, "csv", tmp_path / "c.csv")
        js = export_calibration(cal, "json", tmp_path / "c.json")
    assert any("mid-line between the heating and cooling branches" in n for n in csv.notes)
    assert not any("hysteresis" in n for n in js.notes)  # the contract file keeps fit.hysteresis
    assert any("models thermal hysteresis" in str(w.message) for w in rec)


def test_report_row_names_the_offset(modelled) -> None:
    from calibfit.outputs.report._format import hysteresis_text, stat_lines  # the formatter

    _, cal, _ = modelled
    text = hysteresis_text(cal.fit["hysteresis"])
    assert text is not None and text.startswith("heating − cooling 2.0") and "mid-line" in text
    assert ("thermal hysteresis (modelled)", text) in stat_lines(cal.fit)
    assert hysteresis_text(None) is None


def test_unknown_orientation_models_the_same_offset() -> None:
    """Norm residuals (hand-placed poses): the same 2 mg, the first plateau heating."""
    from calibfit.core.options import TumbleOptions  # only this test fits by the norm

    sc = make_scenario("thermal-hysteresis", seed=11, unit_seed=11, bias_rw_mg=0.0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        cal = fit_recordings(sc.recordings, FitOptions(
            progress=False, mcmc=False, seed=11, thermal=ThermalOptions(samples=None),
            tumble=TumbleOptions(orientation="unknown")))
    hy = cal.fit["hysteresis"]
    assert cal.frame == "sensor-x-xy"
    assert abs(hy["h_mg"] - H_MG) < 4 * float(np.linalg.norm(hy["h_mg_xyz_std"])), hy
    assert [r["branch"] for r in hy["inferred"]] == ["heating"]
    assert hy["check_after"]["flagged"] == 0
    held = make_scenario("thermal-hysteresis", seed=511, unit_seed=11, bias_rw_mg=0.0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = validate_windows(cal, collect_windows(held.recordings))
    # 162 norm residuals: the observed RMS over the expected within ±15 % (about 4σ)
    assert 0.85 < res.norm_rms_mg / res.expected_norm_rms_mg < 1.15


def test_a_ramp_up_and_down_models_the_offset_in_the_joint_fit() -> None:
    """Two ramps of one unit, up then down (joint fit): the offset, and the first windows."""
    import dataclasses  # a second recording that follows the first

    kw = {"unit_seed": 21, "bias_rw_mg": 0.0, "hysteresis_mg": H_MG, "n_tumbles": 4}
    up = make_scenario("thermal-ramp", seed=21, ramp_c=(0.0, 60.0), **kw)
    down = make_scenario("thermal-ramp", seed=22, ramp_c=(60.0, 0.0), **kw)
    r0 = up.recordings[0]
    r1 = dataclasses.replace(down.recordings[0], name="ramp_down",
                             time=down.recordings[0].time + r0.time[-1] + 10.0)
    cals = {}
    for mode in ("auto", "off"):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            cals[mode] = fit_recordings([r0, r1], FitOptions(
                progress=False, mcmc=False, seed=1,
                thermal=ThermalOptions(samples=None, hysteresis=mode)))
    cal = cals["auto"]
    hy = cal.fit["hysteresis"]
    assert cal.fit["estimate"] == "joint"
    assert abs(hy["h_mg"] - H_MG) < 4 * float(np.linalg.norm(hy["h_mg_xyz_std"])), hy
    assert hy["check_after"]["flagged"] == 0
    assert all(r["branch"] == "heating" for r in hy["inferred"] if r["recording"] == "ramp")
    # what is left once the branches are modelled is a fraction of the scatter without it
    tau = [c.fit["extra_scatter"]["joint"]["tau_mg"] for c in (cal, cals["off"])]
    assert tau[0] < 0.3 * tau[1], tau


def test_a_soak_alone_models_the_offset_about_its_own_level() -> None:
    """Soak-only (nominal M and S, a relative fit): the offset, and validate about the level."""
    temps = (-20.0, 10.0, 40.0, 70.0, 40.0, 10.0, -20.0)
    sc = make_scenario("soak", seed=5, unit_seed=5, bias_rw_mg=0.0, hysteresis_mg=3.0,
                       temperatures=temps)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        cal = fit_recordings(sc.recordings, FitOptions(
            progress=False, mcmc=False, seed=5, thermal=ThermalOptions(samples=None)))
    assert cal.fit["soak"]["relative"]
    hy = cal.fit["hysteresis"]
    assert abs(hy["h_mg"] - 3.0) < 4 * float(np.linalg.norm(hy["h_mg_xyz_std"])), hy
    assert [r["branch"] for r in hy["inferred"]] == ["heating"]
    held = make_scenario("soak", seed=505, unit_seed=5, bias_rw_mg=0.0, hysteresis_mg=3.0,
                         temperatures=temps)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = validate_windows(cal, collect_windows(held.recordings))
    assert {r["branch"] for r in res.to_dict()["windows"]} == {"heating", "cooling"}
    # seven windows: the observed RMS over the expected within a factor 2 either way
    # (a sampling spread of about 1/√14 ≈ 0.27 on the ratio); scatter alone gave 0.48
    assert 0.5 < res.norm_rms_mg / res.expected_norm_rms_mg < 2.0


def test_a_midline_that_cannot_be_fitted_keeps_the_first_fit(monkeypatch) -> None:
    from calibfit.core.errors import IdentifiabilityError  # what a refit may raise
    from calibfit.fit import thermal  # the front end whose refit is replaced

    def refuse(*_a, **_k):
        raise IdentifiabilityError("too few poses in a group")

    monkeypatch.setattr(thermal, "model_branches", refuse)
    _, cal, msgs = _fit()
    assert "hysteresis" not in cal.fit
    assert any("offset could not be modelled (too few poses in a group)" in m for m in msgs)
    assert any(s["on"] for s in cal.fit["extra_scatter"]["stage1"])  # the scatter carries it
