"""calibfit.core.firmware: the PX4, ArduPilot and VectorNav code paths, rule by rule."""

from __future__ import annotations

import numpy as np
import pytest

from calibfit.core.errors import CalibfitError
from calibfit.core.firmware import ardupilot, px4, vectornav

DEV = 2490378  # a typical PX4 SPI accelerometer id
RNG = np.random.default_rng(3)
X = RNG.normal(0, 9.8, size=(50, 3))


# ------------------------------------------------------------------ PX4 device ids
@pytest.mark.parametrize(("given", "written"), [
    (1, 1), (DEV, DEV), (2**31 - 1, 2**31 - 1), (2**31, -(2**31)),
    (3000000000, 3000000000 - 2**32), (2**32 - 1, -1), (-5, -5), (-(2**31), -(2**31)),
])
def test_device_id_signed_form(given, written):
    assert px4.device_id_param(given) == written
    assert px4.device_id_unsigned(written) == given % 2**32


@pytest.mark.parametrize("bad", [0, 2**32, 99999999999, -(2**31) - 1])
def test_device_id_refused(bad):
    with pytest.raises(CalibfitError, match="--device-id"):
        px4.device_id_param(bad)


# ------------------------------------------------------------------ PX4 slots and thresholds
def _acc(off, scale, dev=DEV, slot=0):
    p = {f"CAL_ACC{slot}_ID": px4.device_id_param(dev)}
    for a, o, s in zip("XYZ", off, scale, strict=True):
        p[f"CAL_ACC{slot}_{a}OFF"] = o
        p[f"CAL_ACC{slot}_{a}SCALE"] = s
    return p


def test_px4_accel_applies_a_matching_slot_only():
    p = _acc([0.2, -0.1, 0.3], [1.02, 0.99, 1.01], slot=2)
    out = px4.apply_accel(X, 25.0, p, device_id=DEV)
    np.testing.assert_allclose(out, (X - np.float32([0.2, -0.1, 0.3])) * np.float32(
        [1.02, 0.99, 1.01]), rtol=1e-12)
    # another device, or no id at all: Reset(), the driver output untouched
    np.testing.assert_array_equal(px4.apply_accel(X, 25.0, p, device_id=DEV + 1), X)
    del p["CAL_ACC2_ID"]
    np.testing.assert_array_equal(px4.apply_accel(X, 25.0, p, device_id=DEV), X)


def test_px4_ids_above_2_31_match_in_signed_form():
    dev = 3000000000
    p = _acc([0.5, 0, 0], [1, 1, 1], dev=dev)
    assert p["CAL_ACC0_ID"] < 0
    st = px4.sensor_state(p, "ACC", dev)
    assert st.slot == 0 and st.offset[0] == pytest.approx(0.5)


def test_px4_small_changes_are_not_taken():
    """longerThan(0.01): the norm over the axes, against the boot values 0 and 1."""
    small = _acc([0.005, 0.005, 0.007], [1.005, 0.995, 1.007], slot=0)  # norms 0.0099, 0.0099
    st = px4.sensor_state(small, "ACC", DEV)
    np.testing.assert_array_equal(st.offset, 0)
    np.testing.assert_array_equal(np.diag(st.scale), 1)
    assert set(st.ignored) == {"CAL_ACC0_*OFF", "CAL_ACC0_*SCALE"}
    big = _acc([0.006, 0.006, 0.007], [1.006, 0.994, 1.007])  # norms 0.0110
    st = px4.sensor_state(big, "ACC", DEV)
    assert st.ignored == () and st.offset[0] == pytest.approx(0.006)
    # without a reboot the object holds the old calibration: the same small change is taken
    old = px4.BootState(offset=(0.3, 0.0, 0.0))
    assert px4.sensor_state(small, "ACC", DEV, old).offset[0] == pytest.approx(0.005)


def test_px4_scale_must_be_positive():
    st = px4.sensor_state(_acc([0, 0, 0], [1.5, -1.0, 1.0]), "ACC", DEV)
    np.testing.assert_array_equal(np.diag(st.scale), 1)


# ------------------------------------------------------------------ PX4 thermal
def _tc(kind="A", dev=DEV, slot=0, enable=1, x=((0.1, 0, 0), (0.01, 0, 0), (0, 0, 0), (0, 0, 0)),
        tref=25.0, tmin=0.0, tmax=50.0):
    p = {f"TC_{kind}_ENABLE": enable, f"TC_{kind}{slot}_ID": px4.device_id_param(dev),
         f"TC_{kind}{slot}_TREF": tref, f"TC_{kind}{slot}_TMIN": tmin,
         f"TC_{kind}{slot}_TMAX": tmax}
    for p_, row in enumerate(x):
        for i, v in enumerate(row):
            p[f"TC_{kind}{slot}_X{p_}_{i}"] = v
    return p


def test_px4_thermal_needs_enable_and_a_matching_id():
    t = np.full(len(X), 35.0)
    want = X - np.array([0.1 + 0.01 * 10, 0, 0])
    np.testing.assert_allclose(px4.apply_accel(X, t, _tc(slot=3), device_id=DEV), want,
                               rtol=1e-6)
    np.testing.assert_array_equal(px4.apply_accel(X, t, _tc(enable=0), device_id=DEV), X)
    np.testing.assert_array_equal(px4.apply_accel(X, t, _tc(), device_id=DEV + 1), X)
    p = _tc()
    del p["TC_A0_ID"]  # default 0 never matches
    np.testing.assert_array_equal(px4.apply_accel(X, t, p, device_id=DEV), X)
    # the gyro block is TC_G*, independent of TC_A*
    np.testing.assert_allclose(px4.apply_gyro(X, t, _tc("G"), device_id=DEV), want, rtol=1e-6)
    np.testing.assert_array_equal(px4.apply_gyro(X, t, _tc("A"), device_id=DEV), X)


def test_px4_thermal_clips_at_tmin_tmax():
    th = px4.thermal_offsets(_tc(), "A", DEV)
    np.testing.assert_allclose(th.at([80.0, 50.0, -20.0, 0.0])[:, 0],
                               [0.35, 0.35, -0.15, -0.15], rtol=1e-6)


def test_px4_republish_rule():
    t = np.array([20.0, 20.5, 21.0, 21.01, 21.5, 22.02, 21.1, 20.9])
    np.testing.assert_array_equal(
        px4.published_temperatures(t), [20.0, 20.0, 20.0, 21.01, 21.01, 22.02, 22.02, 20.9])
    ramp = np.linspace(20.0, 40.0, 2001)
    held = px4.published_temperatures(ramp)
    assert np.max(ramp - held) <= 1.0 + 1e-12 and np.max(ramp - held) > 0.98
    a = px4.apply_accel(np.zeros((len(ramp), 3)), ramp, _tc(), device_id=DEV)
    b = px4.apply_accel(np.zeros((len(ramp), 3)), ramp, _tc(), device_id=DEV, republish=False)
    assert np.max(np.abs(a - b)) == pytest.approx(0.01 * 1.0, rel=0.03)


def test_px4_gyro_and_mag_thresholds_and_inverses():
    p = {"CAL_GYRO1_ID": DEV, "CAL_GYRO1_XOFF": 0.004, "CAL_GYRO1_YOFF": 0.004,
         "CAL_GYRO1_ZOFF": 0.004}
    st = px4.sensor_state(p, "GYRO", DEV)
    assert st.slot == 1 and st.ignored == ("CAL_GYRO1_*OFF",)  # 0.0069 rad/s: not taken
    m = {"CAL_MAG0_ID": DEV, "CAL_MAG0_XOFF": 0.2, "CAL_MAG0_YOFF": -0.1, "CAL_MAG0_ZOFF": 0.05,
         "CAL_MAG0_XSCALE": 1.1, "CAL_MAG0_YSCALE": 0.95, "CAL_MAG0_ZSCALE": 1.02,
         "CAL_MAG0_XODIAG": 0.004, "CAL_MAG0_YODIAG": 0.0, "CAL_MAG0_ZODIAG": 0.0}
    st = px4.sensor_state(m, "MAG", DEV)
    assert st.ignored == ("CAL_MAG0_*ODIAG",) and st.scale[0, 1] == 0
    m["CAL_MAG0_XODIAG"] = 0.03
    st = px4.sensor_state(m, "MAG", DEV)
    assert st.scale[0, 1] == st.scale[1, 0] == pytest.approx(0.03)
    x = RNG.normal(0, 0.5, size=(20, 3))
    np.testing.assert_allclose(px4.undo_mag(px4.apply_mag(x, m, device_id=DEV), m,
                                            device_id=DEV), x, atol=1e-12)
    t = np.linspace(10, 40, 20)
    g = _tc("G")
    np.testing.assert_allclose(px4.undo_gyro(px4.apply_gyro(x, t, g, device_id=DEV), t, g,
                                             device_id=DEV), x, atol=1e-12)
    q = {**_acc([0.2, -0.1, 0.3], [1.02, 0.99, 1.01]), **_tc()}
    np.testing.assert_allclose(px4.undo_accel(px4.apply_accel(x, t, q, device_id=DEV), t, q,
                                              device_id=DEV), x, atol=1e-12)


# ------------------------------------------------------------------ ArduPilot
def _ap_tcal(n=1, tmin=-10.0, tmax=85.0, enable=1):
    p = {f"INS_TCAL{n}_ENABLE": enable, f"INS_TCAL{n}_TMIN": tmin, f"INS_TCAL{n}_TMAX": tmax,
         f"INS_ACC{n}_CALTEMP": 25.0, f"INS_GYR{n}_CALTEMP": 30.0}
    for k, c in ((1, 2000.0), (2, 30.0), (3, -0.5)):
        for a in "XYZ":
            p[f"INS_TCAL{n}_ACC{k}_{a}"] = c
            p[f"INS_TCAL{n}_GYR{k}_{a}"] = c / 100
    return p


def _poly(c, y):
    return (c[0] + (c[1] + c[2] * y) * y) * y * 1e-6


def test_ardupilot_tempcal_uses_tmax_as_stored():
    """TMAX 85 is above the @Range 80: the firmware still holds T up to 85 °C."""
    p = _ap_tcal()
    x = np.zeros((3, 3))
    t = np.array([82.0, 85.0, 95.0])
    out = ardupilot.apply_accel(x, t, p)
    c = (2000.0, 30.0, -0.5)
    held = np.array([82.0, 85.0, 85.0])
    want = -(_poly(c, held - 35) - _poly(c, 25.0 - 35))
    np.testing.assert_allclose(out[:, 0], want, rtol=1e-6)
    # disabled (0) and learning (2) do nothing
    for e in (0, 2):
        np.testing.assert_array_equal(ardupilot.apply_accel(x, t, _ap_tcal(enable=e)), x)


def test_ardupilot_names_offsets_scales_and_inverses():
    assert ardupilot.accel_names(1) == ("INS_ACCOFFS", "INS_ACCSCAL", "INS_ACC1_CALTEMP")
    assert ardupilot.accel_names(2) == ("INS_ACC2OFFS", "INS_ACC2SCAL", "INS_ACC2_CALTEMP")
    assert ardupilot.gyro_names(3) == ("INS_GYR3OFFS", "INS_GYR3_CALTEMP")
    assert ardupilot.compass_names(2)[0] == "COMPASS_OFS2"
    p = {**_ap_tcal(2), "INS_ACC2OFFS_X": 0.1, "INS_ACC2SCAL_Y": 1.01,
         "INS_GYR2OFFS_Z": 0.003}
    t = np.linspace(0, 90, len(X))
    for apply, undo in ((ardupilot.apply_accel, ardupilot.undo_accel),
                        (ardupilot.apply_gyro, ardupilot.undo_gyro)):
        np.testing.assert_allclose(undo(apply(X, t, p, instance=2), t, p, instance=2), X,
                                   atol=1e-12)
    w = ardupilot.apply_gyro(X, 30.0, p, instance=2)  # at its CALTEMP: offsets only
    np.testing.assert_allclose(w - X, [[0, 0, -np.float32(0.003)]] * len(X), atol=1e-15)


def test_ardupilot_compass_correct_field():
    m = {"COMPASS_OFS_X": -120.0, "COMPASS_OFS_Y": 40.0, "COMPASS_OFS_Z": 5.0,
         "COMPASS_DIA_X": 1.05, "COMPASS_DIA_Y": 0.97, "COMPASS_DIA_Z": 1.0,
         "COMPASS_ODI_X": 0.02, "COMPASS_ODI_Y": -0.01, "COMPASS_ODI_Z": 0.005}
    x = RNG.normal(0, 400, size=(10, 3))
    D = np.array([[1.05, 0.02, -0.01], [0.02, 0.97, 0.005], [-0.01, 0.005, 1.0]])
    want = (x + np.array([-120, 40, 5])) @ D.astype(np.float32).astype(float).T
    np.testing.assert_allclose(ardupilot.apply_mag(x, m), want, rtol=1e-6)
    # COMPASS_SCALE applies only inside [1/1.5, 1.5]
    np.testing.assert_allclose(ardupilot.apply_mag(x, {**m, "COMPASS_SCALE": 1.2}), want * 1.2,
                               rtol=1e-6)
    np.testing.assert_allclose(ardupilot.apply_mag(x, {**m, "COMPASS_SCALE": 1.6}), want,
                               rtol=1e-6)
    # all-zero diagonals are taken as 1
    np.testing.assert_allclose(ardupilot.apply_mag(x, {"COMPASS_OFS_X": 3.0}),
                               x + np.array([3, 0, 0]))
    np.testing.assert_allclose(ardupilot.undo_mag(ardupilot.apply_mag(x, m), m), x, atol=1e-9)


# ------------------------------------------------------------------ VectorNav
def test_vectornav_register_26_after_the_compensation():
    th = 0.4
    R = np.array([[np.cos(th), -np.sin(th), 0], [np.sin(th), np.cos(th), 0], [0, 0, 1]])
    C_fit = np.eye(3) + RNG.normal(0, 0.01, (3, 3))
    b_fit = RNG.normal(0, 0.1, 3)
    x = RNG.normal(0, 9.8, (30, 3))
    y = x @ R.T  # recorded with register 26 = R, register 25 at default
    C, B = vectornav.compensation_for(C_fit, b_fit, R)
    out = vectornav.apply(x, C, B, R)
    np.testing.assert_allclose(out, (y - b_fit) @ C_fit.T, atol=1e-5)
    # the naive register (C_fit, b_fit) under the same rotation is wrong
    naive = vectornav.apply(x, C_fit, b_fit, R)
    assert np.max(np.abs(naive - (y - b_fit) @ C_fit.T)) > 0.1
    np.testing.assert_allclose(vectornav.undo(out, C, B, R), x, atol=1e-5)
    assert vectornav.REGISTERS == {"accelerometer": 25, "gyroscope": 84, "magnetometer": 23}
