"""Exports of a relative soak-only fit (``fit.soak.relative``): the thermal block alone.

Each written file is loaded the way its ground station does (the QGroundControl loader
and ``pymavlink.mavparm`` of test_export_firmware) and applied by the firmware model on
top of a *vehicle* calibration the file must not touch. The sensor reads the driver
output the vehicle's calibration expects at its reference temperature, plus the fitted
drift ``δ(T) = (B(T) − B(T_ref))/k`` computed here from the coefficients; the corrected
output must be the true specific force to within the printed loss, which is exact for a
vehicle of scale 1 and scales with the vehicle's scale otherwise (the error is
``s ⊙ (δ − firmware offset)``).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from test_export_common import K_NOMINAL, U32
from test_export_firmware import (
    DEV,
    assert_equal_to_printed,
    export_text,
    mavparm_load,
    printed,
    px4_held,
    qgc_load,
)

from calibfit.core.calibration import Calibration
from calibfit.core.errors import CalibfitError
from calibfit.core.firmware import ardupilot as ap
from calibfit.core.firmware import px4
from calibfit.outputs.export._common import MG
from calibfit.outputs.export._loss import G0, loss_temperatures, sphere_directions

G_LOCAL = 9.8012
#: Vehicle calibrations, exact in float32: offsets (m/s², norm > 0.01 so PX4 takes them).
OFFSETS = np.array([0.25, -0.125, 0.5])
SCALES = np.array([1.03125, 0.984375, 1.015625])
DIRS = sphere_directions(24)


def relative_cal(t_ref: float = 25.0, valid=(-20.0, 70.0), seed: int = 3,
                 thermal: bool = True, relative: bool = True) -> Calibration:
    """What fit.soak writes without a base: M = 0, nominal S, B(T_ref) = 0, a bias cubic."""
    rng = np.random.default_rng(seed)
    t = np.zeros((12, 4))
    t[6:9, 0] = -G0 * K_NOMINAL / G_LOCAL  # 1 g in raw units over g_local
    if thermal:
        t[9:12, 1] = rng.normal(0, 2.0, 3)  # ≈ 1 mg/°C, a large MEMS tempco
        t[9:12, 2] = rng.normal(0, 2e-2, 3)
        t[9:12, 3] = rng.normal(0, 2e-4, 3)
    t[9:12, 0] = -(t[9:12, 1:] @ ((t_ref - 25.0) ** np.arange(1, 4)))
    soak = {"base": "nominal", "relative": relative, "reference_temperature_c": t_ref}
    return Calibration("SOAK-REL", "counts", "sensor-x-xy", np.zeros(3), t, np.zeros((12, 4)),
                       "laplace", valid_temperature_c=valid,
                       fit={"mode": "soak-only", "soak": soak})


def drift(cal: Calibration, t: float) -> np.ndarray:
    """δ(T) = (B(T) − B(T_ref))/k in driver m/s², from the coefficients."""
    t_ref = cal.fit["soak"]["reference_temperature_c"]
    return (cal.values_at(t)[9:12] - cal.values_at(t_ref)[9:12]) / K_NOMINAL


def worst_on_vehicle(cal, firmware, scales, t_cal=None) -> float:
    """max |firmware(x, T) − A| (mg) for a sensor whose vehicle calibration was taken at ``t_cal``.

    The vehicle's offsets and scales map its driver output at ``t_cal`` (default T_ref) to
    ``A``; at ``T`` the sensor reads that plus ``δ(T) − δ(t_cal)``.
    """
    t_cal = cal.fit["soak"]["reference_temperature_c"] if t_cal is None else t_cal
    a = G0 * DIRS
    worst = 0.0
    for t in loss_temperatures(cal):
        x = a / scales + OFFSETS + drift(cal, float(t)) - drift(cal, t_cal)
        for out in firmware(x, float(t)):
            worst = max(worst, float(np.max(np.linalg.norm(out - a, axis=1))) / MG)
    return worst


def _no_calibration_lines(params, *prefixes):
    assert not [n for n in params if n.startswith(prefixes)], sorted(params)


# ------------------------------------------------------------------ PX4
@pytest.mark.parametrize("t_ref", [25.0, 32.0])
def test_px4_relative_writes_the_tc_block_alone_and_its_loss_holds_on_a_vehicle(
        tmp_path, t_ref):
    cal = relative_cal(t_ref, valid=(t_ref - 10.0, 70.0))
    _, text, res = export_text(tmp_path, cal, "px4", nominal_scale=K_NOMINAL, device_id=DEV,
                               tc_enable=True)
    p = qgc_load(text)
    _no_calibration_lines(p, "CAL_")
    assert set(p) == {"TC_A_ENABLE", "TC_A0_ID", "TC_A0_TREF", "TC_A0_TMIN", "TC_A0_TMAX",
                      *(f"TC_A0_X{k}_{j}" for k in range(4) for j in range(3))}
    assert p["TC_A0_ID"] == DEV and p["TC_A0_TREF"] == 25.0
    assert any("vehicle keeps its own accelerometer offsets, scales" in n for n in res.notes)
    # the written cubic is δ(T) (zero at T_ref), to the float32 rounding of its terms
    for t in (t_ref - 10.0, t_ref, 70.0):
        d = t - 25.0
        x = np.array([[p[f"TC_A0_X{k}_{j}"] * d**k for k in range(4)] for j in range(3)])
        np.testing.assert_array_less(np.abs(x.sum(axis=1) - drift(cal, t)),
                                     4 * U32 * np.abs(x).sum(axis=1) + 1e-15)
    vehicle = {"CAL_ACC0_ID": DEV, "CAL_ACC0_PRIO": 50,
               **{f"CAL_ACC0_{a}OFF": OFFSETS[j] for j, a in enumerate("XYZ")}}
    ones = {f"CAL_ACC0_{a}SCALE": 1.0 for a in "XYZ"}
    worst = worst_on_vehicle(cal, px4_held(px4.apply_accel, {**vehicle, **ones, **p}, DEV),
                             np.ones(3))
    assert_equal_to_printed(text, worst, "mg")
    # nothing is lost but PX4's 1 °C republish band: |δ(T) − δ(T + d)|, |d| ≤ 1 °C
    lo, hi = cal.valid_temperature_c
    band = max(np.linalg.norm(drift(cal, float(t)) - drift(cal, float(np.clip(t + d, lo, hi))))
               for t in loss_temperatures(cal) for d in np.linspace(-1, 1, 9)) / MG
    assert res.loss.worst_mg == pytest.approx(band, rel=1e-4)
    scaled = {f"CAL_ACC0_{a}SCALE": SCALES[j] for j, a in enumerate("XYZ")}
    worst = worst_on_vehicle(cal, px4_held(px4.apply_accel, {**vehicle, **scaled, **p}, DEV),
                             SCALES)
    assert SCALES.min() * (1 - 1e-9) <= worst / res.loss.worst_mg <= SCALES.max() * (1 + 1e-9)


def test_px4_relative_without_id_or_enable_states_the_vehicle_case(tmp_path):
    cal = relative_cal()
    _, text, res = export_text(tmp_path, cal, "px4", nominal_scale=K_NOMINAL)
    p = qgc_load(text)
    _no_calibration_lines(p, "CAL_", "TC_A_ENABLE", "TC_A0_ID")
    assert any(n.startswith("TC_A0_ID not written") for n in res.notes)
    vehicle = {"CAL_ACC0_ID": DEV, **{f"CAL_ACC0_{a}OFF": OFFSETS[j] for j, a in
                                      enumerate("XYZ")}}
    # as loaded, the block never runs (TC_A_ENABLE 0): the loss is the whole drift
    off = worst_on_vehicle(cal, lambda x, t: [px4.apply_accel(x, t, {**vehicle, **p},
                                                              device_id=DEV)], np.ones(3))
    assert_equal_to_printed(text, off, "mg")
    assert off == pytest.approx(max(np.linalg.norm(drift(cal, float(t))) / MG
                                    for t in loss_temperatures(cal)), rel=1e-9)
    (label, value), = printed(text)[2]
    assert label == "TC_A0_ID already holds this device's id and TC_A_ENABLE is already 1"
    on = {**vehicle, **p, "TC_A0_ID": DEV, "TC_A_ENABLE": 1}
    match = worst_on_vehicle(cal, px4_held(px4.apply_accel, on, DEV), np.ones(3))
    assert f"{match:.4g}" == f"{value:.4g}" and match < off / 10


# ------------------------------------------------------------------ ArduPilot
def test_ardupilot_relative_writes_tcal_alone_and_any_caltemp_keeps_the_loss(tmp_path):
    cal = relative_cal(30.0, valid=(5.0, 75.0))
    path, text, res = export_text(tmp_path, cal, "ardupilot", nominal_scale=K_NOMINAL)
    p = mavparm_load(path)
    _no_calibration_lines(p, "INS_ACC", "INS_GYR")
    assert set(p) == {"INS_TCAL1_ENABLE", "INS_TCAL1_TMIN", "INS_TCAL1_TMAX",
                      *(f"INS_TCAL1_ACC{k}_{a}" for k in (1, 2, 3) for a in "XYZ")}
    assert p["INS_TCAL1_ENABLE"] == 1 and (p["INS_TCAL1_TMIN"], p["INS_TCAL1_TMAX"]) == (5, 75)
    assert any("not INS_ACCOFFS/INS_ACCSCAL nor INS_ACC1_CALTEMP" in n for n in res.notes)

    def vehicle(scales, t_cal=None):
        v = {**{f"INS_ACCOFFS_{a}": OFFSETS[j] for j, a in enumerate("XYZ")},
             **{f"INS_ACCSCAL_{a}": scales[j] for j, a in enumerate("XYZ")}, **p}
        if t_cal is not None:
            v["INS_ACC1_CALTEMP"] = t_cal
        return lambda x, t: [ap.apply_accel(x, t, v, instance=1)]

    worst = worst_on_vehicle(cal, vehicle(np.ones(3), 30.0), np.ones(3))
    assert_equal_to_printed(text, worst, "mg")
    assert res.loss.worst_mg < 1e-4  # the cubic goes over whole: float32 rounding only
    # calibrated at another temperature: the curve enters as p(T) − p(T_cal), so its
    # rounding counts at T and at T_cal (≤ twice the loss), times the vehicle's scale
    for t_cal in (12.0, 55.0):
        w = worst_on_vehicle(cal, vehicle(SCALES, t_cal), SCALES, t_cal)
        assert w <= SCALES.max() * 2 * res.loss.worst_mg + 1e-9, (t_cal, w)
    # a vehicle with no calibration temperature (default −300: ArduPilot uses TMIN)
    (label, value), = printed(text)[2]
    assert label.startswith("INS_ACC1_CALTEMP is at its default -300")
    never = worst_on_vehicle(cal, vehicle(np.ones(3)), np.ones(3))
    assert f"{never:.4g}" == f"{value:.4g}"
    assert never == pytest.approx(np.linalg.norm(drift(cal, 5.0)) / MG, rel=1e-6)


# ------------------------------------------------------------------ what is not relative
def test_relative_without_temperature_terms_is_refused(tmp_path):
    cal = relative_cal(thermal=False)
    for fmt in ("px4", "ardupilot"):
        with pytest.raises(CalibfitError, match="no bias temperature terms") as err:
            export_text(tmp_path, cal, fmt, nominal_scale=K_NOMINAL)
        assert err.value.field == "fit.soak.relative"


def test_absolute_soak_fit_exports_offsets_and_scales_as_before(tmp_path):
    cal = relative_cal(relative=False)  # e.g. fit with --base: M, S, B(T_ref) calibrated
    terms = np.array(cal.terms)
    terms[6:9, 0] = -K_NOMINAL / SCALES
    cal = dataclasses.replace(cal, terms=terms)
    _, text, _ = export_text(tmp_path, cal, "px4", nominal_scale=K_NOMINAL, device_id=DEV)
    p = qgc_load(text)
    assert p["CAL_ACC0_ID"] == DEV
    assert [p[f"CAL_ACC0_{a}SCALE"] for a in "XYZ"] == pytest.approx(SCALES, rel=1e-7)
    path, _, _ = export_text(tmp_path, cal, "ardupilot", nominal_scale=K_NOMINAL)
    a = mavparm_load(path)
    assert {"INS_ACCOFFS_X", "INS_ACCSCAL_X", "INS_ACC1_CALTEMP"} <= set(a)


def test_cli_relative_export_says_the_vehicle_calibration_is_kept(tmp_path, capsys):
    from calibfit.cli import main  # reason: as the other CLI tests
    from calibfit.io.coefficients import write_coefficients  # reason: as the other CLI tests

    coeffs = tmp_path / "soak.json"
    write_coefficients(relative_cal(), coeffs)
    out = tmp_path / "soak.params"
    assert main(["export", str(coeffs), "--format", "px4", "--nominal-scale", str(K_NOMINAL),
                 "-o", str(out)]) == 0
    err = capsys.readouterr().err
    assert "vehicle keeps its own accelerometer offsets" in err
    assert "for the thermal correction alone (relative to 25 °C" in err
    _no_calibration_lines(qgc_load(out.read_text()), "CAL_")
    write_coefficients(relative_cal(thermal=False), coeffs)
    assert main(["export", str(coeffs), "--format", "ardupilot", "--nominal-scale",
                 str(K_NOMINAL), "-o", str(tmp_path / "x.parm")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "fit.soak.relative" in err and "nothing to export" in err
    assert not (tmp_path / "x.parm").exists()
