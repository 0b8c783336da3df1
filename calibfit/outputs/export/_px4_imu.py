"""PX4 accelerometer (``CAL_ACCn``, ``TC_An``) and gyroscope (``CAL_GYROn``, ``TC_Gn``) files.

PX4 corrects its driver's output ``x`` (m/s², rad/s) as
(:mod:`calibfit.core.firmware.px4`)

    a = R · ((x − o_T(T) − o) ⊙ s),     ω = R · (x − o_T(T) − o),
    o_T = X0 + X1·d + X2·d² + X3·d³,   d = clip(T, TMIN, TMAX) − TREF.

calibfit writes ``o = B0/k``, ``s = −k/S(--temperature)`` (accelerometer)
and, for a bias with temperature terms, ``TREF = 25 °C``, ``Xp = Bp/k``. What
the vehicle then does differs from that in four ways, each decided here and
stated in the notes and in the loss:

- **The 0.01 rule.** At boot PX4 takes an offset or scale vector only if it
  differs from 0 (1) by more than 0.01 in norm. A smaller offset is carried
  in ``TC_xn_X0`` instead (no threshold) whenever the thermal block is
  written; otherwise the file writes 0 and says so. A smaller scale change
  cannot be carried by any parameter: the file writes 1 (what the vehicle
  uses at every boot) and says what it costs.
- **Ids.** ``CAL_xn_*`` applies only to the device whose id ``CAL_xn_ID``
  holds, ``TC_xn_*`` only when ``TC_xn_ID`` matches: both are written from
  ``--device-id`` or ``fit.device_id``; without one the loss is that of a
  vehicle whose ids are 0 (nothing applies) and the match case is stated
  beside it.
- **``TC_x_ENABLE``** is global (every sensor of that type); it is written
  only with ``--tc-enable``. Without it the loss is that of a vehicle with
  ``TC_x_ENABLE`` 0 (its default), and the enabled case is stated beside it.
- **Republishing.** Thermal offsets are republished only after a change of
  more than 1 °C: the loss takes the worst offset held anywhere within 1 °C.

A relative soak-only fit (``fit.soak.relative``,
:mod:`calibfit.outputs.export._relative`) writes the ``TC_xn`` block alone,
``Xp`` the terms of ``(B(T) − B(T_ref))/k``: no ``CAL_xn_*`` (offsets,
scales, id, priority), so the vehicle keeps its own calibration.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Final

import numpy as np
from numpy.typing import NDArray

from calibfit.core.calibration import Calibration
from calibfit.core.errors import CalibfitError
from calibfit.core.firmware import px4 as fw
from calibfit.outputs.export import _common as c
from calibfit.outputs.export._loss import (
    Correct,
    Loss,
    compute_loss,
    offset_only_dropped,
    offset_scale_dropped,
)
from calibfit.outputs.export._px4_common import (
    INT32,
    REAL32,
    UNKNOWN_DEVICE,
    DeviceId,
    device_id,
    instance,
    text_of,
)
from calibfit.outputs.export._relative import (
    is_relative,
    reference_temperature,
    relative_probe,
    thermal_reference,
)

__all__ = ["HELD_C", "loss", "render"]

#: PX4's defaults for TC_xn_TMIN / TMAX.
_DEFAULT_RANGE = (0.0, 100.0)
#: Offsets of the held temperature searched by the loss (republish rule: ±1 °C).
HELD_C: Final = np.linspace(-fw.REPUBLISH_DELTA_C, fw.REPUBLISH_DELTA_C, 9)
_AXES = "XYZ"


@dataclass(frozen=True)
class _Spec:
    sensor: str  # CAL_ prefix sensor string
    tc: str  # TC_ letter
    label: str
    unit: str
    plural: str


_SPECS: Final = {
    "accelerometer": _Spec("ACC", "A", "accelerometer", "m/s^2", "accelerometers"),
    "gyroscope": _Spec("GYRO", "G", "gyroscope", "rad/s", "gyroscopes"),
}


def _equation(sensor: str) -> str:
    """What PX4 does with the file's parameters, for the header (``ACC`` or a gyroscope)."""
    return ("a = (x - TC_offset(T) - CAL_OFF) * CAL_SCALE" if sensor == "ACC"
            else "w = x - TC_offset(T) - CAL_OFF")

def _vec(v: NDArray[np.float64]) -> str:
    return "(" + ", ".join(f"{x:.4g}" for x in v) + ")"


def render(cal: Calibration, opts: c.ExportOptions) -> tuple[str, list[str], tuple[str, ...]]:
    """The ``.params`` text, notes for the user, and the dropped terms."""
    if is_relative(cal):
        return _render_relative(cal, opts)
    sp = _SPECS[c.sensor_of(cal)]
    k = c.nominal_scale(cal, opts, "px4")
    n = instance(opts, f"CAL_{sp.sensor}")
    dev = device_id(cal, opts)
    cal_ = f"CAL_{sp.sensor}{n}"
    tcn = f"TC_{sp.tc}{n}"
    notes: list[str] = []
    info: list[str] = []
    off = c.driver_offset_terms(cal, k)
    thermal = bool(np.any(off[:, 1:] != 0))
    o = off[:, 0].astype(np.float32).astype(float)
    offset_ok = fw.change_taken(np.zeros(3), o)
    write_tc = thermal or (opts.tc_enable and not offset_ok and bool(np.any(o != 0)))
    fold = write_tc and not offset_ok and bool(np.any(o != 0))
    norm = float(np.linalg.norm(o))
    if fold:
        info.append(f"the offsets {_vec(o)} {sp.unit} differ from 0 by {norm:.3g} (norm), not "
                    f"more than PX4's 0.01: {cal_}_*OFF would be ignored at boot, so they are in "
                    f"{tcn}_X0_* (no threshold) and {cal_}_*OFF is 0")
    elif not offset_ok and np.any(o != 0):
        notes.append(
            f"the fitted offsets {_vec(o)} {sp.unit} differ from 0 by {norm:.3g} (norm), not "
            f"more than 0.01: PX4 ignores such a change at boot ({sp.label} set_offset), so "
            f"{cal_}_*OFF is written 0, what the vehicle will use (counted in the loss); fix: "
            f"add --tc-enable (and the device id) and calibfit carries them in {tcn}_X0_*")
    rows: list[tuple[str, str, int]] = []
    if dev is not None:
        rows.append((f"{cal_}_ID", str(dev.signed), INT32))
        rows.append((f"{cal_}_PRIO", "50", INT32))
        info.append(f"device id {dev.unsigned} (from {dev.source}) written as {dev.signed}")
    else:
        notes.append(
            f"{cal_}_ID not written (no --device-id, no fit.device_id): PX4 applies {cal_}_* "
            f"only to the device whose id {cal_}_ID already holds, and nothing on a vehicle "
            f"where it is 0; the stated loss is that case. Give --device-id (calibfit inspect "
            f"LOG shows it)")
    for j, a in enumerate(_AXES):
        rows.append((f"{cal_}_{a}OFF", c.float32_text(0.0 if fold or not offset_ok else o[j]),
                     REAL32))
    dropped = offset_scale_dropped(cal) if sp.sensor == "ACC" else offset_only_dropped(cal, k)
    if sp.sensor == "ACC":
        scale = c.driver_scale(cal, k, opts.temperature_c)
        if np.any(scale <= 0):
            bad = _AXES[int(np.argmin(scale))]
            raise CalibfitError(
                f"the {bad} scale −k/S would be {scale.min():.4g} (not positive): the sign of "
                "--nominal-scale or of the driver axis disagrees with S", field=f"S_{bad}")
        s32 = scale.astype(np.float32).astype(float)
        if not fw.change_taken(np.ones(3), s32):
            notes.append(
                f"the fitted scales {_vec(s32)} differ from 1 by "
                f"{float(np.linalg.norm(s32 - 1)):.3g} (norm), not more than 0.01: PX4 ignores "
                f"such a change at every boot (Accelerometer::set_scale), so {cal_}_*SCALE is "
                f"written 1, what the vehicle will use; no PX4 parameter can carry it (cost in "
                f"the loss)")
            s32 = np.ones(3)
        for j, a in enumerate(_AXES):
            rows.append((f"{cal_}_{a}SCALE", c.float32_text(s32[j]), REAL32))
    enable = f"TC_{sp.tc}_ENABLE"
    if write_tc:
        (lo, hi), range_notes = c.declared_range(cal, opts, _DEFAULT_RANGE)
        notes.extend(range_notes)
        x0 = o if fold else np.zeros(3)
        rows.extend(_tc_block(sp, tcn, dev, opts, np.column_stack([x0, off[:, 1:]]), (lo, hi),
                              notes))
        if thermal:
            info.append("PX4 republishes thermal offsets after a change of more than 1 °C: the "
                        "loss holds them anywhere within 1 °C")
    elif opts.tc_enable:
        notes.append(f"--tc-enable: nothing to enable (no thermal terms, offsets above 0.01); "
                     f"{enable} is left as the vehicle has it")
    elif cal.is_thermal:
        info.append(f"no bias temperature terms: no {tcn} block written")
    equation = _equation(sp.sensor)
    text = text_of(cal, f"calibfit export --format px4 ({sp.label}; QGroundControl parameter "
                   "file)", [
        f"equation: {equation}, x = (raw - B_D)/k in {sp.unit}",
        f"nominal scale k = {k:.17g} {cal.raw_units} per {sp.unit}",
        f"fitted offsets at 25 C: {_vec(off[:, 0])} {sp.unit}",
        *([f"scales evaluated at {opts.temperature_c:g} C"] if sp.sensor == "ACC" else []),
        *notes, *info,
    ], rows)
    return text, notes, dropped


def _tc_block(sp: _Spec, tcn: str, dev: DeviceId | None, opts: c.ExportOptions,
              x: NDArray[np.float64], declared: tuple[float, float],
              notes: list[str]) -> list[tuple[str, str, int]]:
    """The ``TC_xn`` rows (``TC_x_ENABLE`` with ``--tc-enable``) of terms ``x`` (3, 4)."""
    enable = f"TC_{sp.tc}_ENABLE"
    rows: list[tuple[str, str, int]] = []
    if opts.tc_enable:
        rows.append((enable, "1", INT32))
        notes.append(f"{enable} = 1 is GLOBAL: it switches thermal compensation on for every "
                     f"{sp.label} of the vehicle that has a TC_{sp.tc}0…3 block with its id, "
                     "not only this one; check the others' blocks; reboot after loading")
    else:
        notes.append(f"{enable} not written (global; add --tc-enable to write it): the "
                     f"{tcn} terms run only if the vehicle already has {enable} = 1; the "
                     "stated loss is that of its default 0")
    if dev is not None:
        rows.append((f"{tcn}_ID", str(dev.signed), INT32))
    else:
        notes.append(f"{tcn}_ID not written: the thermal terms never run unless {tcn}_ID "
                     "already holds this device's id (its default 0 matches no device)")
    for p in range(4):
        for j in range(3):
            rows.append((f"{tcn}_X{p}_{j}", c.float32_text(x[j, p]), REAL32))
    rows.append((f"{tcn}_TREF", c.float32_text(25.0), REAL32))
    rows.append((f"{tcn}_TMIN", c.float32_text(declared[0]), REAL32))
    rows.append((f"{tcn}_TMAX", c.float32_text(declared[1]), REAL32))
    return rows


def _render_relative(cal: Calibration, opts: c.ExportOptions
                     ) -> tuple[str, list[str], tuple[str, ...]]:
    """The ``TC_xn`` block alone, of a relative soak-only fit (:mod:`._relative`)."""
    sp = _SPECS[c.sensor_of(cal)]
    k = c.nominal_scale(cal, opts, "px4")
    n = instance(opts, f"TC_{sp.tc}")
    dev = device_id(cal, opts)
    tcn = f"TC_{sp.tc}{n}"
    ref = thermal_reference(cal, k, "px4")
    t_ref = reference_temperature(cal)
    off = c.driver_offset_terms(ref, k)
    notes = [
        f"relative soak-only fit (fit.soak.relative): only the {tcn} thermal block is written, "
        f"no CAL_{sp.sensor}* parameter: the vehicle keeps its own {sp.label} offsets, scales "
        f"and ids, and the thermal offsets (0 at T_ref = {t_ref:g} °C) add to them. After "
        f"loading, recalibrate the {sp.label} with TC_{sp.tc}_ENABLE = 1 (PX4's thermal "
        f"procedure) so CAL_{sp.sensor}*OFF is taken with the curve applied; else those "
        f"offsets count as taken at {t_ref:g} °C"]
    (lo, hi), range_notes = c.declared_range(cal, opts, _DEFAULT_RANGE)
    notes.extend(range_notes)
    rows = _tc_block(sp, tcn, dev, opts, off, (lo, hi), notes)
    info = ["the stated loss is that of the thermal correction alone: the vehicle's own "
            f"CAL_{sp.sensor}* as the base it adds to (PX4's defaults here, offset 0 and scale 1; "
            "on a vehicle with scales s the difference is s times it)",
            "PX4 republishes thermal offsets after a change of more than 1 °C: the loss holds "
            "them anywhere within 1 °C"]
    if dev is not None:
        info.append(f"device id {dev.unsigned} (from {dev.source}) written as {dev.signed}")
    equation = _equation(sp.sensor)
    text = text_of(cal, f"calibfit export --format px4 ({sp.label} thermal block; "
                   "QGroundControl parameter file)", [
        f"equation: {equation}, x = (raw - B_D)/k in {sp.unit}; CAL_* are the vehicle's own",
        f"nominal scale k = {k:.17g} {cal.raw_units} per {sp.unit}",
        f"TC_offset(T) = (B(T) - B(T_ref))/k, T_ref = {t_ref:g} C",
        *notes, *info,
    ], rows)
    return text, notes, ()


def _path(cal: Calibration, sp: _Spec, k: float,
          phys: int) -> Callable[[dict[str, float]], Correct]:
    """PX4's correction of parameters ``p``, offsets held anywhere within 1 °C when thermal."""
    apply = fw.apply_accel if sp.sensor == "ACC" else fw.apply_gyro

    def path(p: dict[str, float]) -> Correct:
        state = fw.sensor_state(p, sp.sensor, phys)

        def correct(raw: NDArray[np.float64], t: float) -> NDArray[np.float64]:
            x = c.driver_input(raw, cal, k)
            if state.thermal is None:
                return apply(x, t, p, device_id=phys, republish=False)
            return np.stack([apply(x, t + d, p, device_id=phys, republish=False)
                             for d in HELD_C])
        return correct
    return path


def _loss_relative(cal: Calibration, opts: c.ExportOptions, params: dict[str, float]) -> Loss:
    """The thermal block's loss against ``x − (B(T) − B(T_ref))/k`` (:mod:`._relative`)."""
    sp = _SPECS[c.sensor_of(cal)]
    k = c.nominal_scale(cal, opts, "px4")
    n = instance(opts, f"TC_{sp.tc}")
    dev = device_id(cal, opts)
    phys = dev.unsigned if dev is not None else UNKNOWN_DEVICE
    ref = thermal_reference(cal, k, "px4")
    path = _path(ref, sp, k, phys)
    conds: list[str] = []
    alt = dict(params)
    if f"TC_{sp.tc}{n}_ID" not in params:
        conds.append(f"TC_{sp.tc}{n}_ID already holds this device's id")
        alt[f"TC_{sp.tc}{n}_ID"] = fw.device_id_param(phys)
    if f"TC_{sp.tc}_ENABLE" not in params:
        conds.append(f"TC_{sp.tc}_ENABLE is already 1")
        alt[f"TC_{sp.tc}_ENABLE"] = 1
    scenarios = [(" and ".join(conds), path(alt))] if conds else []
    probe = relative_probe(cal, f"the vehicle's own CAL_{sp.sensor}*")
    return compute_loss(ref, path(params), (), probe=probe, scenarios=scenarios)


def loss(cal: Calibration, opts: c.ExportOptions, params: dict[str, float]) -> Loss:
    """The worst difference of the parsed file through PX4's path from calibfit's model."""
    if is_relative(cal):
        return _loss_relative(cal, opts, params)
    sp = _SPECS[c.sensor_of(cal)]
    k = c.nominal_scale(cal, opts, "px4")
    n = instance(opts, f"CAL_{sp.sensor}")
    dev = device_id(cal, opts)
    phys = dev.unsigned if dev is not None else UNKNOWN_DEVICE
    path = _path(cal, sp, k, phys)
    conds: list[str] = []
    alt = dict(params)
    tc_written = f"TC_{sp.tc}{n}_TREF" in params
    if dev is None:
        conds.append(f"CAL_{sp.sensor}{n}_ID" + (f" and TC_{sp.tc}{n}_ID" if tc_written else "")
                     + " already hold this device's id")
        alt[f"CAL_{sp.sensor}{n}_ID"] = fw.device_id_param(phys)
        if tc_written:
            alt[f"TC_{sp.tc}{n}_ID"] = fw.device_id_param(phys)
    if tc_written and f"TC_{sp.tc}_ENABLE" not in params:
        conds.append(f"TC_{sp.tc}_ENABLE is already 1")
        alt[f"TC_{sp.tc}_ENABLE"] = 1
    scenarios = [(" and ".join(conds), path(alt))] if conds else []
    dropped = offset_scale_dropped(cal) if sp.sensor == "ACC" else offset_only_dropped(cal, k)
    return compute_loss(cal, path(params), dropped, scenarios=scenarios)
