"""PX4, ArduPilot and VectorNav exports: round trips, exactness, and the stated loss."""

from __future__ import annotations

import numpy as np
import pytest
from test_export_common import K_NOMINAL, U32, make_cal

from calibfit.core import model
from calibfit.core.calibration import Calibration
from calibfit.core.errors import CalibfitError
from calibfit.outputs.export import ExportOptions, export_calibration, format_module, render_checked
from calibfit.outputs.export._common import MG
from calibfit.outputs.export._loss import G0

DRIVER = ("px4", "ardupilot", "vectornav")
OPTS = ExportOptions(nominal_scale=K_NOMINAL)
#: PX4 with the sensor's id and thermal compensation switched on: the file as calibfit intends.
PX4_FULL = ExportOptions(nominal_scale=K_NOMINAL, device_id=2490378, tc_enable=True)


def opts_for(fmt: str) -> ExportOptions:
    """Options under which each format's file applies as calibfit's model intends."""
    return PX4_FULL if fmt == "px4" else OPTS


def float32_bound_mg(cal: Calibration, fmt: str) -> float:
    """Worst error from storing the exported numbers as float32, in mg.

    Every parameter carries a relative error ≤ u = 2⁻²⁴; each output component
    is a sum of at most 4 such terms, each bounded by |scale|·(|x| + |offset| +
    Σ|thermal term|·|ΔT|ᵏ), taken at the largest |ΔT| of the range (about the
    format's own reference temperature: 25 °C, 35 °C for ArduPilot's cubic).
    """
    lo, hi = cal.valid_temperature_c or (25.0, 25.0)
    k = K_NOMINAL
    x = G0 * 1.1 + np.max(np.abs(cal.terms[9:12, 0])) / k
    s = np.max(np.abs(k / cal.terms[6:9, 0])) * (1 + 1e-2)
    dt = max(abs(lo - 25), abs(hi - 25), 10.0) + 10.0  # ArduPilot expands about 35 °C
    thermal = np.sum(np.abs(cal.terms[9:12, 1:]) / k * dt ** np.arange(1, 4)) * 8
    return 3 * U32 * s * (x + x + thermal) / MG


@pytest.mark.parametrize("fmt", DRIVER)
def test_round_trip_parse(fmt):
    cal = make_cal(10)
    text, _, loss = render_checked(cal, fmt, OPTS)
    mod = format_module(fmt)
    params = mod.parse(text)
    again, _, _ = render_checked(cal, fmt, OPTS)
    assert mod.parse(again) == params if fmt != "vectornav" else True
    if fmt == "vectornav":
        M, S, B = model.unpack(cal.values_at(25.0))
        np.testing.assert_allclose(params["C"], -K_NOMINAL * model.k_from_ms(M, S), rtol=1e-7)
        np.testing.assert_allclose(params["B"], B / K_NOMINAL, rtol=1e-7)
    else:
        name = "CAL_ACC0_XSCALE" if fmt == "px4" else "INS_ACCSCAL_X"
        assert params[name] == pytest.approx(-K_NOMINAL / cal.terms[6, 0], rel=1e-7)
    assert loss is not None and text.count("# loss:") == 1


@pytest.mark.parametrize("fmt", ("px4", "ardupilot"))
def test_exact_for_diagonal_scale_and_bias_only_tempco(fmt):
    cal = make_cal(
        11, misalignment=False, scale_tempco=False, bias_tempco=True, valid=(-20.0, 70.0)
    )
    _, _, loss = render_checked(cal, fmt, opts_for(fmt))
    assert loss.dropped == ()
    if fmt == "ardupilot":
        assert loss.worst_mg < float32_bound_mg(cal, fmt)
        assert loss.worst_mg < 1e-3  # and the bound itself is small: float32 only
        return
    # PX4 holds its thermal offsets up to 1 °C away (republish rule): the error is the
    # change of the bias over that 1 °C, the same in every orientation, plus float32
    lo, hi = cal.valid_temperature_c
    t = np.linspace(lo, hi, 25)
    scale = -K_NOMINAL / cal.terms[6:9, 0]

    def bias(tt):
        d = np.clip(tt, lo, hi) - 25.0
        return np.polynomial.polynomial.polyval(d, cal.terms[9:12].T).T / K_NOMINAL

    band = max(np.linalg.norm((bias(t + d) - bias(t)) * scale, axis=1).max()
               for d in np.linspace(-1, 1, 9)) / MG
    assert band > 0.05  # ≈ 0.2 mg/°C at the ends of the range
    assert abs(loss.worst_mg - band) < float32_bound_mg(cal, fmt)


def test_vectornav_exact_at_one_temperature_with_full_misalignment():
    cal = make_cal(12, scale_tempco=False, bias_tempco=False, m_tempco=False, valid=None)
    _, _, loss = render_checked(cal, "vectornav", OPTS)
    assert loss.dropped == ()
    assert loss.worst_mg < float32_bound_mg(cal, "vectornav")


@pytest.mark.parametrize("fmt", ("px4", "ardupilot"))
def test_stated_loss_of_one_misalignment_term(fmt):
    """Dropping M_XY = m costs exactly |m|·g at A along y: |m|·1000 mg."""
    terms = model.identity_terms(scale=-K_NOMINAL, bias=[12.0, -30.0, 5.0])
    m = 2e-3
    terms[model.COEFF_NAMES.index("M_XY"), 0] = m
    cal = Calibration("U", "counts", "reference", np.zeros(3), terms, np.zeros((12, 4)), "truth")
    _, _, loss = render_checked(cal, fmt, opts_for(fmt))
    assert loss.dropped == ("M_XY.0",)
    # the direction lattice reaches within its spacing of +y: cos(0.056) ≥ 1 − 1.6e-3
    assert m * 1000 * (1 - 2e-3) <= loss.worst_mg <= m * 1000 * (1 + 1e-5)
    assert abs(loss.direction[1]) > 0.99


@pytest.mark.parametrize("fmt", DRIVER)
def test_typical_unit_loses_something_and_says_what(fmt):
    cal = make_cal(13)
    _, _, loss = render_checked(cal, fmt, OPTS)
    assert loss.worst_mg > 1.0
    constant_m = [d for d in loss.dropped if d.startswith("M_") and d.endswith(".0")]
    assert bool(constant_m) == (fmt != "vectornav")
    assert any(d.startswith("B_") for d in loss.dropped) == (fmt == "vectornav")


def test_scale_tempco_loss_matches_its_size():
    """Only a linear S_X tempco: PX4's a = (S(T)/S0)·A, so the loss is g·tc·|ΔT|max."""
    terms = model.identity_terms(scale=-K_NOMINAL)
    tc = 200e-6  # per °C
    terms[6, 1] = -K_NOMINAL * tc
    cal = Calibration(
        "U",
        "counts",
        "reference",
        np.zeros(3),
        terms,
        np.zeros((12, 4)),
        "truth",
        valid_temperature_c=(-15.0, 65.0),
    )
    _, _, loss = render_checked(cal, "px4", OPTS)
    expected = G0 * tc * 40.0 / MG  # worst |ΔT| = 40 °C, error along x ∝ A_x
    # the lattice reaches within its spacing of ±x: cos(0.056) ≥ 1 − 1.6e-3
    assert expected * (1 - 2e-3) <= loss.worst_mg <= expected * (1 + 1e-6)
    assert loss.reference_mg < 1e-3
    assert loss.dropped == ("S_X.1",)


def test_px4_thermal_parameters_and_clamping():
    cal = make_cal(14, valid=(0.0, 50.0))
    text, _, _ = render_checked(
        cal, "px4", ExportOptions(nominal_scale=K_NOMINAL, device_id=123, tc_enable=True))
    p = format_module("px4").parse(text)
    assert p["TC_A_ENABLE"] == 1 and p["TC_A0_TREF"] == 25 and p["TC_A0_ID"] == 123
    assert (p["TC_A0_TMIN"], p["TC_A0_TMAX"]) == (0.0, 50.0)
    assert p["TC_A0_X1_0"] == pytest.approx(cal.terms[9, 1] / K_NOMINAL, rel=1e-7)
    # PX4 holds the offset at its TMAX value above the range
    mod = format_module("px4")
    x = np.zeros((1, 3))
    np.testing.assert_array_equal(mod.correct(p, x, 80.0), mod.correct(p, x, 50.0))
    assert "1\t1\tCAL_ACC0_ID\t123\t6" in text


def test_ardupilot_reexpansion_about_35c_is_exact():
    from calibfit.outputs.export.ardupilot import shifted_terms

    rng = np.random.default_rng(5)
    c = rng.normal(size=(3, 4))
    e = shifted_terms(c, 10.0)
    for t in (-30.0, 35.0, 70.0):
        np.testing.assert_allclose(
            np.polynomial.polynomial.polyval(t - 35, e.T),
            np.polynomial.polynomial.polyval(t - 25, c.T),
            rtol=1e-12,
        )


def test_ardupilot_instance_names_and_limits(tmp_path):
    cal = make_cal(15, valid=(-40.0, 85.0))
    opts = ExportOptions(nominal_scale=K_NOMINAL, instance=2)
    with pytest.warns(UserWarning) as rec:
        export_calibration(cal, "ardupilot", tmp_path / "a.parm", opts)
    assert not any("clipped" in str(w.message) for w in rec)
    text, _, _ = render_checked(
        cal, "ardupilot", ExportOptions(nominal_scale=K_NOMINAL, instance=2)
    )
    p = format_module("ardupilot").parse(text)
    assert {"INS_ACC2OFFS_X", "INS_ACC2SCAL_Z", "INS_ACC2_CALTEMP", "INS_TCAL2_ACC3_Z"} <= set(p)
    # the @Range -70 80 is advisory: the firmware uses TMAX as stored, so the fit range stays
    assert p["INS_TCAL2_TMAX"] == 85.0 and "advisory @Range -70 to 80" in text


def test_vectornav_checksum_matches_the_manual_example():
    from calibfit.outputs.export.vectornav import checksum

    # UM001 register 25 example: $VNRRG,25,1,0,0,0,1,0,0,0,1,0,0,0*75; Write Settings $VNWNV*57
    assert checksum("VNRRG,25,1,0,0,0,1,0,0,0,1,0,0,0") == "75"
    assert checksum("VNWNV") == "57"
    text, _, _ = render_checked(make_cal(16), "vectornav", OPTS)
    bad = text.replace("$VNWRG,25,1", "$VNWRG,25,2", 1)
    with pytest.raises(ValueError, match="checksum"):
        format_module("vectornav").parse(bad)


def test_counts_without_nominal_scale_are_refused():
    cal = make_cal(17)
    for fmt in DRIVER:
        with pytest.raises(CalibfitError, match="--nominal-scale"):
            render_checked(cal, fmt, ExportOptions())


def test_ms2_raw_units_need_no_nominal_scale():
    cal = make_cal(18, raw_units="m/s^2", b_d=0.0)
    # rescale the simulated unit to m/s² raw output: S ≈ −1, B in m/s²
    t = cal.terms.copy()
    t[6:12] /= K_NOMINAL
    cal = Calibration(
        cal.sensor_id,
        "m/s^2",
        "reference",
        np.zeros(3),
        t,
        cal.std,
        "laplace",
        valid_temperature_c=cal.valid_temperature_c,
    )
    a, _, la = render_checked(cal, "px4", ExportOptions())
    p = format_module("px4").parse(a)
    assert p["CAL_ACC0_XSCALE"] == pytest.approx(-1 / t[6, 0], rel=1e-7)
    assert la.worst_mg > 0


def test_wrong_sign_of_nominal_scale_is_refused():
    with pytest.raises(CalibfitError, match="not positive"):
        render_checked(make_cal(19), "px4", ExportOptions(nominal_scale=-K_NOMINAL))
