"""``calibfit noise``: Allan deviation, the fitted noise terms, their uncertainty, the noise file.

Tolerances come from the statistics, not from what passes:

- the model's flicker plateau: the overlapping ADEV at τ carries a 68 %
  interval from its equivalent degrees of freedom (Greenhall); a point
  must lie within 3 of those (plus the generator's stated 2 %) of ``0.664·B``;
- recovered terms: within 3 bootstrap standard deviations of the truth at
  a fixed seed (a miss has probability ≈ 0.3 % per term if the interval is
  honest), and a Monte Carlo coverage check of the 2σ intervals (95 %
  nominal; the bound below is 3.5 binomial standard deviations under it);
- real recordings: the window's own batch-means ratio ``R(b)`` is
  ``χ²(m−2)/(m−2)`` under white noise, so the white noise it implies must
  agree with the fitted ``N`` within 3 of its standard deviations
  (``√(2/(m−2))/2`` relative, with ``N``'s bootstrap spread).
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

import h5py
import numpy as np
import pytest
from conftest import good_calibration

import data_synth as ds
from calibfit.core.noise_model import (
    FLICKER_PLATEAU,
    TERMS,
    FlickerProcess,
    NoiseTerms,
    allan_variance,
    simulate,
)
from calibfit.io.coefficients import write_coefficients
from calibfit.io.noise_file import FIGURES, SCHEMA, read_noise_file
from calibfit.windows.allan import confidence, overlapping_adev
from calibfit.windows.noise_terms import analyse_axis, fit_avar

#: The simulated soak: white, bias instability and random walk each dominate a decade.
SOAK = {"rate_hz": 10.0, "duration_s": 3600.0, "bias_instability_mg": 0.075,
        "bias_rw_mg": 0.0086}
HEADLINE = {"white": "white_raw_sqrt_s", "bias_instability": "bias_instability_raw",
            "random_walk": "random_walk_raw_per_sqrt_s"}


def test_model_terms_have_the_ieee_slopes() -> None:
    tau = np.array([1.0, 4.0])
    for terms, slope in ((NoiseTerms(quantization=1.0), -1.0), (NoiseTerms(white=1.0), -0.5),
                         (NoiseTerms(bias_instability=1.0), 0.0),
                         (NoiseTerms(random_walk=1.0), 0.5), (NoiseTerms(ramp=1.0), 1.0)):
        adev = np.sqrt(allan_variance(terms, tau))
        assert math.log(adev[1] / adev[0]) / math.log(4.0) == pytest.approx(slope)
    assert np.sqrt(allan_variance(NoiseTerms(white=2.0), [1.0]))[0] == pytest.approx(2.0)
    assert np.sqrt(allan_variance(NoiseTerms(random_walk=2.0), [3.0]))[0] == pytest.approx(2.0)
    with pytest.raises(ValueError, match="white"):
        NoiseTerms(white=-1.0)


def test_fit_recovers_an_exact_curve_and_drops_absent_terms() -> None:
    tau = 2.0 ** np.arange(-3, 11)
    truth = NoiseTerms(quantization=0.05, white=0.3, bias_instability=0.05, random_walk=0.004)
    edf = np.full(tau.size, 1000.0)
    c = fit_avar(tau, allan_variance(truth, tau), edf)
    assert np.sqrt(c) == pytest.approx(truth.as_array(), rel=1e-5, abs=1e-12)
    # without a ramp in the data, fitting it too leaves it at 0
    c = fit_avar(tau, allan_variance(truth, tau), edf, TERMS)
    assert c[4] == 0.0
    white = NoiseTerms(white=0.3)
    c = fit_avar(tau, allan_variance(white, tau), edf)
    assert np.sqrt(c) == pytest.approx(white.as_array(), rel=1e-6, abs=1e-12)
    # a term far below what the points resolve (2.7 % of σ² at the first τ, ν = 50) is dropped
    faint = NoiseTerms(quantization=0.01, white=0.3)
    c = fit_avar(tau, allan_variance(faint, tau), np.full(tau.size, 50.0))
    assert c[0] == 0.0 and math.sqrt(c[1]) == pytest.approx(0.3, rel=0.01)


def test_flicker_plateau_drawn_in_chunks() -> None:
    rate, n = 1.0, 200_000
    fp = FlickerProcess([1.0, 2.0], rate, 1e6, np.random.default_rng(3))
    x = np.concatenate([fp.draw(n // 4) for _ in range(4)])  # the state carries over
    m = np.array([2, 8, 32, 128])
    for j, b in enumerate((1.0, 2.0)):
        tau, adev = overlapping_adev(x[:, j], rate, m)
        curve = confidence(tau, adev, n, rate, np.full(m.size, -1))
        plateau = FLICKER_PLATEAU * b
        half = np.maximum(curve.hi - adev, adev - curve.lo)
        assert np.all(np.abs(adev - plateau) <= 3 * half + 0.02 * plateau), (adev / plateau)


def test_white_noise_adev_and_interval() -> None:
    rate, n, N = 50.0, 50_000, 0.3
    x = simulate(NoiseTerms(white=N), n, rate, np.random.default_rng(1))
    tau, adev = overlapping_adev(x, rate)
    assert tau[-1] <= n / rate / 4
    curve = confidence(tau, adev, n, rate, np.zeros(tau.size, dtype=np.int64))
    truth = N / np.sqrt(tau)
    inside = (curve.lo <= truth) & (truth <= curve.hi)
    # 68 % intervals, correlated across τ: most of them, not all
    assert inside.mean() >= 0.5
    assert np.all(np.abs(adev - truth) <= 4 * (curve.hi - curve.lo) / 2)


@pytest.fixture(scope="module")
def soak(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict]:
    """A simulated 1-hour soak (10 Hz) and its truth's noise terms."""
    path = tmp_path_factory.mktemp("soak") / "soak.h5"
    scen = ds.make_scenario("static-soak", seed=11, unit_seed=5, **SOAK)
    ds.write_scenario(scen, path)
    return path, scen.truth.fit["noise_terms_raw"]


@pytest.fixture(scope="module")
def soak_json(soak: tuple[Path, dict], tmp_path_factory: pytest.TempPathFactory) -> dict:
    import contextlib
    import io

    from calibfit.cli import main  # in-process, as the cli fixture (module scope here)

    path, _ = soak
    out = tmp_path_factory.mktemp("noise") / "noise.json"
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        status = main(["noise", str(path), "--json", "--bootstrap", "50", "--seed", "2",
                       "-o", str(out)])
    assert status == 0
    doc = json.loads(buf.getvalue())
    assert json.loads(out.read_text()) == doc  # -o writes the same object
    return doc


def test_soak_recovers_the_simulated_terms(soak: tuple[Path, dict], soak_json: dict) -> None:
    _, truth = soak
    rec = soak_json["recordings"]["static"]
    assert rec["sensor"] == "accelerometer"
    assert rec["stretch"]["how"] == "longest of 1 static window(s)"
    assert rec["stretch"]["duration_s"] == pytest.approx(3600 - 0.4 - 0.1, abs=0.2)
    for j, ax in enumerate("xyz"):
        a = rec["axes"][ax]
        for term, key in HEADLINE.items():
            t = a["terms"][term]
            assert t["resolved"] and a[key] == t["value"]
            assert abs(t["value"] - truth[key][j]) <= 3 * t["std"], (ax, term, t, truth[key][j])
        # averaging stops helping where the random walk takes over from the floor
        assert a["bias_instability_tau_s"] is not None
        assert 5.0 < a["optimal_tau_s"] <= a["bias_instability_tau_s"] < 200.0


def test_noise_json_schema(soak_json: dict, soak: tuple[Path, dict], tmp_path: Path) -> None:
    assert soak_json["schema"] == SCHEMA == "calibfit-noise/1"
    for ax in ("x", "y", "z"):
        a = soak_json["recordings"]["static"]["axes"][ax]
        for key in (*FIGURES, "sample_rate_hz", "units", "adev", "fit", "window_check"):
            assert key in a
        assert a["sample_rate_hz"] == 10.0 and a["units"] == "counts"
        assert a["quantization_raw"] is None  # rounded samples: white, not Q
        n = len(a["adev"]["tau_s"])
        assert n >= 10 and all(len(a["adev"][k]) == n for k in ("adev", "lo", "hi", "edf"))
        assert all(lo < v < hi for lo, v, hi in zip(a["adev"]["lo"], a["adev"]["adev"],
                                                   a["adev"]["hi"], strict=True))
        assert a["fit"]["tau_range_s"] == [a["adev"]["tau_s"][0], a["adev"]["tau_s"][-1]]
    path = tmp_path / "n.json"
    path.write_text(json.dumps(soak_json))
    nf = read_noise_file(path)
    fig = nf.recordings["static"].axes["y"]
    assert fig.white_raw_sqrt_s == soak_json["recordings"]["static"]["axes"]["y"][
        "white_raw_sqrt_s"]
    assert fig.sample_rate_hz == 10.0


def test_window_check_on_the_soak(soak_json: dict) -> None:
    for ax in ("x", "y", "z"):
        c = soak_json["recordings"]["static"]["axes"][ax]["window_check"]
        # an hour of bias instability and random walk: the batch means (225 s batches) see
        # far more than white noise, and so does the fitted model at that scale
        assert c["ratio"] > 1.0 + 3 * c["ratio_sd"] and c["own_ratio"] > 1.0 + 3 * c["own_ratio_sd"]
        assert c["model_at_batch"] > 5.0


def _coverage(n_units: int) -> tuple[float, int]:
    truth = NoiseTerms(white=0.2, bias_instability=0.15, random_walk=0.017)
    hits = total = 0
    for s in range(n_units):
        x = simulate(truth, 36_000, 10.0, np.random.default_rng([7, s]))
        a = analyse_axis(x, 10.0, 40, np.random.default_rng([8, s]))
        err = np.abs(a.terms.as_array() - truth.as_array())[1:4]
        hits += int(np.sum(err <= 2 * a.std[1:4]))
        total += 3
    return hits / total, total


@pytest.mark.slow
def test_two_sigma_intervals_cover() -> None:
    n_units = 40 if os.environ.get("CALIBFIT_FULL") == "1" else 5
    cov, total = _coverage(n_units)
    # 95 % nominal; measured 0.96 over 40 units (N 0.875, B and K 1.0: K's is conservative)
    floor = 0.95 - 3.5 * math.sqrt(0.95 * 0.05 / total)
    assert cov >= floor, (cov, total)


def test_real_recordings_agree_with_their_window_covariance(cli, real_data_dir: Path) -> None:
    mpu = real_data_dir / "mpu6050_tomisuarez2" / "calibration_session.csv"
    imu = real_data_dir / "imucal_annotated" / "annotated_session.csv"
    status, out, err = cli("noise", mpu, imu, "--json", "--bootstrap", "20")
    assert status == 0, err
    doc = json.loads(out)
    m = doc["recordings"]["calibration_session"]
    # the initial still period (36.5 s) is the longest static window
    assert m["stretch"]["start"] < 100 and 35.0 < m["stretch"]["duration_s"] < 38.0
    i = doc["recordings"]["annotated_session"]
    for rec in (m, i):
        for ax in ("x", "y", "z"):
            a = rec["axes"][ax]
            c = a["window_check"]
            assert a["white_raw_sqrt_s"] is not None
            assert abs(c["own_ratio"] - 1.0) <= 3 * c["own_ratio_sd"], (ax, c)
    # imucal: the pooled factor is 1 and the covariance the fit uses agrees with N
    for ax in ("x", "y", "z"):
        c = i["axes"][ax]["window_check"]
        assert c["inflation"] == 1.0 and abs(c["ratio"] - 1.0) <= 3 * c["ratio_sd"]
    # mpu6050: the fit's pooled factor (its hand-placed windows wobble) overstates the
    # still period's covariance, which the check shows (docs/noise.md)
    for ax in ("x", "y", "z"):
        c = m["axes"][ax]["window_check"]
        assert c["inflation"] > 1.5 and c["ratio"] > 1.0 + 3 * c["ratio_sd"]


def test_plot_and_table(cli, soak: tuple[Path, dict], tmp_path: Path) -> None:
    path, _ = soak
    png = tmp_path / "adev.png"
    status, out, err = cli("noise", path, "--bootstrap", "10", "--plot", png)
    assert status == 0, err
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "static" in out and "N [raw·√s]" in out and f"wrote figure {png}" in out


def test_report_noise_section(cli, soak_json: dict, tmp_path: Path) -> None:
    coeffs, noise, html = tmp_path / "c.json", tmp_path / "n.json", tmp_path / "r.html"
    write_coefficients(good_calibration(), coeffs)
    noise.write_text(json.dumps(soak_json))
    status, _, err = cli("report", coeffs, "--noise", noise, "-o", html)
    assert status == 0, err
    page = html.read_text()
    assert 'id="noise"' in page and "Noise (Allan deviation)" in page and "ADEV" in page
    n = soak_json["recordings"]["static"]["axes"]["x"]["terms"]["white"]["value"]
    assert f"{n:.4g}" in page
    status, out, _ = cli("report", coeffs, "--noise", noise)
    assert status == 0 and "[[Noise (Allan deviation" in out and f"{n:.4g}" in out
    noise.write_text(json.dumps({"schema": "other/1"}))
    status, _, err = cli("report", coeffs, "--noise", noise, "-o", html)
    assert status == 2 and "schema" in err and str(noise) in err


def test_gyroscope_dataset(cli, tmp_path: Path) -> None:
    rate, n = 100.0, 20_000
    path = tmp_path / "gyro.h5"
    rng = np.random.default_rng(4)
    with h5py.File(path, "w") as fh:
        g = fh.create_group("recordings/still")
        g.attrs.update(sensor_id="G1", sample_rate_hz=rate, raw_units="counts",
                       gyro_units="rad/s")
        g["time"] = np.arange(n) / rate
        g["raw"] = rng.normal(0, 1, (n, 3))
        g["gyro"] = rng.normal(0, 1e-3, (n, 3)) * math.sqrt(rate)  # N = 1e-3 rad/s·√s
        g["pose"] = np.zeros(n, dtype=np.int64)
    status, out, err = cli("noise", path, "--sensor", "gyroscope", "--json", "--bootstrap", "20")
    assert status == 0, err
    rec = json.loads(out)["recordings"]["still"]
    assert rec["sensor"] == "gyroscope" and rec["axes"]["x"]["units"] == "rad/s"
    for ax in ("x", "y", "z"):
        a = rec["axes"][ax]
        assert abs(a["white_raw_sqrt_s"] - 1e-3) <= 3 * a["terms"]["white"]["std"]
        assert a["bias_instability_raw"] is None and a["random_walk_raw_per_sqrt_s"] is None
        assert a["optimal_tau_s"] is None  # white only: averaging still helps at the end
        c = a["window_check"]  # white noise, one window: the window covariance is N²/T
        assert c["inflation"] == 1.0 and abs(c["ratio"] - 1.0) <= 3 * c["ratio_sd"]
        assert abs(c["model_at_batch"] - 1.0) < 1e-9
    status, out, err = cli("noise", path, "--stretch", "whole", "--ramp", "--json",
                           "--bootstrap", "10")
    assert status == 0, err
    rec = json.loads(out)["recordings"]["still"]
    st = rec["stretch"]
    assert st["how"] == "whole recording" and st["n_samples"] == n - 2 * 20  # 0.2 s trimmed
    x = rec["axes"]["x"]
    assert "ramp" in x["fit"]["terms"] and x["ramp_raw_per_s"] is None  # white noise: no drift
    status, _, err = cli("noise", path, "--sensor", "magnetometer")
    # read as every verb reads the triad: the recording without 'mag' is named
    assert status == 2 and "field 'mag': dataset is missing" in err and str(path) in err


def test_bad_input(cli, tmp_path: Path) -> None:
    csv = tmp_path / "a.csv"
    csv.write_text("time,raw_x,raw_y,raw_z\n" + "".join(
        f"{k / 100:.2f},{k % 7},{(3 * k) % 5},{(k * k) % 11}\n" for k in range(300)))
    status, _, err = cli("noise", csv, "--sensor", "gyroscope")
    assert status == 2 and err.startswith("calibfit: error:") and str(csv) in err
    status, _, err = cli("noise", csv, "--bootstrap", "3")
    assert status == 2 and "--bootstrap" in err
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"schema": "calibfit-noise/9", "recordings": {}}))
    with pytest.raises(Exception, match="newer"):
        read_noise_file(bad)
    bad.write_text(json.dumps({"schema": SCHEMA, "recordings": {"r": {"axes": {
        ax: {"sample_rate_hz": 10.0} for ax in "xyz"}}}}))
    with pytest.raises(Exception, match="white_raw_sqrt_s"):
        read_noise_file(bad)


def test_synth_default_has_no_flicker() -> None:
    a = ds.make_scenario("rig6", seed=3, unit_seed=3)
    b = ds.make_scenario("rig6", seed=3, unit_seed=3, bias_instability_mg=0.0)
    assert np.array_equal(a.recordings[0].raw, b.recordings[0].raw)
    c = ds.make_scenario("rig6", seed=3, unit_seed=3, bias_instability_mg=0.05)
    assert not np.array_equal(a.recordings[0].raw, c.recordings[0].raw)
    assert c.truth.fit["noise_terms_raw"]["bias_instability_raw"][0] == pytest.approx(
        0.05 * 9.80665e-3 * abs(c.truth.terms[6, 0]))


def test_a_flight_log_gyroscope_is_read_as_every_verb_reads_it(cli, real_data_dir: Path) -> None:
    """``noise`` reads a triad through the shared reader: a PX4 log's gyroscope stream too."""
    log = real_data_dir / "px4_ulog" / "sample_px4_events.ulg"
    status, out, err = cli("noise", log, "--sensor", "gyroscope", "--json", "--bootstrap", "10")
    assert status == 0, err
    (name, rec), = json.loads(out)["recordings"].items()
    assert name.endswith("sensor_gyro.0") and rec["sensor"] == "gyroscope"
    assert rec["axes"]["x"]["units"] == "rad/s" and rec["stretch"]["n_samples"] > 0
