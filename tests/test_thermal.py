"""Thermal calibration: grouping, order rules, two-stage and joint recovery, bias-only.

Recovery tolerances come from the Cramér–Rao bound of the experiment: the
Fisher information of the 48 thermal terms (:func:`calibfit.fit.joint.thermal_fisher`,
the Jacobian of every window-mean model weighted by the *true* window-mean
covariance ``sigma_raw²/n`` — white noise and quantization; the scenarios are
run with ``bias_rw_mg=0`` so the bound is exact — at the true coefficients). For an
efficient estimator the Mahalanobis distance ``eᵀ·F·e`` of the error is χ²
with as many degrees of freedom as free terms; the tests accept its central
99.8 % range.
"""

from __future__ import annotations

import dataclasses
import json
import warnings

import numpy as np
import pytest
from scipy import stats

from calibfit.app.pipeline import FitOptions, collect_windows, fit_recordings
from calibfit.core import model
from calibfit.core.errors import (
    ExtrapolationWarning,
    FitQualityWarning,
    IdentifiabilityError,
)
from calibfit.fit.joint import free_terms, thermal_fisher
from calibfit.fit.thermal import (
    ThermalOptions,
    fit_bias_only,
    fit_thermal,
    group_windows,
    wants_thermal,
)
from data_synth.scenarios import make_scenario


def _true_cov_windows(sc, windows):
    """Windows whose covariance is the true one of their mean."""
    var = np.asarray(sc.sigma_raw) ** 2  # white noise and quantization
    return tuple(dataclasses.replace(w, cov_mean=np.diag(var / w.n)) for w in windows)


def _mahalanobis(terms, truth, F, free):
    e = (np.asarray(terms) - truth).reshape(-1)[free]
    Ff = F[np.ix_(free, free)]
    d = np.sqrt(np.diag(Ff))
    es = e * d
    return float(es @ (Ff / np.outer(d, d)) @ es)


def _crlb_std(F, free):
    Ff = F[np.ix_(free, free)]
    d = np.sqrt(np.diag(Ff))
    return np.sqrt(np.diag(np.linalg.inv(Ff / np.outer(d, d)))) / d


@pytest.fixture(scope="module")
def plateaus():
    sc = make_scenario("thermal-plateaus", seed=11, bias_rw_mg=0.0)
    return sc, collect_windows(sc.recordings)


def test_grouping_plateaus_and_bins(plateaus) -> None:
    sc, windows = plateaus
    grouping, groups = group_windows(windows)
    assert grouping == "plateaus"
    assert len(groups) == 7
    assert [len(g.windows) for g in groups] == [26] * 7
    chamber = np.array(sc.options["temperatures"])
    np.testing.assert_allclose([g.temperature_c for g in groups], chamber, atol=0.5)
    grouping, bins = group_windows(windows, ThermalOptions(grouping="bins", temperature_bin_c=30))
    assert grouping == "bins"
    assert sum(len(g.windows) for g in bins) == len(windows)
    assert all(g.high_c - g.low_c < 30 for g in bins)
    assert wants_thermal(windows, ThermalOptions())
    assert not wants_thermal(windows, ThermalOptions(enabled=False))
    one = groups[3].windows
    assert not wants_thermal(one, ThermalOptions())
    nan_t = tuple(dataclasses.replace(w, temperature_c=float("nan")) for w in windows)
    assert not wants_thermal(nan_t, ThermalOptions())


@pytest.mark.parametrize("estimate", ["two-stage", "joint"])
def test_recovers_truth_within_crlb(plateaus, estimate) -> None:
    sc, windows = plateaus
    windows = _true_cov_windows(sc, windows)
    fit = fit_thermal(windows, ThermalOptions(estimate=estimate), mcmc=True,
                      rng=np.random.default_rng(5))
    truth = sc.truth.terms
    F = thermal_fisher(truth, windows, known=True)
    free = free_terms([3] * 12, known=True)
    d2 = _mahalanobis(fit.terms, truth, F, free)
    lo, hi = stats.chi2.ppf([0.001, 0.999], free.size)
    assert lo < d2 < hi, (estimate, d2)
    # the reported uncertainty is the bound: MCMC error of a std ≈ 1/√(2·ESS) ≲ 2 %,
    # the covariance of the stage-1 fits is evaluated at the estimate (≲ 1 %)
    ratio = fit.std.reshape(-1)[free] / _crlb_std(F, free)
    assert np.all(np.abs(ratio - 1) < 0.1), ratio
    # MCMC for every thermal fit, the joint one too (its posterior sampled by joint_mcmc)
    assert fit.uncertainty_method == "mcmc"
    assert set(fit.posteriors) == set(model.COEFF_NAMES)
    assert all(p.converged for p in fit.posteriors.values())
    assert all(p.n_steps >= 50 * p.tau.max() for p in fit.posteriors.values())


def test_unknown_orientation_gauge_and_crlb(plateaus) -> None:
    sc, windows = plateaus
    windows = tuple(dataclasses.replace(w, reference=None)
                    for w in _true_cov_windows(sc, windows))
    fit = fit_thermal(windows, ThermalOptions(estimate="joint"), mcmc=False)
    assert fit.frame == "sensor-x-xy"
    for name in model.GAUGE_FIXED:
        i = model.COEFF_NAMES.index(name)
        assert np.all(fit.terms[i] == 0) and np.all(fit.std[i] == 0)
    # the Fisher bound on the 36 free terms, at the estimate
    free = free_terms([3] * 12, known=False)
    F = thermal_fisher(fit.terms, windows, known=False)
    ratio = fit.std.reshape(-1)[free] / _crlb_std(F, free)
    assert np.all(np.abs(ratio - 1) < 0.05)
    # B is the same in every frame (a rotation of the platform frame leaves it alone)
    z = (fit.terms[9:12] - sc.truth.terms[9:12]) / fit.std[9:12]
    assert np.all(np.abs(z) < 4.5), z


def test_ramp_joint_within_crlb() -> None:
    sc = make_scenario("thermal-ramp", seed=4, bias_rw_mg=0.0)
    windows = _true_cov_windows(sc, collect_windows(sc.recordings))
    opts = ThermalOptions()
    fit = fit_thermal(windows, opts, mcmc=True, rng=np.random.default_rng(1))
    assert fit.grouping == "bins" and fit.estimate == "joint"
    truth = sc.truth.terms
    F = thermal_fisher(truth, windows, known=True)
    free = free_terms([3] * 12, known=True)
    d2 = _mahalanobis(fit.terms, truth, F, free)
    lo, hi = stats.chi2.ppf([0.001, 0.999], free.size)
    assert lo < d2 < hi, d2
    with pytest.warns(FitQualityWarning, match="bin's mean temperature"):
        fit_thermal(windows, ThermalOptions(estimate="two-stage"), mcmc=False)


def test_too_few_temperatures(tmp_path, cli) -> None:
    sc = make_scenario("thermal-plateaus", seed=2, temperatures=(-20.0, 25.0, 70.0))
    windows = collect_windows(sc.recordings)
    with pytest.warns(FitQualityWarning, match="fitting order 2"):
        fit = fit_thermal(windows, ThermalOptions(), mcmc=False)
    assert fit.orders == (2,) * 12
    assert np.all(fit.terms[:, 3] == 0) and np.all(fit.std[:, 3] == 0)
    with pytest.raises(IdentifiabilityError, match="order 3 asked"):
        fit_thermal(windows, ThermalOptions(order=3), mcmc=False)
    # on the command line: exit 2, one line naming the file, nothing written
    from calibfit.io.hdf5 import write_hdf5

    src = tmp_path / "three.h5"
    write_hdf5(src, sc.recordings)
    out = tmp_path / "c.json"
    status, _, err = cli("fit", src, "-o", out, "--order", "3", "--no-mcmc")
    assert status == 2
    assert err.startswith("calibfit: error:") and "three.h5" in err and err.count("\n") == 1
    assert not out.exists()


def test_order_bic_drops_absent_terms() -> None:
    sc = make_scenario("thermal-plateaus", seed=6, thermal_truth=False)
    windows = collect_windows(sc.recordings)
    fit = fit_thermal(windows, ThermalOptions(order="auto-bic", estimate="two-stage"),
                      mcmc=False)
    # with no temperature dependence, BIC keeps the constant for most coefficients
    assert sum(o == 0 for o in fit.orders) >= 9


def test_single_orientation_refused_and_bias_only() -> None:
    sc = make_scenario("bias-soak", seed=3)
    with pytest.raises(IdentifiabilityError, match=r"single orientation.*--bias-only"):
        fit_recordings(sc.recordings, FitOptions(seed=1))
    with warnings.catch_warnings():
        warnings.simplefilter("error", FitQualityWarning)
        cal = fit_recordings(sc.recordings,
                             FitOptions(seed=1, thermal=ThermalOptions(bias_only=True)))
    assert cal.fit["mode"] == "bias-only" and cal.uncertainty_method == "mcmc"
    assert cal.fit["n_temperatures"] == 7
    assert np.all(cal.terms[:9, 1:] == 0)  # M, S constant
    info = cal.fit["bias_only"]
    t_b = info["base_temperature_c"]
    a = np.array(info["soak_specific_force"])
    assert info["soak_angle_from_reference_deg"] < 0.5
    # what the soak observes: B_b + v(T) − v(T_b), v = B − S∘(M⁻¹·a) at the true coefficients
    truth = sc.truth.terms

    def v(t):
        M, S, B = model.unpack(model.coefficients_at(truth, t))
        return B - S * np.linalg.solve(M, a)

    temps = np.linspace(*cal.valid_temperature_c, 6)
    b_eff = np.array([model.coefficients_at(truth, t_b)[9:12] + v(t) - v(t_b) for t in temps])
    b_fit = model.coefficients_at(cal.terms, temps)[:, 9:12]
    P = np.vander(temps - 25.0, 4, increasing=True)
    for j in range(3):
        c = 9 + j
        blk = cal.covariance[c * 4 : c * 4 + 4, c * 4 : c * 4 + 4]
        sd = np.sqrt(np.einsum("ti,ij,tj->t", P, blk, P))
        assert np.all(np.abs(b_fit[:, j] - b_eff[:, j]) < 4.5 * sd), (j, b_fit[:, j] - b_eff[:, j])


def test_bias_only_needs_soak(plateaus) -> None:
    _, windows = plateaus
    with pytest.raises(IdentifiabilityError, match="needs a soak"):
        fit_bias_only(windows, ThermalOptions(bias_only=True))


def test_cli_samples_seed_and_extrapolation(tmp_path, cli) -> None:
    from calibfit.app.pipeline import apply_file
    from calibfit.core.recording import Recording
    from calibfit.io.hdf5 import write_hdf5

    sc = make_scenario("thermal-plateaus", seed=8, temperatures=(-10.0, 20.0, 50.0, 80.0),
                       poses=18)
    src = tmp_path / "pl.h5"
    write_hdf5(src, sc.recordings)
    a, b = tmp_path / "a.json", tmp_path / "b.json"
    assert cli("fit", src, "-o", a, "--seed", "7", "--quiet")[0] == 0
    assert cli("fit", src, "-o", b, "--seed", "7", "--quiet", "--no-samples")[0] == 0
    da, db = json.loads(a.read_text()), json.loads(b.read_text())
    assert da["coefficients"] == db["coefficients"]  # same seed, same draws
    assert da["uncertainty"] == db["uncertainty"]
    assert da["uncertainty"]["method"] == "mcmc" and da["fit"]["estimate"] == "two-stage"
    assert da["fit"]["samples_file"] == "a.samples.h5" and "samples_file" not in db["fit"]
    assert not (tmp_path / "b.samples.h5").exists()
    import h5py

    with h5py.File(tmp_path / "a.samples.h5", "r") as fh:
        assert fh.attrs["format"] == "calibfit.samples"
        s = fh["posterior/S_X/samples"][()]
        assert s.shape[1] == 4 and s.shape[0] > 1000
        np.testing.assert_allclose(np.median(s, axis=0), da["coefficients"]["S_X"])
    lo, hi = da["valid_temperature_c"]
    assert lo == pytest.approx(-10, abs=1) and hi == pytest.approx(80, abs=1)
    # applying outside the fitted range warns
    r0 = sc.recordings[0]
    hot = Recording(name="hot", sensor_id=r0.sensor_id, sample_rate_hz=r0.sample_rate_hz,
                    raw_units=r0.raw_units, time=r0.time[:100], raw=r0.raw[:100],
                    temperature=np.full(100, 95.0), b_d=r0.b_d)
    hot_file = tmp_path / "hot.h5"
    write_hdf5(hot_file, [hot])
    with pytest.warns(ExtrapolationWarning, match="outside the fitted range"):
        apply_file(a, hot_file, tmp_path / "out.h5")
