"""PX4 magnetometer file: ``CAL_MAGn_{X,Y,Z}OFF``, ``SCALE``, ``ODIAG`` (gauss).

PX4 corrects its driver's field ``x`` (gauss) as
(``Magnetometer.hpp``, ``Correct``; :func:`calibfit.core.firmware.px4.apply_mag`)

    m = R · (S · (x + P·COMP − OFF)),   S symmetric: diagonal SCALE, off-diagonal ODIAG.

calibfit's model in driver units is ``A = C·(x − b)`` with ``C = M·diag(−k/S)``
(``x`` and ``A`` in µT, 1 gauss = 100 µT). The file holds ``OFF = b/100``
gauss and ``S = (C + Cᵀ)/2``, the nearest symmetric matrix; the antisymmetric
part (a small rotation) and every temperature term are dropped, all evaluated
at ``--temperature``. The 0.01 rule applies to each of the three vectors
(offsets 0.01 gauss = 1 µT, diagonal, off-diagonal): a part that does not
change by more than that from 0 (1) is ignored at boot, written as its boot
value, and counted in the loss. ``CAL_MAGn_*COMP`` (motor interference) is
not written.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from calibfit.core.calibration import Calibration
from calibfit.core.firmware import px4 as fw
from calibfit.outputs.export import _common as c
from calibfit.outputs.export._loss import (
    Correct,
    Loss,
    compass_soft_iron,
    compute_loss,
    soft_iron_dropped,
)
from calibfit.outputs.export._px4_common import (
    INT32,
    REAL32,
    UNKNOWN_DEVICE,
    device_id,
    instance,
    text_of,
)

__all__ = ["GAUSS_UT", "loss", "render"]

#: µT per gauss.
GAUSS_UT = 100.0
_AXES = "XYZ"



def render(cal: Calibration, opts: c.ExportOptions) -> tuple[str, list[str], tuple[str, ...]]:
    """The ``.params`` text, notes for the user, and the dropped terms."""
    k = c.nominal_scale(cal, opts, "px4")
    n = instance(opts, "CAL_MAG")
    dev = device_id(cal, opts)
    pre = f"CAL_MAG{n}"
    t = float(opts.temperature_c)
    sym, b = compass_soft_iron(cal, k, t)
    notes: list[str] = []
    info: list[str] = []
    f32 = np.float32
    parts = {
        "OFF": (np.asarray(b / GAUSS_UT, dtype=f32).astype(float), np.zeros(3), "offsets"),
        "SCALE": (np.diag(sym).astype(f32).astype(float), np.ones(3), "scales"),
        "ODIAG": (np.array([sym[0, 1], sym[0, 2], sym[1, 2]], dtype=f32).astype(float),
                  np.zeros(3), "off-diagonals"),
    }
    rows: list[tuple[str, str, int]] = []
    if dev is not None:
        rows.append((f"{pre}_ID", str(dev.signed), INT32))
        info.append(f"device id {dev.unsigned} (from {dev.source}) written as {dev.signed}")
    else:
        notes.append(f"{pre}_ID not written (no --device-id, no fit.device_id): PX4 applies "
                     f"{pre}_* only to the device whose id {pre}_ID already holds, and nothing "
                     "where it is 0; the stated loss is that case. Give --device-id")
    for suffix, (value, boot, what) in parts.items():
        if not fw.change_taken(boot, value) and np.any(value != boot):
            notes.append(
                f"the fitted {what} {tuple(round(float(v), 6) for v in value)} differ from "
                f"{boot[0]:g} by {float(np.linalg.norm(value - boot)):.3g} (norm), not more than "
                f"0.01: PX4 ignores such a change at boot (Magnetometer.cpp), so {pre}_*{suffix} "
                "is written as the vehicle will use it (cost in the loss)")
            value = boot
        for j, a in enumerate(_AXES):
            rows.append((f"{pre}_{a}{suffix}", c.float32_text(value[j]), REAL32))
    if cal.is_thermal:
        info.append(f"PX4 has no magnetometer thermal terms here: evaluated at {t:g} C")
    text = text_of(cal, "calibfit export --format px4 (magnetometer; QGroundControl parameter "
                   "file)", [
        "equation: m = S * (x - OFF), S symmetric (SCALE diagonal, ODIAG xy xz yz), gauss",
        f"x = (raw - B_D)/k in uT, k = {k:.17g} {cal.raw_units} per uT; 1 gauss = 100 uT",
        "CAL_MAGn_*COMP (motor compensation) and CAL_MAGn_ROT are left as the vehicle has them",
        *notes, *info,
    ], rows)
    return text, notes, soft_iron_dropped(cal, k, t)


def loss(cal: Calibration, opts: c.ExportOptions, params: dict[str, float]) -> Loss:
    """The worst difference, µT, of the parsed file through PX4's path from calibfit's model."""
    k = c.nominal_scale(cal, opts, "px4")
    n = instance(opts, "CAL_MAG")
    dev = device_id(cal, opts)
    phys = dev.unsigned if dev is not None else UNKNOWN_DEVICE

    def path(p: dict[str, float]) -> Correct:
        def correct(raw: NDArray[np.float64], t: float) -> NDArray[np.float64]:
            x = c.driver_input(raw, cal, k) / GAUSS_UT
            return fw.apply_mag(x, p, device_id=phys) * GAUSS_UT
        return correct

    scenarios = []
    if dev is None:
        alt = {**params, f"CAL_MAG{n}_ID": fw.device_id_param(phys)}
        scenarios.append((f"CAL_MAG{n}_ID already holds this device's id", path(alt)))
    return compute_loss(cal, path(params), soft_iron_dropped(cal, k, float(opts.temperature_c)),
                        scenarios=scenarios)
