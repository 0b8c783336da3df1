"""Gyroscope and magnetometer streams of flight logs (issue 15 item 1).

One simulated unit (``data_synth.imu.static_tumble``), its three triads
turned into driver units (m/s², rad/s, gauss or milligauss) and rounded to
float32, written once as contract HDF5 and once as each log format
(``data_synth.flightlog_out``). A log must read back the HDF5 numbers
exactly (ULog and ``GYR`` store float32; ArduPilot's ``MAG`` stores whole
milligauss, so there the bound is half a milligauss, 0.05 µT), and the same
numbers must give the same fit (float64 rounding: 1e-9 relative; the
hand-tumble gyroscope fit, whose site differs by the log's GPS fix, to 1e-6
of a standard deviation). The real
PX4 log of ``../shared/real_data/px4_ulog`` (skipped when absent) checks
topics, device ids and units.
"""

from __future__ import annotations

import json
import warnings
from dataclasses import replace
from pathlib import Path

import h5py
import numpy as np
import pytest

import data_synth.imu as imu
from calibfit.app.pipeline import fit_files
from calibfit.core.errors import CalibfitError
from calibfit.core.model import COEFF_NAMES
from calibfit.core.options import FitOptions, LogOptions
from calibfit.core.recording import Recording
from calibfit.io.readers import read_flight_log, read_recordings
from data_synth.flightlog_out import (
    GYRO_DEVICE_ID,
    MAG_DEVICE_ID,
    dataflash_bytes,
    site_for_gravity,
    ulog_bytes,
)

FIELD_UT = 49.5
#: Counts per unit of the simulated unit (data_synth.imu._S_NOMINAL) → driver units.
_PER_MS2, _PER_RADS, _UT_PER_COUNT = 2048 / 9.80665, 131.0 * 180 / np.pi, 0.15


def _f32(x: np.ndarray) -> np.ndarray:
    return np.asarray(x, dtype=np.float32).astype(np.float64)


@pytest.fixture(scope="module")
def unit(tmp_path_factory: pytest.TempPathFactory) -> dict[str, object]:
    d = tmp_path_factory.mktemp("triads")
    sim = imu.static_tumble(imu.draw_imu(7), 3, n_holds=16, hold_s=3.0, field_ut=FIELD_UT)
    data = sim.datasets
    accel = _f32(data["raw"] / _PER_MS2)
    gyro = _f32(data["gyro"] / _PER_RADS)
    gauss = _f32(data["mag"] * _UT_PER_COUNT / 100.0)  # 1 gauss = 100 µT
    mgauss = np.round(data["mag"] * _UT_PER_COUNT * 10.0)  # whole milligauss (int16 MAG)
    g = float(sim.attrs["g_local"])
    rec = Recording(name="tumble", sensor_id="sim", sample_rate_hz=100.0, raw_units="m/s^2",
                    time=data["time"], raw=accel, g_local=g)
    t_us = np.round(data["time"] * 1e6)  # the log's time base: whole µs
    lat, height = site_for_gravity(g)
    h5 = d / "tumble.h5"
    with h5py.File(h5, "w") as fh:
        grp = fh.create_group("recordings/tumble")
        grp.attrs.update({"sensor_id": "sim", "sample_rate_hz": 100.0, "raw_units": "m/s^2",
                          "gyro_units": "rad/s", "mag_units": "gauss", "g_local": g,
                          "field_ut": FIELD_UT, "temperature_c": 25.0,
                          # the log's GPS fix (Earth's rate in the gyroscope fit)
                          "latitude_deg": lat, "height_m": height})
        for k, v in (("time", (t_us - t_us[0]) * 1e-6), ("raw", accel), ("gyro", gyro),
                     ("mag", gauss)):
            grp.create_dataset(k, data=v)
    paths = {"h5": h5, "ulg": d / "tumble.ulg", "bin": d / "tumble.bin", "log": d / "tumble.log"}
    paths["ulg"].write_bytes(ulog_bytes(rec, gyro=gyro, mag=gauss))
    for key in ("bin", "log"):
        paths[key].write_bytes(dataflash_bytes(rec, gyro=gyro, mag=mgauss, text=key == "log"))
    return {"paths": paths, "gyro": gyro, "gauss": gauss, "mgauss": mgauss, "rec": rec}


def _read(path: Path, sensor: str, **kw: object) -> Recording:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return read_recordings([path], log=LogOptions(field_ut=FIELD_UT, **kw),
                               sensor=sensor)[0]


@pytest.mark.parametrize("fmt", ["ulg", "bin", "log"])
def test_gyroscope_reads_the_numbers_of_the_hdf5_file(unit, fmt) -> None:
    paths = unit["paths"]
    h5, lg = _read(paths["h5"], "gyroscope"), _read(paths[fmt], "gyroscope")
    firmware = "px4" if fmt == "ulg" else "ardupilot"
    assert lg.sensor == "gyroscope" and lg.raw_units == "rad/s" and lg.g_local == 1.0
    assert lg.sensor_id == f"{firmware}-gyro-{GYRO_DEVICE_ID}"
    assert lg.attrs["log_topic"] == ("sensor_gyro" if fmt == "ulg" else "GYR")
    np.testing.assert_array_equal(lg.raw, h5.raw)
    np.testing.assert_allclose(lg.time, h5.time, rtol=0, atol=0.5e-6)  # whole µs


@pytest.mark.parametrize("fmt", ["ulg", "bin", "log"])
def test_magnetometer_reads_the_numbers_of_the_hdf5_file(unit, fmt) -> None:
    lg = _read(unit["paths"][fmt], "magnetometer")
    assert lg.sensor == "magnetometer" and lg.g_local == FIELD_UT
    firmware = "px4" if fmt == "ulg" else "ardupilot"
    assert lg.sensor_id == f"{firmware}-mag-{MAG_DEVICE_ID}"
    if fmt == "ulg":
        assert lg.raw_units == "gauss"
        np.testing.assert_array_equal(lg.raw, _read(unit["paths"]["h5"], "magnetometer").raw)
    else:
        assert lg.raw_units == "mGauss"
        np.testing.assert_array_equal(lg.raw, unit["mgauss"])


def test_magnetometer_fit_from_a_log_is_the_hdf5_fit(unit) -> None:
    """Same float32 gauss in both files → same fit; S is gauss per µT (−0.01 nominal)."""
    opts = FitOptions(sensor="magnetometer", mcmc=False, progress=False)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        a = fit_files([unit["paths"]["h5"]], opts)
        b = fit_files([unit["paths"]["ulg"]], replace(opts, log=LogOptions(field_ut=FIELD_UT)))
    assert b.sensor_type == "magnetometer" and b.units_out == "uT"
    np.testing.assert_allclose(b.terms, a.terms, rtol=1e-9, atol=1e-12)
    k = COEFF_NAMES.index("S_X")
    s = b.terms[k:k + 3, 0]  # the simulated scale errors are within ±10 % (data_synth.imu)
    assert np.all((s < -0.01 * 0.85) & (s > -0.01 * 1.15))


def test_hand_tumble_gyroscope_fit_from_a_log_is_the_hdf5_fit(unit) -> None:
    """The log's gyroscope paired with its accelerometer stream: the HDF5 fit.

    The samples and windows are the same; the site comes from the log's GPS
    fix (latitude 48.0 against the HDF5's 47.99999999999781), so the two
    iterative fits end within their convergence of each other: 1e-6 of a
    standard deviation (measured 3e-8 σ, 2.7e-9 relative on M_XZ, with the
    windows' pooled noise covariance; 2e-9 σ, 1.6e-10 relative with their own).
    """
    opts = FitOptions(sensor="gyroscope", mcmc=False, progress=False)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        a = fit_files([unit["paths"]["h5"]], opts)
        b = fit_files([unit["paths"]["bin"]], opts)
    assert b.sensor_type == "gyroscope" and b.frame == "accelerometer"
    sd = np.asarray(a.std)
    np.testing.assert_array_equal(b.terms[sd == 0], a.terms[sd == 0])
    assert np.all(np.abs(b.terms - a.terms)[sd > 0] <= 1e-6 * sd[sd > 0])


def test_cli_magnetometer_fit_needs_the_field(unit, tmp_path, capsys) -> None:
    from calibfit.cli import main  # reason: the CLI entry point, as a user runs it

    ulg = unit["paths"]["ulg"]
    assert main(["fit", str(ulg), "--sensor", "magnetometer", "--no-mcmc", "-o",
                 str(tmp_path / "m.json")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--log-field-ut" in err
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert main(["fit", str(ulg), "--sensor", "magnetometer", "--no-mcmc", "--quiet",
                     "--log-field-ut", str(FIELD_UT), "-o", str(tmp_path / "m.json")]) == 0
    doc = json.loads((tmp_path / "m.json").read_text())
    assert doc["sensor_type"] == "magnetometer" and doc["raw_units"] == "gauss"


def test_ardupilot_calibration_undone_and_px4_applied(unit, tmp_path) -> None:
    """INS_GYROFFS and COMPASS_OFS/DIA in the log: undo gives the backend output back."""
    rec, gyro, mg = unit["rec"], unit["gyro"], unit["mgauss"]
    params = {"INS_GYROFFS_X": 0.01, "INS_GYROFFS_Y": -0.02, "INS_GYROFFS_Z": 0.005,
              "COMPASS_OFS_X": 40.0, "COMPASS_OFS_Y": -25.0, "COMPASS_OFS_Z": 10.0,
              "COMPASS_DIA_X": 1.05, "COMPASS_DIA_Y": 0.97, "COMPASS_DIA_Z": 1.0}
    path = tmp_path / "cal.bin"
    path.write_bytes(dataflash_bytes(rec, gyro=gyro, mag=mg, params=params))
    with pytest.warns(Warning, match="already corrected"):
        read_recordings([path], log=LogOptions(), sensor="gyroscope")
    g = _read(path, "gyroscope", calibration="undo")
    assert g.attrs["log_calibration"] == "undone: driver output"
    # GYR holds float32 of (w − offset): undo is exact to half a float32 ulp of the value
    ulp = np.spacing(np.abs(gyro).astype(np.float32)).astype(np.float64)
    assert np.all(np.abs(g.raw - gyro) <= ulp)
    m = _read(path, "magnetometer", calibration="undo")
    # MAG rounds D·(x + ofs) to whole mGauss: back through D⁻¹ that is ≤ 0.5/0.97 mGauss
    assert np.max(np.abs(m.raw - mg)) <= 0.5 / 0.97 + 1e-9
    ulg = tmp_path / "cal.ulg"
    ulg.write_bytes(ulog_bytes(rec, gyro=gyro, mag=unit["gauss"],
                               params={"CAL_GYRO0_XOFF": 0.02, "CAL_GYRO0_YOFF": 0.0,
                                       "CAL_GYRO0_ZOFF": 0.0}))
    v = _read(ulg, "gyroscope", calibration="vehicle")
    assert v.attrs["log_calibration"] == "applied: the vehicle's output"
    np.testing.assert_allclose(v.raw[:, 0], gyro[:, 0] - np.float32(0.02), rtol=0, atol=1e-12)
    np.testing.assert_array_equal(v.raw[:, 1:], gyro[:, 1:])


def test_a_rotated_board_is_refused_for_undo(unit, tmp_path) -> None:
    path = tmp_path / "rot.ulg"
    path.write_bytes(ulog_bytes(unit["rec"], gyro=unit["gyro"],
                                params={"SENS_BOARD_X_OFF": 1.0}))
    from calibfit.core.errors import RecordingError  # reason: only this test names it

    with pytest.raises(RecordingError, match="SENS_BOARD_X_OFF"):
        _read(path, "gyroscope", calibration="vehicle")


# ------------------------------------------------------------------ real PX4 log
@pytest.mark.real_data
def test_real_px4_gyroscope_and_magnetometer(real_data_dir) -> None:
    path = real_data_dir / "px4_ulog" / "sample_px4_events.ulg"
    if not path.is_file():
        pytest.skip("sample_px4_events.ulg absent")
    log = read_flight_log(path)
    gyro = [s for s in log.streams_of("gyroscope") if s.topic == "sensor_gyro"]
    mag = [s for s in log.streams_of("magnetometer") if s.topic == "sensor_mag"]
    assert gyro and mag and gyro[0].device_id and mag[0].device_id
    assert not gyro[0].corrected and not mag[0].corrected
    norm = np.linalg.norm(mag[0].xyz, axis=1)
    assert np.all((norm > 0.2) & (norm < 0.6))  # Earth's field: 0.22–0.67 gauss, here 0.48
    # on the ground: the rate is the zero-rate offset and noise, well under 2 °/s
    assert np.linalg.norm(np.median(gyro[0].xyz, axis=0)) < np.radians(2.0)
    g = _read(path, "gyroscope")
    assert g.sensor_id == f"px4-gyro-{gyro[0].device_id}" and g.raw_units == "rad/s"
    m = _read(path, "magnetometer")
    assert m.raw_units == "gauss" and m.attrs["device_id"] == mag[0].device_id
    with pytest.raises(CalibfitError, match="different time bases"):
        fit_files([path], FitOptions(sensor="gyroscope", mcmc=False, progress=False))
