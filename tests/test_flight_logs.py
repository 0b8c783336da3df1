"""Flight-controller logs: PX4 ULog and ArduPilot DataFlash in, through every verb.

Simulated tumbles are written by ``data_synth.flightlog_out`` in each format
and fitted like the same data in HDF5; the real PX4 logs of
``../shared/real_data/px4_ulog`` (skipped when absent) check topics,
instances, units, device ids, time base, still periods and the refusal of
a log that holds one orientation.

Tolerances. A log stores the driver's m/s² output as float32: rounding of
at most half an ulp, ulp(9.8 m/s²) = 9.5e-7 m/s² (1e-4 mg), uniform, so an
error of variance ulp²/12 per sample against a white noise of 1.4 mg per
sample (0.14 mg/√Hz at 100 Hz bandwidth): the rounding moves each estimate
by about 1e-4 / 1.4 ≈ 7e-5 of its standard deviation. The tests allow
1e-3 σ. The same float32 data in HDF5 and in a log give the same fit to
float64 rounding (1e-9 relative here).
"""

from __future__ import annotations

import json
import warnings
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from calibfit.app.flightlogs import compare_params, distinct_orientations, identity_calibration
from calibfit.app.pipeline import collect_windows, fit_recordings
from calibfit.core.errors import CalibfitError
from calibfit.core.options import FitOptions, LogOptions
from calibfit.core.vehicle_cal import ardupilot_cal, px4_cal
from calibfit.io.hdf5 import write_hdf5
from calibfit.io.readers import read_flight_log, read_recordings
from data_synth import make_scenario
from data_synth.flightlog_out import dataflash_bytes, log_bytes, site_for_gravity, ulog_bytes

NO_MCMC = FitOptions(mcmc=False, progress=False)
FORMATS = (".ulg", ".bin", ".log")


@pytest.fixture(scope="module")
def tumble():
    """An 18-pose hand tumble (labels kept for the comparison), raw in m/s² (driver output)."""
    return make_scenario("hand18", seed=1, unit_seed=18, raw_units="m/s^2").recordings[0]


@pytest.fixture(scope="module")
def logs(tumble, tmp_path_factory):
    folder = tmp_path_factory.mktemp("logs")
    out = {}
    for suffix in FORMATS:
        path = folder / f"tumble{suffix}"
        path.write_bytes(log_bytes(suffix, tumble))
        out[suffix] = path
    return out


def _read(path, **kw):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return read_recordings([path], log=LogOptions(**kw))[0]


def _worst_sigma(a, b):
    """Largest |a − b| over the coefficients, in units of a's standard deviation."""
    s = a.std
    d = np.abs(a.terms - b.terms)
    fixed = s == 0
    assert np.all(d[fixed] == 0)  # fixed terms (frame) stay exactly 0
    return float(np.max(d[~fixed] / s[~fixed]))


# ------------------------------------------------------------------ readers
@pytest.mark.parametrize("suffix", FORMATS)
def test_log_reads_back_the_recording(tumble, logs, suffix):
    rec = _read(logs[suffix])
    assert rec.raw_units == "m/s^2" and rec.sample_rate_hz == 200.0
    assert rec.n_samples == tumble.n_samples
    np.testing.assert_allclose(rec.time, tumble.time, rtol=0, atol=1e-9)  # whole µs
    np.testing.assert_array_equal(rec.raw, tumble.raw.astype(np.float32))
    np.testing.assert_array_equal(rec.temperature, tumble.temperature.astype(np.float32))
    assert abs(rec.g_local - tumble.g_local) < 1e-8  # from the GPS fix, WGS84
    assert rec.attrs["device_id"] == (2490378 if suffix == ".ulg" else 3408162)
    assert rec.sensor_id.endswith(str(rec.attrs["device_id"]))


def test_site_for_gravity_inverts_normal_gravity():
    from calibfit.core.gravity import normal_gravity

    for g in (9.7803, 9.80665, 9.8321, 9.775, 9.835):
        lat, h = site_for_gravity(g)
        assert abs(normal_gravity(lat, h) - g) < 1e-10


@pytest.mark.parametrize("suffix", FORMATS)
def test_same_float32_data_in_hdf5_gives_the_same_fit(tumble, logs, suffix, tmp_path):
    """The log's data (float32 values, detected windows) in HDF5: the same fit to 1e-9."""
    log_rec = _read(logs[suffix])
    h5 = tmp_path / "same.h5"
    write_hdf5(h5, [replace(log_rec, name="tumble", source="", attrs={})])
    a = fit_recordings(read_recordings([h5]), NO_MCMC)
    b = fit_recordings([log_rec], NO_MCMC)
    np.testing.assert_allclose(b.terms, a.terms, rtol=1e-9, atol=1e-12)
    assert b.fit["device_id"] == log_rec.attrs["device_id"] and a.fit["device_id"] is None


@pytest.mark.parametrize("suffix", FORMATS)
def test_log_rounding_moves_the_fit_by_far_less_than_its_uncertainty(tumble, logs, suffix):
    """Same windows (the simulation's labels): float32 storage moves each term < 1e-3 σ.

    The time base is the simulation's too: whole µs agree with it to 1e-9 s
    (tested above), but a trim edge landing exactly on a sample may fall
    either side of it, which moves a window by one sample.
    """
    log_rec = replace(_read(logs[suffix]), pose=tumble.pose, time=tumble.time)
    a = fit_recordings([tumble], NO_MCMC)
    b = fit_recordings([log_rec], NO_MCMC)
    assert _worst_sigma(a, b) < 1e-3


def test_dataflash_acc_messages_with_imu_temperature(tumble, tmp_path):
    """``ACC`` (every sample, SampleUS) is preferred to ``IMU``; T from the nearest earlier IMU."""
    path = tmp_path / "acc.bin"
    path.write_bytes(dataflash_bytes(tumble, acc=True))
    log = read_flight_log(path)
    assert {s.label for s in log.streams} == {"ACC[0]", "IMU[0]"}
    rec = _read(path)
    assert rec.attrs["log_topic"] == "ACC" and rec.n_samples == tumble.n_samples
    np.testing.assert_allclose(rec.time, tumble.time, atol=1e-9)  # SampleUS, not TimeUS
    np.testing.assert_array_equal(rec.raw, tumble.raw.astype(np.float32))
    imu_t = tumble.temperature.astype(np.float32)[::4]
    np.testing.assert_array_equal(rec.temperature, np.repeat(imu_t, 4)[:tumble.n_samples])
    assert _read(path, topic="IMU").n_samples == len(imu_t)


def test_several_instances_warn_and_list_them(tumble):
    from calibfit.io.flightlog import AccelStream, FlightLog, choose_stream

    t = np.arange(10, dtype=np.int64) * 5000
    streams = tuple(AccelStream("sensor_accel", k, t, np.zeros((10, 3)), None, 100 + k, False)
                    for k in (1, 0))
    log = FlightLog(Path("x.ulg"), "ulog", "px4", streams, (), {})
    with pytest.warns(UserWarning, match=r"instances 0 \(device 100\), 1 \(device 101\); "
                      r"using instance 0"):
        assert choose_stream(log).instance == 0
    assert choose_stream(log, LogOptions(instance=1)).device_id == 101
    with pytest.raises(CalibfitError, match="no instance 2"):
        choose_stream(log, LogOptions(instance=2))


def test_damaged_logs_are_read_or_refused_in_one_line(logs, cli, tmp_path):
    """A log cut short (power lost while logging): what is left is read, or exit 2."""
    for suffix in FORMATS:
        data = logs[suffix].read_bytes()
        cut = tmp_path / f"cut{suffix}"
        cut.write_bytes(data[: len(data) // 2 + 7])  # mid-message
        status, text, err = cli("inspect", cut, "--json")
        assert status in (0, 2), err
        if status == 0:
            doc = json.loads(text)["files"][0]
            n = doc["accelerometers"][0]["samples"]
            assert 0 < n < 15750
        else:
            assert err.startswith("calibfit: error:") and err.count("\n") == 1


def test_inspect_hdf5_recordings(tumble, cli, tmp_path):
    h5 = tmp_path / "t.h5"
    write_hdf5(h5, [tumble])
    status, text, err = cli("inspect", h5, "--json")
    assert status == 0, err
    rec = json.loads(text)["files"][0]["recordings"][0]
    assert rec["recording"] == "tumble" and rec["pose_labels"] is True
    assert len(rec["still_periods"]) == 18


def test_text_and_binary_dataflash_agree(logs):
    a, b = _read(logs[".bin"]), _read(logs[".log"])
    np.testing.assert_array_equal(a.raw, b.raw)
    np.testing.assert_array_equal(a.time, b.time)


# ------------------------------------------------------------------ the vehicle's calibration
PX4_PARAMS = {"CAL_ACC0_ID": 2490378, "CAL_ACC0_XOFF": 0.12, "CAL_ACC0_YOFF": -0.3,
              "CAL_ACC0_ZOFF": 0.05, "CAL_ACC0_XSCALE": 1.01, "CAL_ACC0_YSCALE": 0.98,
              "CAL_ACC0_ZSCALE": 1.003, "TC_A_ENABLE": 1, "TC_A0_ID": 2490378,
              "TC_A0_TREF": 25.0, "TC_A0_TMIN": 10.0, "TC_A0_TMAX": 40.0,
              **{f"TC_A0_X{p}_{j}": 0.01 * (p + 1) * (j - 1) / 10**p for p in range(4)
                 for j in range(3)}}
AP_PARAMS = {"INS_ACCOFFS_X": 0.2, "INS_ACCOFFS_Y": -0.1, "INS_ACCOFFS_Z": 0.4,
             "INS_ACCSCAL_X": 1.02, "INS_ACCSCAL_Y": 0.99, "INS_ACCSCAL_Z": 1.001,
             "INS_TCAL1_ENABLE": 1, "INS_TCAL1_TMIN": 0.0, "INS_TCAL1_TMAX": 60.0,
             "INS_ACC1_CALTEMP": 30.0, "INS_TCAL1_ACC1_X": 1500.0, "INS_TCAL1_ACC2_Y": -40.0,
             "INS_TCAL1_ACC3_Z": 2.0}


@pytest.mark.parametrize("kind", ["px4", "ardupilot"])
def test_undo_inverts_correct_with_thermal_terms(kind):
    cal = px4_cal(PX4_PARAMS, 2490378) if kind == "px4" else ardupilot_cal(AP_PARAMS, 0)
    rng = np.random.default_rng(3)
    x = rng.normal(0, 9.8, (200, 3))
    t = np.sort(rng.uniform(-20, 70, 200))  # a ramp, inside and outside the clip range
    assert cal.thermal and not cal.is_identity
    np.testing.assert_allclose(cal.undo(cal.correct(x, t), t), x, rtol=0, atol=1e-12)


def test_correct_is_the_documented_rule_at_the_reference_temperature():
    """PX4 at TREF: (x − X0 − o)⊙s; ArduPilot at CALTEMP: (x − OFFS)⊙SCAL (float32 values)."""
    x = np.random.default_rng(4).normal(0, 9.8, (50, 3))
    f32 = lambda v: float(np.float32(v))  # noqa: E731
    p = PX4_PARAMS
    x0 = np.array([f32(p[f"TC_A0_X0_{j}"]) for j in range(3)])
    o = np.array([f32(p[f"CAL_ACC0_{a}OFF"]) for a in "XYZ"])
    s = np.array([f32(p[f"CAL_ACC0_{a}SCALE"]) for a in "XYZ"])
    got = px4_cal(p, 2490378).correct(x, np.full(50, 25.0))
    np.testing.assert_allclose(got, (x - x0 - o) * s, rtol=0, atol=1e-12)
    q = AP_PARAMS
    o = np.array([f32(q[f"INS_ACCOFFS_{a}"]) for a in "XYZ"])
    s = np.array([f32(q[f"INS_ACCSCAL_{a}"]) for a in "XYZ"])
    got = ardupilot_cal(q, 0).correct(x, np.full(50, 30.0))
    np.testing.assert_allclose(got, (x - o) * s, rtol=0, atol=1e-12)


def test_px4_small_stored_offsets_are_named_as_not_taken():
    """PX4's 0.01 change rule at boot: a 1 mg offset is stored but not applied."""
    small = {**PX4_PARAMS, "TC_A_ENABLE": 0, **{f"CAL_ACC0_{a}OFF": 0.004 for a in "XYZ"}}
    cal = px4_cal(small, 2490378)
    assert "CAL_ACC0_*OFF stored but not taken" in cal.describe()
    x = np.ones((3, 3))
    np.testing.assert_allclose(cal.correct(x) / np.array([1.01, 0.98, 1.003]), x, rtol=1e-6)


def test_px4_device_without_calibration_slot_is_uncalibrated():
    cal = px4_cal(PX4_PARAMS, 1234)
    assert cal.is_identity and "no CAL_ACCn_ID is device 1234" in cal.describe()


def test_px4_rotated_board_is_refused_by_name():
    with pytest.raises(CalibfitError) as exc:
        px4_cal({**PX4_PARAMS, "SENS_BOARD_ROT": 2}, 2490378)
    assert exc.value.field == "SENS_BOARD_ROT"


@pytest.mark.parametrize("kind", ["px4", "ardupilot"])
def test_undo_recovers_driver_output_from_corrected_stream(tumble, tmp_path, kind):
    if kind == "px4":
        path = tmp_path / "v.ulg"
        path.write_bytes(ulog_bytes(tumble, params=PX4_PARAMS))
        corrected = _read(path, topic="sensor_combined")
        undone = _read(path, topic="sensor_combined", calibration="undo")
    else:
        path = tmp_path / "v.bin"
        path.write_bytes(dataflash_bytes(tumble, params=AP_PARAMS))
        corrected = _read(path)
        undone = _read(path, calibration="undo")
    assert np.abs(corrected.raw - tumble.raw).max() > 0.05  # the calibration acted
    # float32 storage of the corrected values: |error| ≤ ulp(|a|)/2 ≈ 5e-7 m/s², times 1/s
    np.testing.assert_allclose(undone.raw, tumble.raw, rtol=0, atol=2e-6)


def test_corrected_stream_as_logged_warns(tumble, tmp_path):
    path = tmp_path / "v.ulg"
    path.write_bytes(ulog_bytes(tumble, params=PX4_PARAMS))
    with pytest.warns(UserWarning, match="already corrected by the vehicle's calibration"):
        read_recordings([path], log=LogOptions(topic="sensor_combined"))


# ------------------------------------------------------------------ command line
def test_every_verb_takes_a_log(logs, cli, tmp_path):
    ulg = logs[".ulg"]
    out = tmp_path / "unit.json"
    status, _, err = cli("fit", ulg, "-o", out, "--no-mcmc", "--quiet")
    assert status == 0, err
    doc = json.loads(out.read_text())
    assert doc["fit"]["device_id"] == 2490378 and doc["raw_units"] == "m/s^2"
    status, text, err = cli("validate", out, logs[".bin"], "--json")
    assert status == 0, err
    assert json.loads(text)["overall"]["norm_residual_mg_rms"] < 0.2
    status, _, err = cli("apply", out, ulg, "-o", tmp_path / "a.h5")
    assert status == 0, err
    status, _, err = cli("fit", ulg, "-o", tmp_path / "x.json", "--instance", "3")
    assert status == 2 and err.count("\n") == 1 and "has no instance 3" in err
    status, _, err = cli("fit", ulg, "-o", tmp_path / "x.json", "--log-topic", "IMU")
    assert status == 2 and "has no IMU" in err


def test_validate_usage_errors(logs, cli, tmp_path):
    out = tmp_path / "unit.json"
    assert cli("fit", logs[".ulg"], "-o", out, "--no-mcmc", "--quiet")[0] == 0
    status, _, err = cli("validate", out)
    assert status == 2 and "needs at least one INPUT" in err
    status, _, err = cli("validate", out, logs[".bin"], "--params", tmp_path / "p.params")
    assert status == 2 and "--params is used with --as-logged" in err
    status, _, err = cli("validate", "--as-logged", out)
    assert status == 2 and "not one" in err and err.count("\n") == 1


def test_not_a_log_is_refused_in_one_line(cli, tmp_path):
    bad = tmp_path / "flight.ulg"
    bad.write_bytes(b"not a log at all")
    status, _, err = cli("fit", bad, "-o", tmp_path / "x.json")
    assert status == 2 and err.startswith("calibfit: error:") and "ULog" in err
    bad = tmp_path / "flight.bin"
    bad.write_bytes(b"\x00" * 100)
    status, _, err = cli("inspect", bad)
    assert status == 2 and "neither a PX4 ULog nor an ArduPilot DataFlash log" in err


def test_inspect_lists_what_the_log_holds(logs, cli):
    status, text, err = cli("inspect", logs[".ulg"], logs[".bin"], "--json")
    assert status == 0, err
    ulg, binary = json.loads(text)["files"]
    assert [(s["topic"], s["instance"]) for s in ulg["accelerometers"]] == [
        ("sensor_accel", 0), ("sensor_combined", 0)]
    assert ulg["chosen"]["topic"] == "sensor_accel"
    assert ulg["accelerometers"][0]["device_id"] == 2490378
    assert ulg["accelerometers"][0]["rate_hz"] == pytest.approx(200.0)
    assert "CAL_ACC0_XOFF" in ulg["calibration_parameters"]
    assert len(ulg["still_periods"]) == 18  # the 18 holds of the tumble
    assert binary["firmware"] == "ardupilot" and binary["chosen"]["topic"] == "IMU"
    status, text, _ = cli("inspect", logs[".log"])
    assert status == 0 and "still periods: 18" in text


def test_check_after_loading_says_whether_in_effect(tumble, cli, tmp_path):
    """The second log: before loading, after loading the export, and the params compared."""
    first = tmp_path / "first.ulg"
    first.write_bytes(ulog_bytes(tumble))
    unit = tmp_path / "unit.json"
    assert cli("fit", first, "-o", unit, "--no-mcmc", "--quiet")[0] == 0
    params = tmp_path / "unit.params"
    status, _, err = cli("export", unit, "--format", "px4", "-o", params)
    assert status == 0, err
    check = tmp_path / "check.ulg"
    check.write_bytes(ulog_bytes(tumble, params=compare_params_values(params)))
    status, text, err = cli("validate", "--as-logged", check, "--params", params, "--json")
    assert status == 0, err
    after = json.loads(text)
    assert after["params_check"][str(check)]["in_effect"]
    status, text, _ = cli("validate", "--as-logged", first, "--params", params, "--json")
    before = json.loads(text)
    assert not before["params_check"][str(first)]["in_effect"]
    # the uncalibrated unit is off by tens of mg; the loaded export leaves what it dropped
    b, a = (d["overall"]["norm_residual_mg_rms"] for d in (before, after))
    assert b > 10 and a < b / 5


def compare_params_values(path: Path) -> dict[str, float]:
    from calibfit.app.flightlogs import read_param_file

    return read_param_file(path)


def test_identity_calibration_is_identity():
    cal = identity_calibration("u")
    from calibfit.core import model

    x = np.array([[1.0, -2.0, 9.8]])
    np.testing.assert_allclose(model.forward(x, cal.terms, np.array([25.0]), cal.b_d), x)


# ------------------------------------------------------------------ real PX4 logs
@pytest.fixture
def px4_logs(real_data_dir):
    folder = real_data_dir / "px4_ulog"
    if not folder.is_dir():
        pytest.skip("px4_ulog real logs absent")
    return folder


@pytest.mark.real_data
def test_real_sample_ulg(px4_logs):
    log = read_flight_log(px4_logs / "sample.ulg")
    assert [s.label for s in log.streams] == ["sensor_combined[0]"]
    assert log.streams[0].device_id == 1245450  # CAL_ACC_PRIME (no sensor_selection then)
    assert log.streams[0].corrected and log.site is None
    assert len(log.dropouts_s) == 4
    with pytest.warns(UserWarning) as seen:
        rec = read_recordings([px4_logs / "sample.ulg"])[0]
    text = " ".join(str(w.message) for w in seen)
    assert "8 gap(s)" in text and "already corrected" in text and "CAL_ACC0_* offsets" in text
    assert rec.sample_rate_hz == pytest.approx(250.0) and rec.raw_units == "m/s^2"
    assert rec.g_local == 9.80665 and rec.temperature is None
    assert rec.time[-1] == pytest.approx(68.9, abs=0.2)


@pytest.mark.real_data
def test_real_events_log_topics_ids_and_still_periods(px4_logs):
    path = px4_logs / "sample_px4_events.ulg"
    log = read_flight_log(path)
    assert [s.label for s in log.streams] == ["sensor_accel[0]", "sensor_combined[0]"]
    accel = log.streams[0]
    assert accel.device_id == 1310988 and not accel.corrected
    assert log.streams[1].device_id == 1310988  # sensor_selection names the primary
    assert log.site is not None and log.site[0] == pytest.approx(47.3977, abs=1e-3)
    names = {t.name for t in log.topics}
    assert {"sensor_gyro", "sensor_mag", "vehicle_land_detected"} <= names
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        rec = read_recordings([path], log=LogOptions(topic="sensor_combined"))[0]
    assert rec.sample_rate_hz == pytest.approx(250.0)
    wins = collect_windows([rec])
    assert wins, "the vehicle stands still on the ground before take-off"
    norms = [np.linalg.norm(w.mean) for w in wins]
    assert max(abs(n - rec.g_local) for n in norms) < 0.1  # still: |a| ≈ g
    assert distinct_orientations(wins) == 1


@pytest.mark.real_data
@pytest.mark.parametrize("name", ["sample.ulg", "sample_px4_events.ulg"])
def test_real_flight_log_fit_names_missing_poses(px4_logs, cli, tmp_path, name):
    status, _, err = cli("fit", px4_logs / name, "-o", tmp_path / "x.json", "--no-mcmc")
    lines = [ln for ln in err.splitlines() if ln.startswith("calibfit: error:")]
    assert status == 2 and len(lines) == 1
    assert "field 'poses'" in lines[0] and "1 orientation(s)" in lines[0]
    assert "--bias-only" in lines[0] and "tumble" in lines[0]
    assert not (tmp_path / "x.json").exists()


def test_compare_params_reads_signed_ids(tmp_path):
    p = tmp_path / "u.params"
    p.write_text("1\t1\tCAL_ACC0_ID\t-1294967296\t6\n1\t1\tCAL_ACC0_XOFF\t0.1\t9\n")
    cmp = compare_params(p, {"CAL_ACC0_ID": 3000000000, "CAL_ACC0_XOFF": 0.1})
    assert cmp.in_effect
    cmp = compare_params(p, {"CAL_ACC0_ID": 3000000000, "CAL_ACC0_XOFF": 0.2})
    assert not cmp.in_effect and cmp.differing[0][0] == "CAL_ACC0_XOFF"
