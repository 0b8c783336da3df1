"""Each export's printed loss equals the worst difference of the written file run through the
firmware's code path (calibfit.core.firmware), parsed the way the ground station loads it.

The files are read back independently of calibfit's own parsers: ``.params`` with a loader
written here after QGroundControl's ``ParameterManager::readParametersFromStream``, ``.parm``
with ``pymavlink.mavparm.MAVParmDict().load()``, the VectorNav command by hand. PX4's 1 °C
republish rule is applied as the firmware does, over a sample sequence
(:func:`calibfit.core.firmware.px4.published_temperatures`), not as the loss does (held
temperatures directly).
"""

from __future__ import annotations

import contextlib
import dataclasses
import io
import math
import re
import warnings

import numpy as np
import pytest
from test_export_common import K_NOMINAL, make_cal

from calibfit.core import model
from calibfit.core.calibration import Calibration
from calibfit.core.errors import CalibfitError
from calibfit.core.firmware import ardupilot as ap
from calibfit.core.firmware import px4
from calibfit.core.firmware import vectornav as vn
from calibfit.outputs.export import ExportOptions, export_calibration
from calibfit.outputs.export._common import MG
from calibfit.outputs.export._loss import loss_temperatures, sphere_directions

DEV = 2490378
N_DIR = 2000
UNITS = {"mg": MG, "deg/s": math.pi / 180, "uT": 1.0}


# ------------------------------------------------------------------ helpers
def as_sensor(cal: Calibration, sensor_type: str) -> Calibration:
    """``cal`` as a gyroscope or magnetometer calibration (contract §5)."""
    units = {"gyroscope": "rad/s", "magnetometer": "uT"}[sensor_type]
    if "sensor_type" in {f.name for f in dataclasses.fields(Calibration)}:
        return dataclasses.replace(cal, sensor_type=sensor_type)  # pragma: no cover
    cls = type(f"{sensor_type.title()}Calibration", (Calibration,),
               {"sensor_type": sensor_type, "units_out": units})
    return cls(**{f.name: getattr(cal, f.name) for f in dataclasses.fields(Calibration)})


def gyro_cal(seed: int, *, bias_rad_s: float = 0.02, thermal: bool = True,
             valid=(-10.0, 60.0)) -> Calibration:
    """A MEMS gyroscope: 16.4 counts per °/s (±2000 °/s), 1 % scale errors, misalignment."""
    rng = np.random.default_rng(seed)
    k = 16.4 * 180 / math.pi  # counts per rad/s
    t = np.zeros((12, 4))
    t[0:6, 0] = rng.normal(0, 2e-3, 6)
    t[6:9, 0] = -k * (1 + rng.normal(0, 0.01, 3))
    t[9:12, 0] = rng.normal(0, bias_rad_s, 3) * k
    if thermal:
        t[9:12, 1] = rng.normal(0, 2e-4, 3) * k  # ≈ 0.01 °/s per °C
        t[9:12, 2] = rng.normal(0, 2e-6, 3) * k
    cal = Calibration(f"GYRO-{seed}", "counts", "reference", np.zeros(3), t,
                      np.abs(t) * 1e-3, "laplace", valid_temperature_c=valid)
    return as_sensor(cal, "gyroscope")


def mag_cal(seed: int, *, hard_ut: float = 25.0) -> Calibration:
    """A magnetometer with hard and soft iron: 6.842 counts per µT·... (raw counts)."""
    rng = np.random.default_rng(seed)
    k = 6.842  # counts per µT
    t = np.zeros((12, 4))
    t[0:6, 0] = rng.normal(0, 0.02, 6)
    t[6:9, 0] = -k * (1 + rng.normal(0, 0.05, 3))
    t[9:12, 0] = rng.normal(0, hard_ut, 3) * k
    t[9:12, 1] = rng.normal(0, 0.01, 3) * k
    cal = Calibration(f"MAG-{seed}", "counts", "reference", np.zeros(3), t,
                      np.abs(t) * 1e-3, "laplace", valid_temperature_c=(0.0, 40.0),
                      fit={"field_ut": 48.0})
    return as_sensor(cal, "magnetometer")


def qgc_load(text: str) -> dict[str, float]:
    """QGroundControl's loader: ``#`` lines skipped, 5 tab-separated fields, typed values."""
    out: dict[str, float] = {}
    for line in text.splitlines():
        if line.startswith("#"):
            continue
        f = line.split("\t")
        if len(f) != 5:
            assert not line.strip(), f"QGC would skip {line!r}"
            continue
        vehicle, component, name, value, typ = int(f[0]), int(f[1]), f[2], f[3], int(f[4])
        assert (vehicle, component) == (1, 1) and len(name) <= 16
        if typ == 6:  # MAV_PARAM_TYPE_INT32: QString::toInt, must fit 32 bits signed
            v = int(value)
            assert -(2**31) <= v < 2**31, f"{name} {value} does not fit INT32"
            out[name] = v
        else:
            assert typ == 9
            out[name] = float(np.float32(float(value)))
    return out


def mavparm_load(path) -> dict[str, float]:
    from pymavlink import mavparm  # reason: only these tests need pymavlink

    d = mavparm.MAVParmDict()
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        assert d.load(str(path))
    assert "Invalid line" not in buf.getvalue(), buf.getvalue()
    return dict(d)


def vn_load(text: str) -> tuple[int, np.ndarray, np.ndarray]:
    for line in text.splitlines():
        if line.startswith("$VNWRG,"):
            body, cs = line[1:].split("*")
            x = 0
            for ch in body.encode():
                x ^= ch
            assert f"{x:02X}" == cs
            f = body.split(",")
            v = np.array([float(s) for s in f[2:]])
            assert len(v) == 12
            return int(f[1]), v[:9].reshape(3, 3), v[9:]
    raise AssertionError("no $VNWRG line")


def printed(text: str) -> tuple[float, str, list[tuple[str, float]]]:
    """The worst loss, its unit and the scenario figures from the file's ``loss:`` line."""
    line = next(s for s in text.splitlines() if "loss: worst difference" in s)
    m = re.search(r"model (\S+) (mg|deg/s|uT) over", line)
    scen = [(lab, float(v)) for lab, v in re.findall(r"; if (.*?): (\S+) (?:mg|deg/s|uT)", line)]
    return float(m.group(1)), m.group(2), scen


def brute(cal: Calibration, k: float, firmware, magnitude: float, unit: str) -> float:
    """max over the loss's temperatures and directions of |firmware(x) − A|, in ``unit``."""
    vec = magnitude * sphere_directions(N_DIR)
    worst = 0.0
    for t in loss_temperatures(cal):
        x = (model.inverse(vec, cal.terms, float(t), cal.b_d) - cal.b_d) / k
        for out in firmware(x, float(t)):
            worst = max(worst, float(np.max(np.linalg.norm(out - vec, axis=1))) / UNITS[unit])
    return worst


def px4_held(apply, params, dev):
    """PX4's output at T with the offsets last published at T + δ, by the republish rule."""
    def firmware(x, t):
        outs = []
        for d in np.linspace(-1.0, 1.0, 9):
            xx = np.repeat(x, 2, axis=0)
            tt = np.tile([t + d, t], len(x))  # T+δ publishes; T is within 1 °C: held
            outs.append(apply(xx, tt, params, device_id=dev)[1::2])
        return outs
    return firmware


def export_text(tmp_path, cal, fmt, **kw):
    """Export through the library (notes become warnings, recorded here), return the file."""
    path = tmp_path / f"out.{fmt}"
    with warnings.catch_warnings(record=True) as seen:
        warnings.simplefilter("always")
        res = export_calibration(cal, fmt, path, ExportOptions(**kw))
    assert [str(w.message) for w in seen] == [f"export {fmt}: {n}" for n in res.notes]
    return path, path.read_text(), res


def assert_equal_to_printed(text, worst, unit_want):
    value, unit, _ = printed(text)
    assert unit == unit_want
    assert f"{worst:.4g}" == f"{value:.4g}", (worst, value)


# ------------------------------------------------------------------ PX4 accelerometer
def test_px4_accel_full_file_loss_is_the_firmware_path(tmp_path):
    cal = make_cal(21, valid=(-20.0, 70.0))
    _, text, res = export_text(tmp_path, cal, "px4", nominal_scale=K_NOMINAL, device_id=DEV,
                               tc_enable=True)
    p = qgc_load(text)
    assert p["TC_A_ENABLE"] == 1 and p["TC_A0_ID"] == p["CAL_ACC0_ID"] == DEV
    worst = brute(cal, K_NOMINAL, px4_held(px4.apply_accel, p, DEV), 9.80665, "mg")
    assert_equal_to_printed(text, worst, "mg")
    assert res.loss.worst_mg == pytest.approx(worst, rel=1e-12)
    assert any("GLOBAL" in n and "every accelerometer" in n for n in res.notes)


def test_px4_missing_ids_thermal_never_runs_and_the_loss_says_so(tmp_path):
    cal = make_cal(22, valid=(-20.0, 70.0))
    _, text, res = export_text(tmp_path, cal, "px4", nominal_scale=K_NOMINAL)
    p = qgc_load(text)
    assert "CAL_ACC0_ID" not in p and "TC_A0_ID" not in p and "TC_A_ENABLE" not in p
    # as the file stands on a vehicle with the defaults: nothing of it applies
    worst = brute(cal, K_NOMINAL, lambda x, t: [px4.apply_accel(x, t, p, device_id=DEV)],
                  9.80665, "mg")
    assert_equal_to_printed(text, worst, "mg")
    uncal = brute(cal, K_NOMINAL, lambda x, t: [x], 9.80665, "mg")
    assert worst == pytest.approx(uncal, rel=1e-12)
    # the case the file needs the vehicle to supply is stated beside it, and is that case
    (label, value), = printed(text)[2]
    assert "CAL_ACC0_ID and TC_A0_ID already hold" in label and "TC_A_ENABLE" in label
    q = {**p, "CAL_ACC0_ID": DEV, "TC_A0_ID": DEV, "TC_A_ENABLE": 1}
    match = brute(cal, K_NOMINAL, px4_held(px4.apply_accel, q, DEV), 9.80665, "mg")
    assert f"{match:.4g}" == f"{value:.4g}" and match < worst / 2
    assert any("TC_A0_ID not written" in n for n in res.notes)


def test_px4_ids_without_tc_enable_state_the_default_enable(tmp_path):
    cal = make_cal(23, valid=(-20.0, 70.0))
    _, text, res = export_text(tmp_path, cal, "px4", nominal_scale=K_NOMINAL,
                               device_id=3000000000)
    assert any("TC_A_ENABLE not written (global" in n for n in res.notes)
    p = qgc_load(text)
    assert p["CAL_ACC0_ID"] == p["TC_A0_ID"] == 3000000000 - 2**32
    assert "TC_A_ENABLE" not in p
    dev = 3000000000
    worst = brute(cal, K_NOMINAL, lambda x, t: [px4.apply_accel(x, t, p, device_id=dev)],
                  9.80665, "mg")
    assert_equal_to_printed(text, worst, "mg")
    (label, value), = printed(text)[2]
    assert label == "TC_A_ENABLE is already 1"
    enabled = brute(cal, K_NOMINAL, px4_held(px4.apply_accel, {**p, "TC_A_ENABLE": 1}, dev),
                    9.80665, "mg")
    assert f"{enabled:.4g}" == f"{value:.4g}" and enabled < worst


def small_unit(offset_ms2, scale_err):
    """Diagonal unit with given offsets (m/s²) and scale errors; no temperature terms."""
    t = model.identity_terms(scale=-K_NOMINAL)
    t[6:9, 0] = -K_NOMINAL / (1 + np.asarray(scale_err))
    t[9:12, 0] = np.asarray(offset_ms2) * K_NOMINAL
    return Calibration("SMALL", "counts", "reference", np.zeros(3), t, np.zeros((12, 4)),
                       "truth", valid_temperature_c=(15.0, 35.0))


def test_px4_small_offsets_and_scales_are_what_the_vehicle_does(tmp_path):
    """Offsets under 1 mg and scales within 1 % of 1: PX4 takes none of them at boot."""
    off = np.array([0.004, -0.003, 0.005])  # |o| = 0.0071 m/s²
    err = np.array([0.004, -0.005, 0.003])  # |s − 1| ≈ 0.0071
    cal = small_unit(off, err)
    _, text, res = export_text(tmp_path, cal, "px4", nominal_scale=K_NOMINAL, device_id=DEV)
    p = qgc_load(text)
    assert [p[f"CAL_ACC0_{a}OFF"] for a in "XYZ"] == [0, 0, 0]
    assert [p[f"CAL_ACC0_{a}SCALE"] for a in "XYZ"] == [1, 1, 1]
    worst = brute(cal, K_NOMINAL, lambda x, t: [px4.apply_accel(x, t, p, device_id=DEV)],
                  9.80665, "mg")
    assert_equal_to_printed(text, worst, "mg")
    # it is what an uncalibrated sensor does: |(A/s + o) − A| at worst, a few mg
    assert worst == pytest.approx(brute(cal, K_NOMINAL, lambda x, t: [x], 9.80665, "mg"),
                                  rel=1e-6)
    assert 0.5 < worst < 10
    assert any("fix: add --tc-enable" in n for n in res.notes)
    assert any("no PX4 parameter can carry it" in n for n in res.notes)


def test_px4_small_offsets_carried_in_tc_x0_with_tc_enable(tmp_path):
    off = np.array([0.004, -0.003, 0.005])
    err = np.array([0.02, -0.015, 0.01])  # the scales are taken
    cal = small_unit(off, err)
    _, text, _ = export_text(tmp_path, cal, "px4", nominal_scale=K_NOMINAL, device_id=DEV,
                             tc_enable=True)
    p = qgc_load(text)
    assert [p[f"CAL_ACC0_{a}OFF"] for a in "XYZ"] == [0, 0, 0]
    np.testing.assert_allclose([p[f"TC_A0_X0_{i}"] for i in range(3)], off, rtol=1e-6)
    worst = brute(cal, K_NOMINAL, px4_held(px4.apply_accel, p, DEV), 9.80665, "mg")
    assert_equal_to_printed(text, worst, "mg")
    assert worst < 1e-3  # float32 only: the offsets apply after all


def test_px4_declared_range_narrower_than_the_fit_is_held_at_its_ends(tmp_path):
    cal = make_cal(24, misalignment=False, scale_tempco=False, valid=(-20.0, 70.0))
    _, text, _ = export_text(tmp_path, cal, "px4", nominal_scale=K_NOMINAL, device_id=DEV,
                             tc_enable=True, temperature_range_c=(0.0, 50.0))
    p = qgc_load(text)
    assert (p["TC_A0_TMIN"], p["TC_A0_TMAX"]) == (0.0, 50.0)
    worst = brute(cal, K_NOMINAL, px4_held(px4.apply_accel, p, DEV), 9.80665, "mg")
    assert_equal_to_printed(text, worst, "mg")
    assert worst > 1.0  # the bias keeps changing beyond 50 °C; PX4 holds the 50 °C value


def test_px4_device_id_checked_and_from_the_fit(tmp_path):
    cal = make_cal(25)
    for bad in (0, 99999999999, 2**32, -(2**31) - 1):
        with pytest.raises(CalibfitError, match="--device-id"):
            export_calibration(cal, "px4", tmp_path / "x.params",
                               ExportOptions(nominal_scale=K_NOMINAL, device_id=bad))
    _, text, _ = export_text(tmp_path, cal, "px4", nominal_scale=K_NOMINAL, device_id=-5)
    assert qgc_load(text)["CAL_ACC0_ID"] == -5
    logged = dataclasses.replace(cal, fit={"device_id": 3000000000})
    _, text, res = export_text(tmp_path, logged, "px4", nominal_scale=K_NOMINAL)
    assert not any("CAL_ACC0_ID not written" in n for n in res.notes)
    assert qgc_load(text)["CAL_ACC0_ID"] == 3000000000 - 2**32
    assert "from fit.device_id" in text
    hexed = dataclasses.replace(cal, fit={"device_id": "0x2600A"})  # as PX4 prints it
    _, text, _ = export_text(tmp_path, hexed, "px4", nominal_scale=K_NOMINAL)
    assert qgc_load(text)["CAL_ACC0_ID"] == 0x2600A
    with pytest.raises(CalibfitError, match=r"fit\.device_id"):
        export_calibration(dataclasses.replace(cal, fit={"device_id": 0}), "px4",
                           tmp_path / "y.params", ExportOptions(nominal_scale=K_NOMINAL))


def test_px4_non_thermal_export_leaves_tc_a_enable_alone(tmp_path):
    cal = make_cal(26, bias_tempco=False, valid=None)
    _, text, _ = export_text(tmp_path, cal, "px4", nominal_scale=K_NOMINAL, device_id=DEV)
    assert "TC_A_ENABLE" not in qgc_load(text)
    _, text, res = export_text(tmp_path, cal, "px4", nominal_scale=K_NOMINAL, device_id=DEV,
                               tc_enable=True)
    assert "TC_A_ENABLE" not in qgc_load(text)  # nothing to enable: not written, and said so
    assert any("nothing to enable" in n for n in res.notes)


# ------------------------------------------------------------------ PX4 gyroscope, magnetometer
def test_px4_gyro_file_loss_is_the_firmware_path(tmp_path):
    cal = gyro_cal(31)
    k = 16.4 * 180 / math.pi
    _, text, _ = export_text(tmp_path, cal, "px4", nominal_scale=k, device_id=DEV,
                             tc_enable=True)
    p = qgc_load(text)
    assert p["TC_G_ENABLE"] == 1 and p["CAL_GYRO0_ID"] == DEV and "CAL_GYRO0_XSCALE" not in p
    worst = brute(cal, k, px4_held(px4.apply_gyro, p, DEV), 1.0, "deg/s")
    assert_equal_to_printed(text, worst, "deg/s")
    # no gyro scale on PX4: ≈ 1 % of 1 rad/s is lost, ≈ 0.6 °/s
    assert 0.2 < worst < 3


def test_px4_gyro_small_bias_folded_into_tc_g_x0(tmp_path):
    cal = gyro_cal(32, bias_rad_s=0.002, thermal=False)  # under PX4's 0.01 rad/s threshold
    k = 16.4 * 180 / math.pi
    _, text, _ = export_text(tmp_path, cal, "px4", nominal_scale=k, device_id=DEV)
    p = qgc_load(text)
    assert [p[f"CAL_GYRO0_{a}OFF"] for a in "XYZ"] == [0, 0, 0] and "TC_G0_X0_0" not in p
    unfixed = brute(cal, k, lambda x, t: [px4.apply_gyro(x, t, p, device_id=DEV)], 1.0, "deg/s")
    assert_equal_to_printed(text, unfixed, "deg/s")
    _, text, _ = export_text(tmp_path, cal, "px4", nominal_scale=k, device_id=DEV,
                             tc_enable=True)
    q = qgc_load(text)
    assert q["TC_G_ENABLE"] == 1 and q["TC_G0_X0_0"] != 0
    fixed = brute(cal, k, px4_held(px4.apply_gyro, q, DEV), 1.0, "deg/s")
    assert_equal_to_printed(text, fixed, "deg/s")
    assert fixed < unfixed


def test_px4_mag_file_loss_is_the_firmware_path(tmp_path):
    cal = mag_cal(41)
    _, text, res = export_text(tmp_path, cal, "px4", nominal_scale=6.842, device_id=DEV)
    p = qgc_load(text)
    assert {"CAL_MAG0_XOFF", "CAL_MAG0_ZSCALE", "CAL_MAG0_YODIAG"} <= set(p)
    worst = brute(cal, 6.842, lambda x, t: [px4.apply_mag(x / 100, p, device_id=DEV) * 100],
                  48.0, "uT")
    assert_equal_to_printed(text, worst, "uT")
    assert any(d.startswith("antisymmetric") for d in res.loss.dropped)


# ------------------------------------------------------------------ ArduPilot
def test_ardupilot_accel_tmax_above_80_is_kept(tmp_path):
    """A bias-only unit fitted to 85 °C: TMAX 85 is written, the loss is float rounding."""
    cal = make_cal(51, misalignment=False, scale_tempco=False, valid=(-40.0, 85.0))
    path, text, _ = export_text(tmp_path, cal, "ardupilot", nominal_scale=K_NOMINAL)
    p = mavparm_load(path)
    assert p["INS_TCAL1_TMAX"] == 85.0 and p["INS_TCAL1_ENABLE"] == 1
    worst = brute(cal, K_NOMINAL, lambda x, t: [ap.apply_accel(x, t, p)], 9.80665, "mg")
    assert_equal_to_printed(text, worst, "mg")
    assert worst < 1e-3


@pytest.mark.parametrize(("n", "declared"), [(1, None), (3, None), (2, (-20.0, 60.0))])
def test_ardupilot_accel_typical_unit(tmp_path, n, declared):
    cal = make_cal(52)
    path, text, _ = export_text(tmp_path, cal, "ardupilot", nominal_scale=K_NOMINAL, instance=n,
                                temperature_range_c=declared)
    p = mavparm_load(path)
    if declared:  # a narrower range: ArduPilot holds the correction at TMIN/TMAX beyond it
        assert (p[f"INS_TCAL{n}_TMIN"], p[f"INS_TCAL{n}_TMAX"]) == declared
    worst = brute(cal, K_NOMINAL, lambda x, t: [ap.apply_accel(x, t, p, instance=n)],
                  9.80665, "mg")
    assert_equal_to_printed(text, worst, "mg")


def test_ardupilot_gyro_file(tmp_path):
    cal = gyro_cal(53)
    k = 16.4 * 180 / math.pi
    path, text, res = export_text(tmp_path, cal, "ardupilot", nominal_scale=k, instance=2,
                                  temperature_c=30.0)
    p = mavparm_load(path)
    assert p["INS_GYR2_CALTEMP"] == 30.0 and "INS_TCAL2_GYR1_X" in p
    worst = brute(cal, k, lambda x, t: [ap.apply_gyro(x, t, p, instance=2)], 1.0, "deg/s")
    assert_equal_to_printed(text, worst, "deg/s")
    assert any("INS_GYR_CAL" in n for n in res.notes)
    assert any("shared with the accelerometer" in n for n in res.notes)


def test_ardupilot_compass_file(tmp_path):
    cal = mag_cal(54)
    path, text, _ = export_text(tmp_path, cal, "ardupilot", nominal_scale=6.842)
    p = mavparm_load(path)
    assert p["COMPASS_SCALE"] == 1.0 and "COMPASS_ODI_Z" in p
    worst = brute(cal, 6.842, lambda x, t: [ap.apply_mag(x * 10, p) / 10], 48.0, "uT")
    assert_equal_to_printed(text, worst, "uT")
    # hard iron ≈ 25 µT each axis is ≈ −250 mG of COMPASS_OFS: the sign is ArduPilot's (+=)
    b = cal.values_at(25.0)[9:12] / 6.842
    np.testing.assert_allclose([p[f"COMPASS_OFS_{a}"] for a in "XYZ"], -10 * b, rtol=1e-6)


# ------------------------------------------------------------------ VectorNav
ROT = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])  # 90° about z


@pytest.mark.parametrize(("make", "k", "reg", "mag", "unit", "dev_unit"), [
    (lambda: make_cal(61), K_NOMINAL, 25, 9.80665, "mg", 1.0),
    (lambda: gyro_cal(62), 16.4 * 180 / math.pi, 84, 1.0, "deg/s", 1.0),
    (lambda: mag_cal(63), 6.842, 23, 48.0, "uT", 100.0),
])
@pytest.mark.parametrize("rotated", [False, True])
def test_vectornav_registers_and_frame_rotation(tmp_path, make, k, reg, mag, unit, dev_unit,
                                               rotated):
    cal = make()
    kw = {"frame_rotation": tuple(ROT.ravel())} if rotated else {}
    _, text, _ = export_text(tmp_path, cal, "vectornav", nominal_scale=k, **kw)
    r, C, B = vn_load(text)
    assert r == reg
    R = ROT if rotated else None

    def firmware(y, t):
        x = y / dev_unit if R is None else (y / dev_unit) @ R  # the device's own x = R⁻¹·y
        return [vn.apply(x, C, B, R) * dev_unit]

    worst = brute(cal, k, firmware, mag, unit)
    assert_equal_to_printed(text, worst, unit)


def test_vectornav_frame_rotation_checked(tmp_path):
    with pytest.raises(CalibfitError, match="not a rotation"):
        export_calibration(make_cal(64), "vectornav", tmp_path / "v.txt", ExportOptions(
            nominal_scale=K_NOMINAL, frame_rotation=(1, 0, 0, 0, 1, 0, 0, 0, 2)))
    with pytest.raises(CalibfitError, match="9 numbers"):
        export_calibration(make_cal(64), "vectornav", tmp_path / "v.txt", ExportOptions(
            nominal_scale=K_NOMINAL, frame_rotation=(1, 0, 0)))


# ------------------------------------------------------------------ command line
def test_cli_device_id_tc_enable_and_frame_rotation(tmp_path, capsys):
    from calibfit.cli import main  # reason: as the other CLI tests
    from calibfit.io.coefficients import write_coefficients  # reason: as the other CLI tests

    coeffs = tmp_path / "c.json"
    write_coefficients(make_cal(71, valid=(-20.0, 70.0)), coeffs)
    base = ["export", str(coeffs), "--nominal-scale", str(K_NOMINAL)]
    for bad in ("0", "99999999999", "-3000000000"):
        assert main([*base, "--format", "px4", "--device-id", bad,
                     "-o", str(tmp_path / "x.params")]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and "--device-id" in err
    assert not (tmp_path / "x.params").exists()
    out = tmp_path / "u.params"
    assert main([*base, "--format", "px4", "--device-id", "3000000000", "--tc-enable",
                 "-o", str(out)]) == 0
    err = capsys.readouterr().err
    assert "TC_A_ENABLE = 1 is GLOBAL" in err and "every accelerometer" in err
    p = qgc_load(out.read_text())
    assert p["TC_A_ENABLE"] == 1 and p["CAL_ACC0_ID"] == 3000000000 - 2**32
    assert main([*base, "--format", "ardupilot", "--tc-enable",
                 "-o", str(tmp_path / "a.parm")]) == 2
    assert "only to px4" in capsys.readouterr().err
    v = tmp_path / "v.txt"
    assert main([*base, "--format", "vectornav", "--frame-rotation=0,-1,0,1,0,0,0,0,1",
                 "-o", str(v)]) == 0
    capsys.readouterr()
    _, C, _ = vn_load(v.read_text())
    cal = make_cal(71, valid=(-20.0, 70.0))
    M, S, _ = model.unpack(cal.values_at(25.0))
    C_fit = -K_NOMINAL * model.k_from_ms(M, S)
    np.testing.assert_allclose(C, ROT.T @ C_fit @ ROT, rtol=1e-6, atol=1e-7)


def test_px4_republish_band_matches_a_slow_ramp(tmp_path):
    """The ±1 °C held band of the loss is what a slow ramp through PX4 actually produces.

    A bias-only unit: everything else goes over exactly, so the loss is the band alone.
    """
    cal = make_cal(27, misalignment=False, scale_tempco=False, valid=(-20.0, 70.0))
    _, text, res = export_text(tmp_path, cal, "px4", nominal_scale=K_NOMINAL, device_id=DEV,
                               tc_enable=True)
    p = qgc_load(text)
    ramp = np.arange(-20.0, 70.0 + 1e-9, 0.01)
    dirs = np.vstack([res.loss.direction, sphere_directions(40)])
    worst = 0.0
    for d in dirs:
        for temps in (ramp, ramp[::-1]):  # warming up, then cooling down
            a = np.tile(9.80665 * d, (len(temps), 1))
            x = (model.inverse(a, cal.terms, temps, cal.b_d) - cal.b_d) / K_NOMINAL
            out = px4.apply_accel(x, temps, p, device_id=DEV)  # the republish rule, in order
            worst = max(worst, float(np.max(np.linalg.norm(out - a, axis=1))) / MG)
    assert res.loss.worst_mg > 0.05  # ≈ the bias change over 1 °C at the ends of the range
    assert 0.98 * res.loss.worst_mg <= worst <= 1.01 * res.loss.worst_mg


@pytest.mark.parametrize("fmt", ["px4", "ardupilot"])
def test_compass_scale_that_would_not_be_positive_is_refused(tmp_path, fmt):
    """A nominal scale of the wrong sign makes every diagonal soft-iron term negative."""
    with pytest.raises(CalibfitError, match="diagonal soft-iron term would not be positive"):
        kw = {"device_id": DEV} if fmt == "px4" else {}
        export_calibration(mag_cal(41), fmt, tmp_path / f"out.{fmt}",
                           ExportOptions(nominal_scale=-6.842, **kw))
    assert not (tmp_path / f"out.{fmt}").exists()
