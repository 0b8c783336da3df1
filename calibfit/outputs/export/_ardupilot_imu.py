"""ArduPilot accelerometer (``INS_ACC*``) and gyroscope (``INS_GYR*``) files, with ``INS_TCALn``.

ArduPilot corrects its backend's output ``x`` (m/s², rad/s) as
(:mod:`calibfit.core.firmware.ardupilot`)

    x' = x − [p(clip(T) − 35) − p(clip(T_cal) − 35)],  clip to [TMIN, TMAX]
    a  = (x' − INS_ACCOFFS) ⊙ INS_ACCSCAL,     ω = x' − INS_GYROFFS,

with ``p(y) = (c1 + (c2 + c3·y)·y)·y·1e−6`` and ``T_cal`` =
``INS_ACCn_CALTEMP`` / ``INS_GYRn_CALTEMP``. calibfit re-expands its bias cubic
about 35 °C (exact), writes ``T_cal`` = ``--temperature`` (clipped into the
declared range) and the offsets (and accelerometer scales) at ``T_cal``.

Decisions, stated in the notes:

- ``TMIN``/``TMAX`` are the fitted range (or ``--temperature-range``) as is;
  the parameters' ``@Range −70 80`` is advisory and the firmware does not
  clip them, so a wider range is written and said to be outside it.
- ``INS_TCALn_ENABLE``, ``TMIN`` and ``TMAX`` are shared by the accelerometer
  and gyroscope terms of IMU ``n``: a thermal export sets ``ENABLE`` 1 (which
  also runs the other sensor's terms on the vehicle) and the range (which
  also clips them). A non-thermal export writes its own sensor's terms 0 and
  leaves ``ENABLE`` and the range as they are.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Final

import numpy as np
from numpy.polynomial import Polynomial
from numpy.typing import NDArray

from calibfit.core.calibration import Calibration
from calibfit.core.errors import CalibfitError
from calibfit.core.firmware import ardupilot as fw
from calibfit.outputs.export import _common as c
from calibfit.outputs.export._loss import (
    Correct,
    Loss,
    compute_loss,
    offset_only_dropped,
    offset_scale_dropped,
)
from calibfit.outputs.export._relative import (
    is_relative,
    reference_temperature,
    relative_probe,
    thermal_reference,
)

__all__ = ["ADVISORY_RANGE", "instance", "loss", "render", "shifted_terms"]

#: ``@Range`` of INS_TCALn_TMIN / TMAX: parameter-editor metadata, not applied by the firmware.
ADVISORY_RANGE: Final = (-70.0, 80.0)
#: ArduPilot's defaults for INS_TCALn_TMIN / TMAX.
_DEFAULT_RANGE = (0.0, 70.0)
_AXES = "XYZ"


@dataclass(frozen=True)
class _Spec:
    key: str  # INS_TCALn_{key}p_*
    label: str
    unit: str


_SPECS: Final = {"accelerometer": _Spec("ACC", "accelerometer", "m/s^2"),
                 "gyroscope": _Spec("GYR", "gyroscope", "rad/s")}


def instance(opts: c.ExportOptions) -> int:
    """IMU ``n`` (1–3, default 1)."""
    n = 1 if opts.instance is None else int(opts.instance)
    if not 1 <= n <= 3:
        raise CalibfitError(f"--instance must be 1 to 3 for ardupilot (IMU 1 … 3), got {n}")
    return n


def shifted_terms(terms: NDArray[np.float64], shift: float) -> NDArray[np.float64]:
    """Coefficients in ``y = ΔT − shift`` of cubics given in ΔT (rows of 4 terms)."""
    out = np.zeros_like(terms)
    for i, row in enumerate(np.atleast_2d(terms)):
        q = Polynomial(row)(Polynomial([shift, 1.0]))
        out[i, : len(q.coef)] = q.coef
    return out


def _names(sp: _Spec, n: int) -> tuple[str, str | None, str]:
    if sp.key == "ACC":
        return fw.accel_names(n)
    offs, caltemp = fw.gyro_names(n)
    return offs, None, caltemp


def render(cal: Calibration, opts: c.ExportOptions) -> tuple[str, list[str], tuple[str, ...]]:
    """The ``.parm`` text, notes for the user, and the dropped terms."""
    if is_relative(cal):
        return _render_relative(cal, opts)
    sp = _SPECS[c.sensor_of(cal)]
    k = c.nominal_scale(cal, opts, "ardupilot")
    n = instance(opts)
    offs_name, scal_name, caltemp_name = _names(sp, n)
    tcal = f"INS_TCAL{n}"
    notes: list[str] = []
    info: list[str] = []
    off = c.driver_offset_terms(cal, k)
    thermal = bool(np.any(off[:, 1:] != 0))
    t_cal = float(opts.temperature_c)
    lines: list[tuple[str, str]] = []
    if thermal:
        lo, hi = _range(cal, opts, tcal, notes, info)
        if not lo <= t_cal <= hi:
            notes.append(f"{caltemp_name} {t_cal:g} °C lies outside {lo:g} to {hi:g} °C; "
                         f"clipped to {min(max(t_cal, lo), hi):g} °C as the firmware would")
            t_cal = min(max(t_cal, lo), hi)
    offset = cal.values_at(t_cal)[9:12] / k
    if sp.key == "ACC":
        scale = c.driver_scale(cal, k, t_cal)
        if np.any(scale <= 0):
            bad = _AXES[int(np.argmin(scale))]
            raise CalibfitError(
                f"the {bad} scale −k/S would be {scale.min():.4g} (not positive): the sign of "
                "--nominal-scale or of the driver axis disagrees with S", field=f"S_{bad}")
        if np.any(np.abs(scale - 1) > 0.2):
            notes.append(f"{scal_name} outside ArduPilot's range 0.8 to 1.2 (check "
                         "--nominal-scale)")
        if np.any(np.abs(offset) > 3.5):
            notes.append(f"{offs_name} outside ArduPilot's range ±3.5 m/s² (check "
                         "--nominal-scale)")
    for j, a in enumerate(_AXES):
        lines.append((f"{offs_name}_{a}", c.float32_text(offset[j])))
    if sp.key == "ACC":
        for j, a in enumerate(_AXES):
            lines.append((f"{scal_name}_{a}", c.float32_text(scale[j])))
    else:
        notes.append("ArduPilot re-measures INS_GYROFFS at every boot while INS_GYR_CAL is 1 "
                     "(its default): set INS_GYR_CAL 0 to keep these offsets; the stated loss "
                     "is that of the offsets kept")
    lines.append((caltemp_name, c.float32_text(t_cal)))
    other = "gyroscope" if sp.key == "ACC" else "accelerometer"
    e = shifted_terms(off, fw.TEMP_REFERENCE - 25.0) if thermal else np.zeros((3, 4))
    if thermal:
        lines.extend(_enable_rows(tcal, other, n, (lo, hi), notes))
    else:
        info.append(f"no bias temperature terms: {tcal}_{sp.key}* written 0; {tcal}_ENABLE and "
                    "the range are left as they are")
    for p in range(1, 4):
        for j, a in enumerate(_AXES):
            lines.append((f"{tcal}_{sp.key}{p}_{a}", c.float32_text(e[j, p] * fw.SCALE_FACTOR)))
    dropped = offset_scale_dropped(cal) if sp.key == "ACC" else offset_only_dropped(cal, k)
    equation = ("a = (x - [p(T-35) - p(CALTEMP-35)] - OFFS) * SCAL" if sp.key == "ACC"
                else "w = x - [p(T-35) - p(CALTEMP-35)] - GYROFFS")
    head = c.comment_block(
        cal, f"calibfit export --format ardupilot ({sp.label}; MAVProxy/Mission Planner .parm)",
        [f"equation: {equation}", f"x = (raw - B_D)/k in {sp.unit}",
         f"nominal scale k = {k:.17g} {cal.raw_units} per {sp.unit}; offsets at {t_cal:g} C",
         *notes, *info])
    return head + "".join(f"{name} {val}\n" for name, val in lines), notes, dropped


def loss(cal: Calibration, opts: c.ExportOptions, params: dict[str, float]) -> Loss:
    """The worst difference of the parsed file through ArduPilot's path from calibfit's model."""
    if is_relative(cal):
        return _loss_relative(cal, opts, params)
    sp = _SPECS[c.sensor_of(cal)]
    k = c.nominal_scale(cal, opts, "ardupilot")
    n = instance(opts)
    apply = fw.apply_accel if sp.key == "ACC" else fw.apply_gyro

    def correct(raw: NDArray[np.float64], t: float) -> NDArray[np.float64]:
        return apply(c.driver_input(raw, cal, k), t, params, instance=n)

    dropped = offset_scale_dropped(cal) if sp.key == "ACC" else offset_only_dropped(cal, k)
    return compute_loss(cal, correct, dropped)


def _range(cal: Calibration, opts: c.ExportOptions, tcal: str, notes: list[str],
           info: list[str]) -> tuple[float, float]:
    """The declared ``TMIN``/``TMAX``, with its notes (outside the advisory ``@Range``)."""
    (lo, hi), range_notes = c.declared_range(cal, opts, _DEFAULT_RANGE)
    notes.extend(range_notes)
    if lo < ADVISORY_RANGE[0] or hi > ADVISORY_RANGE[1]:
        info.append(
            f"{tcal}_TMIN/TMAX {lo:g}/{hi:g} °C lie outside the parameters' advisory @Range "
            f"{ADVISORY_RANGE[0]:g} to {ADVISORY_RANGE[1]:g} °C: the firmware uses them as "
            "stored (AP_InertialSensor_tempcal.cpp clips T, not TMAX); a ground station may "
            "warn when loading")
    return lo, hi


def _enable_rows(tcal: str, other: str, n: int, declared: tuple[float, float],
                 notes: list[str]) -> list[tuple[str, str]]:
    """``INS_TCALn_ENABLE`` 1, ``TMIN``, ``TMAX``, with the note that they are shared."""
    notes.append(f"{tcal}_ENABLE, TMIN and TMAX are shared with the {other} terms of IMU {n}: "
                 f"ENABLE 1 also runs the {other} terms the vehicle holds, and this range "
                 "clips them too; reboot after loading")
    return [(f"{tcal}_ENABLE", "1"), (f"{tcal}_TMIN", c.float32_text(declared[0])),
            (f"{tcal}_TMAX", c.float32_text(declared[1]))]


def _render_relative(cal: Calibration, opts: c.ExportOptions
                     ) -> tuple[str, list[str], tuple[str, ...]]:
    """``INS_TCALn`` alone, of a relative soak-only fit (:mod:`._relative`)."""
    sp = _SPECS[c.sensor_of(cal)]
    k = c.nominal_scale(cal, opts, "ardupilot")
    n = instance(opts)
    offs_name, scal_name, caltemp_name = _names(sp, n)
    tcal = f"INS_TCAL{n}"
    ref = thermal_reference(cal, k, "ardupilot")
    t_ref = reference_temperature(cal)
    own = offs_name + (f"/{scal_name}" if scal_name else "")
    notes = [
        f"relative soak-only fit (fit.soak.relative): only {tcal}_ENABLE, TMIN, TMAX and "
        f"{tcal}_{sp.key}1…3 are written, not {own} nor {caltemp_name}: the vehicle keeps its "
        f"own {sp.label} offsets{', scales' if scal_name else ''} and the temperature they "
        f"were taken at ({caltemp_name}, recorded by its {sp.label} calibration), and the "
        f"curve adds its change from that temperature. A vehicle whose {caltemp_name} is "
        f"-300 (never calibrated) takes it as TMIN: calibrate the {sp.label} after loading"]
    info: list[str] = []
    lo, hi = _range(cal, opts, tcal, notes, info)
    other = "gyroscope" if sp.key == "ACC" else "accelerometer"
    lines = _enable_rows(tcal, other, n, (lo, hi), notes)
    e = shifted_terms(c.driver_offset_terms(ref, k), fw.TEMP_REFERENCE - 25.0)
    for p in range(1, 4):
        for j, a in enumerate(_AXES):
            lines.append((f"{tcal}_{sp.key}{p}_{a}", c.float32_text(e[j, p] * fw.SCALE_FACTOR)))
    info.append(f"the stated loss is that of the thermal correction alone: the vehicle's own "
                f"{own} as the base it adds to, taken at {caltemp_name} = T_ref = {t_ref:g} °C "
                "(offsets 0 and scales 1 here; on a vehicle with scales s the difference is s "
                "times it)")
    equation = ("a = (x - [p(T-35) - p(CALTEMP-35)] - OFFS) * SCAL" if sp.key == "ACC"
                else "w = x - [p(T-35) - p(CALTEMP-35)] - GYROFFS")
    head = c.comment_block(
        cal, f"calibfit export --format ardupilot ({sp.label} thermal block; MAVProxy/Mission "
        "Planner .parm)",
        [f"equation: {equation}; OFFS, SCAL and CALTEMP are the vehicle's own",
         f"x = (raw - B_D)/k in {sp.unit}; p(T-35) - p(T_ref-35) = (B(T) - B(T_ref))/k, "
         f"T_ref = {t_ref:g} C",
         f"nominal scale k = {k:.17g} {cal.raw_units} per {sp.unit}", *notes, *info])
    return head + "".join(f"{name} {val}\n" for name, val in lines), notes, ()


def _loss_relative(cal: Calibration, opts: c.ExportOptions, params: dict[str, float]) -> Loss:
    """``INS_TCALn``'s loss against ``x − (B(T) − B(T_ref))/k``, ``CALTEMP`` = ``T_ref``."""
    sp = _SPECS[c.sensor_of(cal)]
    k = c.nominal_scale(cal, opts, "ardupilot")
    n = instance(opts)
    offs_name, scal_name, caltemp_name = _names(sp, n)
    ref = thermal_reference(cal, k, "ardupilot")
    t_ref = reference_temperature(cal)
    apply = fw.apply_accel if sp.key == "ACC" else fw.apply_gyro

    def path(p: dict[str, float]) -> Correct:
        def correct(raw: NDArray[np.float64], t: float) -> NDArray[np.float64]:
            return apply(c.driver_input(raw, ref, k), t, p, instance=n)
        return correct

    vehicle = {**params, caltemp_name: t_ref}
    own = offs_name + (f"/{scal_name}" if scal_name else "")
    probe = relative_probe(cal, f"the vehicle's own {own} taken at {caltemp_name} = "
                                f"{t_ref:g} °C")
    never = (f"{caltemp_name} is at its default -300 (never calibrated; ArduPilot uses TMIN)",
             path(dict(params)))
    return compute_loss(ref, path(vehicle), (), probe=probe, scenarios=[never])
