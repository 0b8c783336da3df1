"""data_synth: scenarios, their physics, reproducibility, files and the ``synth`` verb.

Tolerances come from the simulated noise: a hold mean of n samples of raw
white noise σ (per axis, quantization included) has covariance K·diag(σ²)·Kᵀ/n
in specific force (K = M·diag(1/S)); the bias random walk K_rw adds at most
K_rw²·t_end per axis. Bounds are 5 of those standard deviations.
"""

from __future__ import annotations

import itertools
import json
import subprocess
import sys

import numpy as np
import pytest

import data_synth as ds
from calibfit.core import model
from calibfit.core.recording import saturated_mask
from calibfit.io.coefficients import read_coefficients
from calibfit.io.readers import read_recordings
from data_synth.truth import MG

FAST = {"hold_s": 1.0, "transition_s": 1.0}


def _holds(rec):
    """(label, sample indices) of each contiguous labelled run."""
    pose = rec.pose
    edges = np.flatnonzero(np.diff(np.r_[-2, pose, -2]) != 0)
    out = []
    for a, b in itertools.pairwise(edges):
        if pose[a] >= 0:
            out.append((int(pose[a]), np.arange(a, b)))
    return out


def _mean_sigma(scen, rec, idx):
    """Per-axis standard deviation (m/s²) of a hold mean: white noise and bias walk."""
    cal = scen.truth
    temp = None if rec.temperature is None else float(np.mean(rec.temperature[idx]))
    M, S, _ = model.unpack(cal.values_at(temp))
    K = model.k_from_ms(M, S)
    cov = K @ np.diag(scen.sigma_raw**2) @ K.T / idx.size
    rw = scen.options["bias_rw_mg"] * MG  # specific-force units per √s
    t_end = rec.time[idx[-1]] - rec.time[0]
    cov = cov + np.eye(3) * rw**2 * t_end
    return np.sqrt(np.diag(cov))


@pytest.mark.parametrize("name", list(ds.SCENARIOS))
def test_every_scenario_passes_the_reader(name, tmp_path):
    scen = ds.make_scenario(name, seed=3, **FAST, duration_s=20.0, temperatures=[-40, 25, 85],
                            soak_s=10.0, n_tumbles=2)
    path = tmp_path / "s.h5"
    tp = ds.write_scenario(scen, path)
    assert tp == tmp_path / "s.truth.json"
    recs = read_recordings(path)
    assert [r.name for r in recs] == sorted(r.name for r in scen.recordings)
    mem = {r.name: r for r in scen.recordings}
    for r in recs:
        m = mem[r.name]
        np.testing.assert_array_equal(r.raw, m.raw)
        np.testing.assert_array_equal(r.time, m.time)
        assert r.sensor_id == scen.truth.sensor_id and r.raw_units == "counts"
        assert r.g_local == m.g_local and np.all(r.scale_sign == -1)
        if m.temperature is not None:
            np.testing.assert_array_equal(r.temperature, m.temperature)
        assert (r.pose is None) == (m.pose is None)
        assert (r.reference is None) == (m.reference is None)
    truth = read_coefficients(tp)
    np.testing.assert_array_equal(truth.terms, scen.truth.terms)
    assert truth.uncertainty_method == "truth" and not np.any(truth.std)
    assert truth.fit["sigma_raw"] == pytest.approx(scen.sigma_raw.tolist())
    assert truth.fit["scenario"] == name and truth.provenance["seed"] == 3


def test_reproducible_and_two_seeds():
    a = ds.make_scenario("rig6", seed=5, unit_seed=11)
    b = ds.make_scenario("rig6", seed=5, unit_seed=11)
    c = ds.make_scenario("rig6", seed=6, unit_seed=11)
    d = ds.make_scenario("rig6", seed=5, unit_seed=12)
    assert a.recordings[0].raw.tobytes() == b.recordings[0].raw.tobytes()
    np.testing.assert_array_equal(a.truth.terms, c.truth.terms)  # same unit
    n = min(a.recordings[0].n_samples, c.recordings[0].n_samples)
    assert not np.array_equal(a.recordings[0].raw[:n], c.recordings[0].raw[:n])
    assert not np.array_equal(a.truth.terms, d.truth.terms)
    # the same unit whatever the procedure and the raw representation
    e = ds.make_scenario("thermal-plateaus", seed=1, unit_seed=11, hold_s=0.5,
                         temperatures=[0, 50], soak_s=1.0)
    np.testing.assert_array_equal(a.truth.terms, e.truth.terms)
    f = ds.make_scenario("rig6", seed=5, unit_seed=11, b_d=32768.0)
    np.testing.assert_array_equal(a.truth.terms, f.truth.terms)


def test_truth_ranges_and_sign():
    cal = ds.make_scenario("rig6", seed=0, unit_seed=4).truth
    s_nom = 2048 / 9.80665
    S = cal.terms[6:9]
    assert np.all(S[:, 0] < 0)
    assert np.all(np.abs(S[:, 0] / -s_nom - 1) <= 0.03)
    assert np.all((np.abs(S[:, 1] / S[:, 0]) >= 50e-6) & (np.abs(S[:, 1] / S[:, 0]) <= 300e-6))
    b_mg = np.abs(cal.terms[9:12, 0] / np.abs(S[:, 0])) / MG
    assert np.all((b_mg >= 2) & (b_mg <= 50))
    assert np.all(np.abs(cal.terms[9:12, 1] / np.abs(S[:, 0])) / MG <= 1.0)
    assert np.all(np.abs(cal.terms[0:6, 0]) <= np.sin(np.deg2rad(1.0)))
    assert cal.frame == "reference"


@pytest.mark.parametrize("name", ["hand18", "hand18-unlabelled"])
def test_hand_truth_is_in_the_gauge(name):
    scen = ds.make_scenario(name, seed=2, **FAST)
    cal = scen.truth
    assert cal.frame == "sensor-x-xy"
    for g in model.GAUGE_FIXED:
        assert np.all(cal.term(g) == 0.0)
    assert np.any(cal.term("M_YX") != 0)
    rec = scen.recordings[0]
    assert rec.reference is None
    assert (rec.pose is None) == (name == "hand18-unlabelled")


def test_raw_rises_with_specific_force():
    scen = ds.make_scenario("rig6", seed=1, **FAST)
    rec = scen.recordings[0]
    means = {p: rec.raw[i].mean(axis=0) for p, i in _holds(rec)}
    # faces6 order: +x, −x, +y, −y, +z, −z; S < 0 so raw rises with specific force
    for axis in range(3):
        assert means[2 * axis][axis] > means[2 * axis + 1][axis]


def _check_holds_against_reference(scen, accel_by_name, skip=()):
    worst = 0.0
    for rec in scen.recordings:
        accel = accel_by_name[rec.name]
        for k, (p, idx) in enumerate(_holds(rec)):
            if (rec.name, k) in skip:
                continue
            err = accel[idx].mean(axis=0) - rec.g_local * rec.reference[p]
            z = np.abs(err) / _mean_sigma(scen, rec, idx)
            worst = max(worst, float(z.max()))
    assert worst < 5.0, f"a hold mean is {worst:.1f} sigma from g·reference"
    return worst


@pytest.mark.parametrize("name", ["rig26", "thermal-plateaus"])
def test_apply_truth_gives_back_g_reference(name, tmp_path):
    import h5py

    from calibfit.app.pipeline import apply_file

    kw = {"temperatures": [-40, 25, 85], "soak_s": 40.0} if name == "thermal-plateaus" else {}
    scen = ds.make_scenario(name, seed=7, **kw)
    path = tmp_path / "in.h5"
    tp = ds.write_scenario(scen, path)
    apply_file(tp, path, tmp_path / "out.h5")
    with h5py.File(tmp_path / "out.h5", "r") as fh:
        accel = {n: fh["recordings"][n]["accel"][()] for n in fh["recordings"]}
    _check_holds_against_reference(scen, accel)


def test_b_d_offset_and_float_raw():
    for kw in ({"b_d": 32768.0}, {"raw_units": "m/s^2"}):
        scen = ds.make_scenario("rig6", seed=8, **FAST, **kw)
        rec = scen.recordings[0]
        if "b_d" in kw:
            assert np.all(rec.b_d == 32768.0)
            assert np.all(np.abs(rec.raw - 32768) < 2048 * 1.2)
            assert np.all(rec.raw == np.round(rec.raw))
        else:
            assert rec.raw_units == "m/s^2"
            assert np.all(np.abs(scen.truth.terms[6:9, 0] + 1) <= 0.03)
            assert not np.all(rec.raw == np.round(rec.raw))
        accel = {rec.name: scen.truth.correct(rec.raw, rec.temperature)}
        _check_holds_against_reference(scen, accel)


def test_hand_norms_equal_g():
    scen = ds.make_scenario("hand18", seed=9)
    rec = scen.recordings[0]
    accel = scen.truth.correct(rec.raw, rec.temperature)
    for _p, idx in _holds(rec):
        m = accel[idx].mean(axis=0)
        # |m| − g is the projection of the error on the direction, to first order
        sig = _mean_sigma(scen, rec, idx)
        u = m / np.linalg.norm(m)
        assert abs(np.linalg.norm(m) - rec.g_local) < 5 * np.sqrt(np.sum((u * sig) ** 2))


def test_hand_faces6_trusted_is_off_by_the_placement():
    scen = ds.make_scenario("hand-faces6-trusted", seed=4, hold_s=5.0)
    rec = scen.recordings[0]
    accel = scen.truth.correct(rec.raw, rec.temperature)
    ang = []
    for p, idx in _holds(rec):
        m = accel[idx].mean(axis=0)
        ang.append(np.degrees(np.arccos(np.dot(m / np.linalg.norm(m), rec.reference[p]))))
    # 2° RMS placement error: far above the noise angle (~0.003°)
    assert 0.5 < np.sqrt(np.mean(np.square(ang))) < 5.0


def test_bumped_hold_is_an_outlier():
    scen = ds.make_scenario("rig26", seed=10, bumped_hold=4, bump_deg=3.0, bump_mg=0.0)
    rec = scen.recordings[0]
    accel = {rec.name: scen.truth.correct(rec.raw, rec.temperature)}
    _check_holds_against_reference(scen, accel, skip={("tumble", 4)})
    p, idx = _holds(rec)[4]
    err = np.linalg.norm(accel[rec.name][idx].mean(axis=0) - rec.g_local * rec.reference[p])
    assert err == pytest.approx(2 * np.sin(np.radians(1.5)) * rec.g_local, rel=0.02)


def test_moves_really_move():
    scen = ds.make_scenario("hand18-unlabelled", seed=1)
    f = scen.extra["tumble"]["specific_force"]
    rec = scen.recordings[0]
    lab = ds.make_scenario("hand18", seed=1).recordings[0].pose  # same procedure, labelled
    moving = lab < 0
    assert rec.pose is None
    dev = np.abs(np.linalg.norm(f, axis=1) - rec.g_local)
    assert dev[~moving].max() < 1e-9 and dev[moving].max() > 0.2
    d = np.linalg.norm(np.diff(rec.raw, axis=0), axis=1)
    assert np.median(d[moving[1:]]) > 2 * np.median(d[~moving[1:]])


def test_saturation_clips_at_full_scale(tmp_path):
    scen = ds.make_scenario("rig6", seed=2, **FAST, full_scale_g=0.9, b_d=32768.0)
    rec = scen.recordings[0]
    fs = rec.full_scale
    assert fs == round(0.9 * 2048)
    dev = np.abs(rec.raw - rec.b_d)
    assert dev.max() == fs
    ds.write_scenario(scen, tmp_path / "sat.h5")
    back = read_recordings(tmp_path / "sat.h5")[0]
    assert back.full_scale == fs
    sat = saturated_mask(back, per_axis=True)
    # every ±1 g hold of the loaded axis is clipped: 6 holds, one axis each
    for p, idx in _holds(back):
        assert np.all(sat[idx, p // 2])
    unsat = ds.make_scenario("rig6", seed=2, **FAST).recordings[0]
    assert unsat.full_scale is None


def test_sensor_temperature_lags_as_first_order():
    tau = 15.0
    scen = ds.make_scenario("thermal-plateaus", seed=1, temperatures=[20.0, 60.0, -10.0],
                            chamber_rate_c_per_min=None, record_soak=True, tau_s=tau,
                            soak_s=30.0, temperature_noise_c=0.0, hold_s=0.5)
    for rec in scen.recordings[1:]:
        ex = scen.extra[rec.name]
        target = ex["chamber_temperature"][0]
        assert np.all(ex["chamber_temperature"] == target)  # the step happened at time[0]
        t = rec.time - rec.time[0]
        step = target + (rec.temperature[0] - target) * np.exp(-t / tau)
        np.testing.assert_allclose(rec.temperature, step, rtol=0, atol=1e-9)
        assert abs(rec.temperature[0] - target) > 30  # it really starts far from the chamber
    # a ramp: T_s(t) = T0 + r·(t − τ·(1 − exp(−t/τ)))
    rate = 30.0  # °C/min
    ramp = ds.make_scenario("thermal-ramp", seed=1, ramp_rate_c_per_min=rate, tau_s=tau,
                            temperature_noise_c=0.0, ramp_c=[0.0, 20.0], hold_s=0.5)
    rec = ramp.recordings[0]
    r = rate / 60.0
    t = rec.time
    inside = t <= 20.0 / r
    expect = r * (t - tau * (1 - np.exp(-t / tau)))
    np.testing.assert_allclose(rec.temperature[inside], expect[inside], atol=1e-9)
    # with read-out noise: within 6 sigma of the lagged value
    noisy = ds.make_scenario("thermal-ramp", seed=1, ramp_rate_c_per_min=rate, tau_s=tau,
                             ramp_c=[0.0, 20.0], hold_s=0.5)
    truth_t = noisy.extra["ramp"]["true_temperature"]
    np.testing.assert_allclose(truth_t, rec.temperature, atol=1e-12)
    assert np.max(np.abs(noisy.recordings[0].temperature - truth_t)) < 6 * 0.01


def test_schedules():
    for name, n in (("faces6", 6), ("faces18", 18), ("faces26", 26)):
        s = ds.schedule(name)
        assert s.shape == (n, 3)
        np.testing.assert_allclose(np.linalg.norm(s, axis=1), 1.0)
        assert len({tuple(np.round(v, 9)) for v in s}) == n
    r = ds.schedule("random", 40, np.random.default_rng(0))
    np.testing.assert_allclose(np.linalg.norm(r, axis=1), 1.0)
    # spread: the nearest-neighbour angle is at least a third of the ideal spacing
    cos = np.clip(r @ r.T, -1, 1) - 2 * np.eye(40)
    nn = np.degrees(np.arccos(cos.max(axis=1)))
    ideal = np.degrees(np.sqrt(4 * np.pi / 40))
    assert nn.min() > ideal / 3
    assert np.linalg.matrix_rank(r) == 3
    with pytest.raises(ValueError):
        ds.schedule("faces6", 7)
    assert ds.make_scenario("rig26", poses=12, hold_s=0.5).recordings[0].reference.shape == (12, 3)


def test_navigation_scenarios(tmp_path):
    soak = ds.make_scenario("static-soak", seed=3, duration_s=5.0)
    rec = soak.recordings[0]
    C = rec.attitude
    f = soak.extra["static"]["specific_force"]
    f_ned = np.einsum("nji,nj->ni", C, f)  # Cᵀ·A
    np.testing.assert_allclose(f_ned, np.tile([0, 0, -rec.g_local], (rec.n_samples, 1)),
                               atol=1e-12)
    traj = ds.make_scenario("trajectory", seed=3, duration_s=30.0)
    rec = traj.recordings[0]
    ex = traj.extra["trajectory"]
    dt = 1.0 / rec.sample_rate_hz
    # the specific force matches the velocity's derivative: C·(dv/dt − g_NED)
    a = (ex["true_velocity"][2:] - ex["true_velocity"][:-2]) / (2 * dt)
    f = np.einsum("nij,nj->ni", rec.attitude[1:-1], a - [0, 0, rec.g_local])
    err = np.abs(f - ex["specific_force"][1:-1]).max()
    assert err < 1e-3  # central difference error dt²/6·|jerk'| ≈ 1e-5 m/s²
    # and the position integrates the velocity (trapezoid, error dt²/12·|a'|·T)
    p = np.cumsum(np.r_[[np.zeros(3)], (ex["true_velocity"][1:] + ex["true_velocity"][:-1]) / 2
                        * dt], axis=0)
    assert np.abs(p - ex["true_position"]).max() < 1e-3
    assert np.abs(ex["true_position"]).max() > 1.0  # it really moves
    for C in rec.attitude[:: 500]:
        np.testing.assert_allclose(C @ C.T, np.eye(3), atol=1e-12)
    path = tmp_path / "traj.h5"
    ds.write_scenario(traj, path)
    back = read_recordings(path)[0]
    np.testing.assert_array_equal(back.attitude, rec.attitude)
    import h5py

    with h5py.File(path, "r") as fh:
        assert fh["recordings/trajectory/true_position"].shape == (rec.n_samples, 3)


def test_write_long_ramp_in_chunks(tmp_path):
    path = tmp_path / "long.h5"
    truth = ds.write_long_ramp(path, n_samples=40_000, seed=1, unit_seed=2, chunk=7_000,
                               rate_hz=200.0, hold_s=2.0, tau_s=30.0)
    rec = read_recordings(path)[0]
    assert rec.n_samples == 40_000 and rec.sample_rate_hz == 200.0
    assert read_coefficients(ds.truth_path(path)).terms.tolist() == truth.terms.tolist()
    np.testing.assert_array_equal(truth.terms, ds.make_scenario("rig6", unit_seed=2).truth.terms)
    lo, hi = truth.valid_temperature_c
    assert lo <= rec.temperature.min() + 0.1 and hi >= rec.temperature.max() - 0.1
    assert rec.temperature[-1] > rec.temperature[0] + 10
    # the chunked output is a correct recording: apply the truth to its holds
    accel = truth.correct(rec.raw, rec.temperature)
    sigma = np.asarray(truth.fit["sigma_raw"])
    for p, idx in _holds(rec)[::5]:
        M, S, _ = model.unpack(truth.values_at(float(rec.temperature[idx].mean())))
        K = model.k_from_ms(M, S)
        sd = np.sqrt(np.diag(K @ np.diag(sigma**2) @ K.T) / idx.size
                     + (5e-4 * MG) ** 2 * rec.time[idx[-1]])
        # temperature read-out noise (0.01 °C) times tempco is far below sd
        assert np.all(np.abs(accel[idx].mean(axis=0) - rec.g_local * rec.reference[p]) < 5 * sd)


def test_bad_options_are_refused():
    with pytest.raises(ValueError, match="unknown option"):
        ds.make_scenario("rig6", holdd_s=3)
    with pytest.raises(ValueError, match="unknown scenario"):
        ds.make_scenario("rig7")
    with pytest.raises(ValueError, match="seed"):
        ds.make_scenario("rig6", seed=-1)


def _cli(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "calibfit.cli", "synth", *args],
                          capture_output=True, text=True, cwd=cwd, timeout=120)


def test_cli_synth_writes_both_files(tmp_path):
    out = tmp_path / "u.h5"
    res = _cli("-o", str(out), "--scenario", "rig18", "--seed", "4", "--unit-seed", "9",
               "--hold", "1", "--rate", "100", "--noise-density", "0.2")
    assert res.returncode == 0, res.stderr
    truth = json.loads((tmp_path / "u.truth.json").read_text())
    assert truth["format"] == "calibfit.coefficients" and truth["fit"]["unit_seed"] == 9
    rec = read_recordings(out)[0]
    assert rec.sample_rate_hz == 100.0 and rec.reference.shape == (18, 3)
    np.testing.assert_array_equal(read_coefficients(tmp_path / "u.truth.json").terms,
                                  ds.make_scenario("rig6", unit_seed=9).truth.terms)
    assert truth["fit"]["noise_density_mg_per_rthz"][0] == pytest.approx(0.2, rel=0.11)

    res = _cli("--list")
    assert res.returncode == 0
    for name in ds.SCENARIOS:
        assert name in res.stdout

    res = _cli("-o", str(tmp_path / "missing" / "x.h5"))
    assert res.returncode == 2 and res.stderr.startswith("calibfit: error:")
    assert not (tmp_path / "missing").exists()
    res = _cli("-o", str(out), "--set", "bogus=1")
    assert res.returncode == 2 and "unknown option" in res.stderr


def test_cli_synth_csv(tmp_path):
    out = tmp_path / "c.h5"
    res = _cli("-o", str(out), "--scenario", "rig6", "--hold", "1", "--csv")
    assert res.returncode == 0, res.stderr
    rec = read_recordings(tmp_path / "c.csv")[0]
    mem = ds.make_scenario("rig6", hold_s=1.0).recordings[0]
    np.testing.assert_array_equal(rec.raw, mem.raw)
    np.testing.assert_array_equal(rec.pose, mem.pose)
    np.testing.assert_allclose(rec.reference, mem.reference)
    assert (tmp_path / "c.truth.json").exists() and not out.exists()


def test_bias_soak_windows_sit_on_settled_plateaus():
    scen = ds.make_scenario("bias-soak", seed=5, temperatures=[-40.0, 25.0, 85.0], hold_s=1.0)
    names = [r.name for r in scen.recordings]
    assert names == ["tumble", "soak"]
    soak = scen.recordings[1]
    assert soak.reference.shape == (1, 3) and set(np.unique(soak.pose)) == {-1, 0}
    holds = _holds(soak)
    assert len(holds) == 3
    tau, wait = scen.options["tau_s"], scen.options["soak_s"]
    for (_p, idx), target in zip(holds, (-40.0, 25.0, 85.0), strict=True):
        # settled: the residual of the chamber change is at most 65 °C·exp(−soak/τ)
        assert np.abs(scen.extra["soak"]["true_temperature"][idx] - target).max() <= (
            65.0 * np.exp(-wait / tau) + 1e-9)
    accel = {r.name: scen.truth.correct(r.raw, r.temperature) for r in scen.recordings}
    _check_holds_against_reference(scen, accel)


def test_every_option_and_flag_is_documented():
    from pathlib import Path

    from calibfit.cli.commands import synth

    doc = (Path(__file__).parents[1] / "docs" / "synthetic-data.md").read_text(encoding="utf-8")
    assert [k for k in ds.OPTIONS if f"`{k}`" not in doc] == []
    assert [f for f, *_ in synth._FLAGS if f"`{f}" not in doc] == []
    assert [n for n in ds.SCENARIOS if f"`{n}`" not in doc] == []


def test_positive_scale_sign():
    scen = ds.make_scenario("rig6", seed=1, scale_sign=1.0, **FAST)
    rec = scen.recordings[0]
    assert np.all(scen.truth.terms[6:9, 0] > 0) and np.all(rec.scale_sign == 1)
    means = {p: rec.raw[i].mean(axis=0) for p, i in _holds(rec)}
    assert means[0][0] < means[1][0]  # raw falls with specific force
    _check_holds_against_reference(scen, {rec.name: scen.truth.correct(rec.raw, rec.temperature)})
