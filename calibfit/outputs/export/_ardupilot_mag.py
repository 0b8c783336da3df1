"""ArduPilot compass file: ``COMPASS_OFS*``, ``COMPASS_DIA*``, ``COMPASS_ODI*`` (milligauss).

ArduPilot corrects its backend's field ``x`` (milligauss, already rotated to
the body frame by ``rotate_field``) as (``AP_Compass_Backend::correct_field``;
:func:`calibfit.core.firmware.ardupilot.apply_mag`)

    m = D · (s · (x + COMPASS_OFS)),   D symmetric: DIA diagonal, ODI (xy, xz, yz),

``s = COMPASS_SCALE`` (applied inside ``[1/1.5, 1.5]``). calibfit's model in
driver units is ``A = C·(x − b)``, ``C = M·diag(−k/S)``, ``x`` and ``A`` in µT
(1 µT = 10 mG). The file holds ``COMPASS_OFS = −10·b`` mG, ``D = (C + Cᵀ)/2``
(the nearest symmetric matrix) and ``COMPASS_SCALE = 1``; the antisymmetric
part of ``C`` (a small rotation) and every temperature term are dropped (no
compass thermal parameters), all evaluated at ``--temperature``. The
calibration must be of the field in the frame ArduPilot corrects it in, the
body frame after ``COMPASS_ORIENTn``/``AHRS_ORIENTATION``. ``COMPASS_MOT*``
(motor interference) is not written.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from calibfit.core.calibration import Calibration
from calibfit.core.firmware import ardupilot as fw
from calibfit.outputs.export import _common as c
from calibfit.outputs.export._ardupilot_imu import instance
from calibfit.outputs.export._loss import Loss, compass_soft_iron, compute_loss, soft_iron_dropped

__all__ = ["MILLIGAUSS_PER_UT", "loss", "render"]

#: mG per µT.
MILLIGAUSS_PER_UT = 10.0
_AXES = "XYZ"



def render(cal: Calibration, opts: c.ExportOptions) -> tuple[str, list[str], tuple[str, ...]]:
    """The ``.parm`` text, notes for the user, and the dropped terms."""
    k = c.nominal_scale(cal, opts, "ardupilot")
    n = instance(opts)
    ofs, dia, odi, scale = fw.compass_names(n)
    t = float(opts.temperature_c)
    sym, b = compass_soft_iron(cal, k, t)
    notes: list[str] = []
    o = -MILLIGAUSS_PER_UT * b
    if np.any(np.abs(o) > 1500):
        notes.append(f"{ofs} beyond ±1500 mG: ArduPilot's arming check rejects offsets that "
                     "large (COMPASS_OFFS_MAX; check --nominal-scale)")
    lines = [(f"{ofs}_{a}", c.float32_text(o[j])) for j, a in enumerate(_AXES)]
    lines += [(f"{dia}_{a}", c.float32_text(sym[j, j])) for j, a in enumerate(_AXES)]
    lines += [(f"{odi}_{a}", c.float32_text(v))
              for a, v in zip(_AXES, (sym[0, 1], sym[0, 2], sym[1, 2]), strict=True)]
    lines.append((scale, "1"))
    info = [f"no compass thermal parameters: evaluated at {t:g} C"] if cal.is_thermal else []
    head = c.comment_block(
        cal, "calibfit export --format ardupilot (compass; MAVProxy/Mission Planner .parm)",
        ["equation: m = D * (x + OFS), D symmetric (DIA diagonal, ODI xy xz yz), milligauss",
         f"x = (raw - B_D)/k in uT, k = {k:.17g} {cal.raw_units} per uT; 1 uT = 10 mG",
         "calibration taken in the body frame (after COMPASS_ORIENT/AHRS_ORIENTATION)",
         *notes, *info])
    text = head + "".join(f"{name} {val}\n" for name, val in lines)
    return text, notes, soft_iron_dropped(cal, k, t)


def loss(cal: Calibration, opts: c.ExportOptions, params: dict[str, float]) -> Loss:
    """The worst difference, µT, of the parsed file through ArduPilot's path."""
    k = c.nominal_scale(cal, opts, "ardupilot")
    n = instance(opts)

    def correct(raw: NDArray[np.float64], t: float) -> NDArray[np.float64]:
        x = c.driver_input(raw, cal, k) * MILLIGAUSS_PER_UT
        return fw.apply_mag(x, params, instance=n) / MILLIGAUSS_PER_UT

    return compute_loss(cal, correct, soft_iron_dropped(cal, k, float(opts.temperature_c)))
