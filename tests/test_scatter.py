"""Model error as part of the model: the extra scatter τ (REML), its uses, and the thermal check.

Tolerances come from the estimators' own sampling error: the REML standard
error of τ² (from the curvature of the criterion), the Cramér–Rao bound of
the coefficients, binomial bounds for coverage.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from test_tumble import G0, crlb_std, dirs26, draw_unit, make_windows

from calibfit.app.pipeline import FitOptions, collect_windows, fit_recordings
from calibfit.checks.residuals import window_accel, window_residual
from calibfit.core.errors import CalibfitWarning, FitQualityWarning
from calibfit.core.options import ThermalOptions, TumbleOptions
from calibfit.core.options.fitting import SCATTERS
from calibfit.core.options.table import Choice
from calibfit.fit.scatter import reml_tau2
from calibfit.fit.thermal_check import branches, poly_check
from calibfit.fit.tumble import fit_tumble
from data_synth import make_scenario

Z95 = 1.959963984540054
CHI2_3_95 = 7.814727903251178


def _toy(rng: np.random.Generator, tau: float, W: int = 300, P: int = 12):
    """A linear model with three equations per window, noise V_w and an isotropic scatter τ."""
    J = rng.normal(size=(W, 3, P))
    sig = rng.uniform(0.5, 2.0, W)
    V = sig[:, None, None] ** 2 * np.eye(3)[None]
    e = (J @ rng.normal(size=P) + sig[:, None] * rng.normal(size=(W, 3))
         + tau * rng.normal(size=(W, 3)))
    return e, J, V, np.broadcast_to(np.eye(3), V.shape)


def test_reml_recovers_a_known_tau_within_its_standard_error() -> None:
    """Monte Carlo of the estimator: unbiased within its sampling error, and its std honest."""
    rng = np.random.default_rng(1)
    tau = 1.5
    z = []
    for _ in range(30):
        est = reml_tau2(*_toy(rng, tau))
        assert est.tau2 > 0 and np.isfinite(est.tau2_std)
        z.append((est.tau2 - tau**2) / est.tau2_std)
    z = np.array(z)
    # mean of 30 standard normals: |mean| < 3/√30; their spread within a χ² band
    assert abs(z.mean()) < 3 / np.sqrt(len(z)), z
    assert 0.6 < z.std(ddof=1) < 1.5, z


def test_reml_gives_no_scatter_on_white_noise() -> None:
    rng = np.random.default_rng(2)
    taus = np.array([reml_tau2(*_toy(rng, 0.0)).tau for _ in range(20)])
    # τ² is 0 or of the order of its sampling error (≈ √(2/(3W))·σ² ≈ 0.05·σ², σ ≈ 1.25)
    assert np.all(taus < 0.5), taus
    assert np.mean(taus == 0) > 0.2  # the boundary: about half the time exactly 0


def test_auto_changes_nothing_on_white_noise() -> None:
    rng = np.random.default_rng(3)
    truth = draw_unit(rng)
    ws = make_windows(truth, dirs26(), rng, known=True)
    auto = fit_tumble(ws)
    off = fit_tumble(ws, TumbleOptions(extra_scatter="off"))
    assert not auto.extra_scatter["on"] and "passes" in auto.extra_scatter["reason"]
    np.testing.assert_array_equal(auto.values, off.values)
    np.testing.assert_array_equal(auto.covariance, off.covariance)
    on = fit_tumble(ws, TumbleOptions(extra_scatter="on"))
    crlb = crlb_std(truth, dirs26(), known=True)
    # forced on, τ is at most of the noise's order and moves nothing beyond a fifth of the CRLB
    assert on.extra_scatter["tau_mg"] < 0.2 and on.extra_scatter["tilt_mg"] < 0.2
    assert np.all(np.abs(on.values - off.values) < 0.2 * crlb)


def _tilted(dirs: np.ndarray, deg: float, rng: np.random.Generator) -> np.ndarray:
    """Each direction off by a random rotation with per-axis std ``deg`` (degrees)."""
    out = []
    for r in dirs:
        w = rng.normal(0.0, np.radians(deg), 3)
        w -= (w @ r) * r  # the part of the rotation that tilts r
        ang = np.linalg.norm(w)
        k = w / ang
        out.append(r * np.cos(ang) + np.cross(k, r) * np.sin(ang))
    return np.array(out)


def test_tilt_scatter_is_told_from_an_isotropic_one() -> None:
    """A rig whose poses are off by a small random tilt: τ_t ≈ g·σ_θ, τ ≈ 0, within 4 std."""
    rng = np.random.default_rng(4)
    truth = draw_unit(rng)
    nominal = np.vstack([dirs26()] * 3)  # three tumbles of the rig, 78 holds
    sigma_deg = 0.05
    ws = make_windows(truth, _tilted(nominal, sigma_deg, rng), rng, known=True,
                      reference=nominal)
    with pytest.warns(FitQualityWarning, match="orientation scatter"):
        fit = fit_tumble(ws)
    sc = fit.extra_scatter
    true_mg = G0 * np.radians(sigma_deg) / 9.80665e-3  # g·σ_θ in mg
    assert sc["on"] and abs(sc["tilt_mg"] - true_mg) < 4 * sc["tilt_mg_std"], sc
    assert sc["tau_mg"] < 0.25 * sc["tilt_mg"], sc


def test_coverage_smoke_under_pose_jitter() -> None:
    """40 units of an 18-pose rig with 0.1° pose jitter: intervals and validate cover ≈ 95 %."""
    cover, valid = [], []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", CalibfitWarning)
        for u in range(40):
            kw = {"bias_rw_mg": 0.0, "jitter_deg": 0.1, "temperature_c": 25.0}
            sc = make_scenario("rig18", seed=900 + u, unit_seed=900 + u, **kw)
            held = make_scenario("rig18", seed=50_900 + u, unit_seed=900 + u, **kw)
            cal = fit_recordings(sc.recordings, FitOptions(progress=False))
            assert cal.fit["extra_scatter"]["on"]
            est, sd, truth = cal.terms[:, 0], cal.std[:, 0], sc.truth_at()
            cover.extend(np.abs(est - truth) <= Z95 * sd)
            for w in collect_windows(held.recordings):  # validate's covariance of the residual
                accel, cov, _ = window_accel(cal, w, None)
                d = accel - w.g_local * w.reference
                valid.append(d @ np.linalg.solve(cov, d) <= CHI2_3_95)
    # 480 (correlated) intervals and 720 held-out windows: wide binomial bands around 95 %
    assert 0.90 <= np.mean(cover) <= 0.99, np.mean(cover)
    assert 0.88 <= np.mean(valid) <= 0.995, np.mean(valid)


def test_validate_expectation_includes_the_scatter() -> None:
    kw = {"bias_rw_mg": 0.0, "jitter_deg": 0.2, "temperature_c": 25.0}
    sc = make_scenario("rig18", seed=5, unit_seed=5, **kw)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", CalibfitWarning)
        on = fit_recordings(sc.recordings, FitOptions(progress=False))
        off = fit_recordings(sc.recordings, FitOptions(
            progress=False, tumble=TumbleOptions(extra_scatter="off")))
    w = collect_windows(sc.recordings)[0]
    e_on = window_residual(on, w, None).expected_reference_mg
    e_off = window_residual(off, w, None).expected_reference_mg
    tilt = on.fit["extra_scatter"]["tilt_mg"]
    # the window's own tilt scatter (two directions across the field) is in the expectation
    assert e_on**2 > e_off**2 + 1.5 * tilt**2


def test_poly_check_switches_the_scatter_on_only_when_the_points_scatter() -> None:
    rng = np.random.default_rng(6)
    dt = np.linspace(-60, 60, 12)
    X = np.vander(dt, 4, increasing=True)
    var = np.full(12, 0.01)
    y = X @ [1.0, 1e-3, 1e-5, 1e-7] + rng.normal(0, 0.1, 12)
    assert not poly_check(X, y, var, mode="auto", p_warn=1e-3).scatter
    y2 = y + rng.normal(0, 1.0, 12)
    check = poly_check(X, y2, var, mode="auto", p_warn=1e-3)
    assert check.scatter and 0.3 < np.sqrt(check.s2) < 2.5  # s = 1 from 8 dof
    assert not poly_check(X, y2, var, mode="off", p_warn=1e-3).scatter


def _thermal(name: str, **kw):
    sc = make_scenario(name, seed=7, unit_seed=7, bias_rw_mg=0.0, **kw)
    with warnings.catch_warnings(record=True) as rec:
        warnings.simplefilter("always")
        cal = fit_recordings(sc.recordings, FitOptions(
            progress=False, mcmc=False, thermal=ThermalOptions(samples=None)))
    return cal, [str(w.message) for w in rec]


def test_hysteresis_is_named_when_heating_and_cooling_differ() -> None:
    cal, msgs = _thermal("thermal-hysteresis")
    hits = [m for m in msgs if "heating and cooling branches differ" in m]
    assert len(hits) == 1 and "hysteresis" in hits[0] and "lags" in hits[0], msgs
    tests = cal.fit["thermal_check"]["branches"]["tests"]
    # the simulated 2 mg between the branches, from 36 windows per group: within 10 %
    assert tests and all(abs(t["h_mg"] - 2.0) < 0.2 for t in tests if t["p_value"] < 1e-3)
    _, msgs = _thermal("thermal-hysteresis", hysteresis_mg=0.0)
    assert not any("branches differ" in m for m in msgs), msgs


def test_soak_hysteresis_is_named_and_its_scatter_kept() -> None:
    """A bias-only soak up and down the chamber, 3 mg between branches, with the offset not
    modelled (``--hysteresis off``): named, and carried by the extra scatter."""
    sc = make_scenario("bias-soak", seed=5, unit_seed=5, bias_rw_mg=0.0, hysteresis_mg=3.0,
                       temperatures=(-20.0, 10.0, 40.0, 70.0, 40.0, 10.0, -20.0))
    with warnings.catch_warnings(record=True) as rec:
        warnings.simplefilter("always")
        cal = fit_recordings(sc.recordings, FitOptions(
            progress=False, mcmc=False,
            thermal=ThermalOptions(bias_only=True, samples=None, hysteresis="off")))
    msgs = [str(w.message) for w in rec]
    assert any("in the soak the heating and cooling branches differ by 3" in m for m in msgs)
    soak = cal.fit["extra_scatter"]["stage2"]
    # two visits of each temperature that disagree: their scatter enters the soak groups
    assert all(c["on"] and c["window_scatter"] > 0 for c in soak.values()), soak
    assert set(cal.fit["extra_scatter"]["coefficient_scatter"]) == {"B_X", "B_Y", "B_Z"}


def test_report_row_says_what_the_scatter_did() -> None:
    from calibfit.outputs.report._format import scatter_text  # the report's formatter

    on = {"mode": "auto", "on": True, "reason": "the χ² test rejects (p = 0 < 0.001)",
          "tau_mg": 0.31, "tau_mg_std": 0.05}
    assert scatter_text(on) == "τ = 0.31 ± 0.05 mg (the χ² test rejects (p = 0 < 0.001))"
    off = {"mode": "auto", "on": False, "reason": "the χ² test passes (p = 0.3 ≥ 0.001)"}
    assert scatter_text(off) == "off (the χ² test passes (p = 0.3 ≥ 0.001))"
    thermal = {"mode": "auto", "stage1": [on, off], "coefficient_scatter": {"B_X": 2.5},
               "stage2": {"B_X": {}}, "joint": None}
    assert scatter_text(thermal) == ("auto; stage 1: 1 of 2 groups, τ up to 0.31 mg; "
                                     "stage 2: B_X s = 2.5")
    tilt = {**on, "tau_mg": 0.0, "tau_mg_std": None, "tilt_mg": 19.9, "tilt_mg_std": 5.8}
    assert scatter_text(tilt).startswith("τ = 0 mg, τ_t = 19.9 ± 5.8 mg (")
    assert scatter_text(None) is None


def test_branches_follow_the_temperature() -> None:
    sc = make_scenario("thermal-hysteresis", seed=8, unit_seed=8, bias_rw_mg=0.0,
                       temperatures=(0.0, 40.0, 80.0, 40.0, 0.0))
    ws = collect_windows(sc.recordings)
    b = branches(ws)
    t = np.array([w.temperature_c for w in ws])
    first = t < 20
    assert np.all(b[(t > 20) & (t < 60)] != 0)
    assert set(b[first]) <= {0.0, -0.5}  # the start: unknown; the end: cooling
    assert np.all(b[t > 60] == 0.5)


def test_joint_fit_is_sampled_by_mcmc() -> None:
    sc = make_scenario("thermal-ramp", seed=9, unit_seed=9, bias_rw_mg=0.0, n_tumbles=4)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", CalibfitWarning)
        cal = fit_recordings(sc.recordings, FitOptions(
            progress=False, seed=1, thermal=ThermalOptions(samples=None)))
        lap = fit_recordings(sc.recordings, FitOptions(progress=False, mcmc=False))
    assert cal.fit["estimate"] == "joint"
    assert cal.uncertainty_method == "mcmc" and lap.uncertainty_method == "laplace"
    mc = cal.fit["mcmc"]
    assert mc and all(m["converged"] for m in mc.values())
    assert all(m["n_steps"] >= 50 * max(m["tau"]) for m in mc.values())  # the rule of mcmc.py
    # near-Gaussian posterior: the sampled std matches the Laplace one to its sampling error
    # (n_effective ≈ 10⁴: ±2 %; 5 % allows for the spread over 45 terms)
    ok = lap.std > 0
    assert np.all(np.abs(cal.std[ok] / lap.std[ok] - 1) < 0.05)
    assert cal.fit["joint_mcmc"]["seconds"] > 0


def test_extra_scatter_option_spellings() -> None:
    from calibfit.cli import build_parser  # the command line's own parser

    conv = Choice(choices=SCATTERS, kinds=("string", "boolean"), const="on", off="off")
    assert conv.from_toml(True) == "on" and conv.from_toml(False) == "off"
    assert conv.from_toml("auto") == "auto"
    parser = build_parser()
    args = parser.parse_args(["fit", "a.h5", "-o", "c.json", "--extra-scatter"])
    assert args.extra_scatter == "on"
    assert parser.parse_args(["fit", "a.h5", "-o", "c.json"]).extra_scatter is None
    with pytest.raises(SystemExit):
        parser.parse_args(["fit", "a.h5", "-o", "c.json", "--extra-scatter", "maybe"])
    assert TumbleOptions().extra_scatter == "auto"
