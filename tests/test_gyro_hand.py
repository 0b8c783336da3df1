"""Hand-tumble gyroscope (issue 16, item 2): SO(3) integrator, fit, outliers, CLI, validate.

Tolerances come from the fit's own uncertainty, whose honesty the benchmark
(benchmarks/bench_gyro_hand.py, 100 units: RMSE/CRLB and coverage) checks:
a coefficient within 4.5σ of the truth fails by chance in about one test in
10⁵ per coefficient.
"""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import numpy as np
import pytest

from calibfit.core import model
from calibfit.core.errors import FitQualityWarning, IdentifiabilityError
from calibfit.fit import so3
from calibfit.fit.gravity_directions import gravity_directions
from calibfit.fit.gyro_motion import fit_gyro_motion
from calibfit.io.coefficients import read_coefficients
from data_synth.motions import MotionSpec, draw_gyro_terms, hand_tumble
from data_synth.truth import draw_truth

Z = 4.5


# --------------------------------------------------------------------------- SO(3)
def test_exp_log_round_trip_and_near_pi() -> None:
    rng = np.random.default_rng(0)
    for phi in [*rng.normal(size=(20, 3)), np.array([np.pi - 1e-5, 0, 0]), np.zeros(3)]:
        R = so3.exp(phi)
        assert np.allclose(R @ R.T, np.eye(3), atol=1e-12)
        assert np.allclose(so3.exp(so3.log(R)), R, atol=1e-9)


def test_right_jacobian_matches_finite_differences() -> None:
    phi, d = np.array([0.7, -1.2, 0.4]), 1e-6
    for k in range(3):
        e = np.zeros(3)
        e[k] = d
        num = so3.log(so3.exp(phi).T @ so3.exp(phi + e)) / d
        assert np.allclose(num, so3.right_jacobian(phi)[:, k], atol=1e-5)


def test_constant_rate_integrates_exactly_with_uneven_time_stamps() -> None:
    rng = np.random.default_rng(1)
    t = np.sort(rng.uniform(0.0, 2.0, 400))
    w = np.array([1.5, -0.7, 2.0])
    R = so3.integrate_rate(t, np.tile(w, (len(t), 1)))
    assert np.allclose(R, so3.exp(w * (t[-1] - t[0])), atol=1e-12)


def test_rate_sensitivity_is_the_derivative() -> None:
    rng = np.random.default_rng(2)
    t = np.cumsum(rng.uniform(0.004, 0.006, 50))
    w = rng.normal(size=(50, 3)) * 3.0
    R, G = so3.rate_sensitivity(t, w)
    for j, a in [(0, 0), (17, 2), (49, 1)]:
        dw = np.zeros_like(w)
        dw[j, a] = 1e-7
        eps = so3.log(R.T @ so3.integrate_rate(t, w + dw)) / 1e-7
        assert np.allclose(eps, G[j, :, a], rtol=1e-4, atol=1e-10)


# --------------------------------------------------------------------------- the fit
def _tumble(seed: int, **spec_kw: object):
    rng = np.random.default_rng(seed)
    acc = draw_truth(rng, frame="sensor-x-xy", thermal=False)
    gt = draw_gyro_terms(rng)
    spec = MotionSpec(**spec_kw)  # type: ignore[arg-type]
    ht = hand_tumble(spec, acc.terms, gt, rng)
    trim = int(0.2 * spec.rate_hz)
    wins = [(int(a) + trim, int(b) - trim) for a, b in ht.holds]
    means = np.array([ht.accel_raw[a:b].mean(0) for a, b in wins])
    covs = np.array([np.cov(ht.accel_raw[a:b], rowvar=False) / (b - a) for a, b in wins])
    dirs = gravity_directions(means, covs, acc.terms[:, 0], acc.b_d)
    M, S, _ = model.unpack(gt[:, 0])
    return ht, wins, dirs, model.pack(M, S, ht.bias_during(gt)), spec


def test_recovers_truth_within_its_uncertainty_and_the_earth_rate_is_removed() -> None:
    ht, wins, dirs, truth, _ = _tumble(11, latitude_deg=45.0)
    fit = fit_gyro_motion(ht.time, ht.gyro_raw, wins, dirs, latitude_deg=45.0)
    z = (fit.values - truth) / fit.std
    assert np.all(np.abs(z) < Z), z
    assert fit.converged and fit.dropped == ()
    assert fit.earth_rate.startswith("vertical from gravity")
    # ARW 0.3 °/√h and 0.14 mg accelerometer noise: a few hundredths of a degree per motion
    assert 0.003 < np.sqrt(np.mean(fit.motion_residual_deg**2)) < 0.05


def test_without_the_site_a_good_gyroscope_says_so() -> None:
    ht, wins, dirs, _, _ = _tumble(12)
    with pytest.warns(FitQualityWarning, match="latitude_deg"):
        fit_gyro_motion(ht.time, ht.gyro_raw, wins, dirs)


def test_uses_time_stamps_a_clock_off_nominal_costs_nothing() -> None:
    # a 0.3 % slow clock: integrating at the nominal period would put 3000 ppm into S
    ht, wins, dirs, truth, _ = _tumble(13, clock_ppm=3000.0, jitter_s=2e-5)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FitQualityWarning)
        fit = fit_gyro_motion(ht.time, ht.gyro_raw, wins, dirs)
    assert np.all(np.abs((fit.values - truth) / fit.std)[6:9] < Z)


def test_slipped_hold_is_dropped_with_a_warning() -> None:
    ht, wins, dirs, truth, _ = _tumble(14, slip_holds=(8,), slip_deg=3.0)
    with pytest.warns(FitQualityWarning, match="dropped as an outlier"):
        fit = fit_gyro_motion(ht.time, ht.gyro_raw, wins, dirs)
    assert set(fit.dropped) <= {7, 8} and fit.dropped
    assert np.all(np.abs((fit.values - truth) / fit.std) < Z)


def test_saturated_motions_are_left_out() -> None:
    ht, wins, dirs, _, _ = _tumble(15, gyro_full_scale=4000.0)  # ±244 °/s at 16.4 counts/(°/s)
    with pytest.warns(FitQualityWarning, match="saturates"):
        fit = fit_gyro_motion(ht.time, ht.gyro_raw, wins, dirs, full_scale=4000.0)
    assert len(fit.motion_windows) < len(wins) - 1


def test_too_few_motions_refused_naming_why() -> None:
    ht, wins, dirs, _, _ = _tumble(16, n_holds=5)
    with pytest.raises(IdentifiabilityError, match="turn gravity's direction"):
        fit_gyro_motion(ht.time, ht.gyro_raw, wins, dirs)


# --------------------------------------------------------------------------- CLI
@pytest.fixture(scope="module")
def imu_files(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from data_synth.motions import write_hand_tumble_imu

    d = tmp_path_factory.mktemp("imu")
    write_hand_tumble_imu(d / "fit.h5", seed=21, unit_seed=5)
    write_hand_tumble_imu(d / "held.h5", seed=22, unit_seed=5)
    write_hand_tumble_imu(d / "other.h5", seed=23, unit_seed=6)
    return d


def test_cli_fit_writes_both_files_and_validates_held_out_motions(cli, imu_files: Path,
                                                                  tmp_path: Path) -> None:
    g, a = tmp_path / "gyro.json", tmp_path / "accel.json"
    status, out, err = cli("fit", imu_files / "fit.h5", "--sensor", "gyroscope", "-o", g,
                           "--accel-out", a)
    assert status == 0, err
    gyro, accel = read_coefficients(g), read_coefficients(a)
    assert (gyro.sensor_type, gyro.frame, accel.sensor_type) == (
        "gyroscope", "accelerometer", "accelerometer")
    truth = read_coefficients(imu_files / "fit.gyroscope.truth.json")
    z = (gyro.terms[:, 0] - truth.terms[:, 0]) / gyro.std[:, 0]
    assert np.all(np.abs(z) < Z), z
    assert gyro.fit["method"] == "hand-tumble" and len(gyro.fit["motions"]) == 17
    status, out, err = cli("validate", g, imu_files / "held.h5", "--json")
    assert status == 0, err
    doc = json.loads(out)
    rec = doc["recordings"]["tumble"]
    assert rec["motions"] == 17 and doc["overall"]["pass"]
    assert rec["rotation_residual_deg_rms"] < 3 * gyro.fit["rotation_residual_deg_rms"]
    # another unit's gyroscope is caught
    status, out, _ = cli("validate", g, imu_files / "other.h5", "--strict")
    assert status == 1 and "FAIL" in out


def test_cli_fit_with_an_accelerometer_file(cli, imu_files: Path, tmp_path: Path) -> None:
    a = tmp_path / "accel.json"
    assert cli("fit", imu_files / "held.h5", "-o", a)[0] == 0
    g = tmp_path / "gyro.json"
    status, _, err = cli("fit", imu_files / "fit.h5", "--sensor", "gyroscope", "--accel", a,
                         "-o", g)
    assert status == 0, err
    gyro = read_coefficients(g)
    assert gyro.fit["accelerometer"]["source"] == str(a)
    truth = read_coefficients(imu_files / "fit.gyroscope.truth.json")
    assert np.all(np.abs((gyro.terms[:, 0] - truth.terms[:, 0]) / gyro.std[:, 0]) < Z)


def test_cli_accel_out_with_accel_is_a_usage_error(cli, imu_files: Path, tmp_path: Path) -> None:
    status, _, err = cli("fit", imu_files / "fit.h5", "--sensor", "gyroscope", "--accel",
                         tmp_path / "x.json", "--accel-out", tmp_path / "a.json", "-o",
                         tmp_path / "g.json")
    assert status == 2 and err.startswith("calibfit: error:") and "--accel-out" in err
    assert not (tmp_path / "g.json").exists() and not (tmp_path / "a.json").exists()


def test_synth_scenario_writes_three_truths(cli, tmp_path: Path) -> None:
    status, _, err = cli("synth", "--scenario", "hand-tumble-imu", "-o", tmp_path / "s.h5",
                           "--set", "n_holds=12")
    assert status == 0, err
    for s in ("accelerometer", "gyroscope", "magnetometer"):
        assert (tmp_path / f"s.{s}.truth.json").exists()


def test_recipe_export_of_the_accelerometer_needs_accel_out(tmp_path: Path) -> None:
    from calibfit.app.recipe import RecipeError, check_recipe, load_recipe

    path = tmp_path / "r.toml"
    path.write_text('[inputs]\nfit = "d.h5"\n[model]\nsensor = "gyroscope"\n[outputs]\n'
                    'coefficients = "g.json"\n[[outputs.exports]]\nformat = "c-header"\n'
                    'path = "a.h"\ncoefficients = "accel"\n')
    with pytest.raises(RecipeError, match=r"outputs\.exports\[0\]\.coefficients"):
        check_recipe(load_recipe(path), synth=False)
