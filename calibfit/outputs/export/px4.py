"""PX4: a QGroundControl ``.params`` file with ``CAL_ACCn_*`` and ``TC_An_*``.

PX4 corrects its driver's m/s² output ``x`` (PX4 ``src/lib/sensor_calibration/
Accelerometer.hpp``, ``Correct``) as

    a = R · ((x − o_thermal(T) − o) ⊙ s),

with ``o = CAL_ACCn_{X,Y,Z}OFF`` (m/s²), ``s = CAL_ACCn_{X,Y,Z}SCALE`` and the
thermal offset of ``src/modules/temperature_compensation/
TemperatureCompensation.cpp`` (``calc_thermal_offsets_3D``)

    o_thermal = X0 + X1·d + X2·d² + X3·d³,  d = clip(T, TMIN, TMAX) − TREF,

from ``TC_An_Xp_a`` (power ``p``, axis ``a`` = 0, 1, 2 for x, y, z). ``R``
(``CAL_ACCn_ROT`` / board rotation) is left as the vehicle has it; the
calibration is taken in the frame PX4 applies offsets and scales in.

The export writes ``TREF = 25 °C`` so the bias cubic goes over unchanged:
``o = B0/k``, ``X0 = 0``, ``Xp = Bp/k``. Misalignment and scale tempco have
no PX4 parameter and are dropped; the scale is evaluated at
``--temperature`` (default 25 °C).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from calibfit.core.calibration import Calibration
from calibfit.core.errors import CalibfitError
from calibfit.outputs.export import _common as c
from calibfit.outputs.export._loss import offset_scale_dropped

NAME = "px4"
SUFFIX = ".params"
SUMMARY = "PX4 QGroundControl .params: CAL_ACCn offsets/scales and TC_An thermal offset cubic"
OPTIONS = frozenset(
    {"nominal_scale", "temperature_c", "temperature_range_c", "instance", "device_id"}
)
LOSSY = True
DRIVER_UNITS = True

_INT32, _REAL32 = 6, 9
_AXES = "XYZ"
#: PX4's defaults for TC_An_TMIN / TMAX.
_DEFAULT_RANGE = (0.0, 100.0)


def _instance(opts: c.ExportOptions) -> int:
    n = 0 if opts.instance is None else int(opts.instance)
    if not 0 <= n <= 3:
        raise CalibfitError(f"--instance must be 0 to 3 for px4 (CAL_ACC0 … CAL_ACC3), got {n}")
    return n


def render(cal: Calibration, opts: c.ExportOptions) -> tuple[str, list[str], tuple[str, ...]]:
    """The ``.params`` text, notes for the user, and the dropped terms."""
    k = c.nominal_scale(cal, opts, NAME)
    n = _instance(opts)
    notes: list[str] = []
    info: list[str] = []  # header only, no warning
    scale = c.driver_scale(cal, k, opts.temperature_c)
    if np.any(scale <= 0):
        bad = _AXES[int(np.argmin(scale))]
        raise CalibfitError(
            f"the {bad} scale −k/S would be {scale.min():.4g} (not positive): the sign of "
            "--nominal-scale or of the driver axis disagrees with S",
            field=f"S_{bad}",
        )
    off = c.driver_offset_terms(cal, k)
    thermal = bool(np.any(off[:, 1:] != 0))
    rows: list[tuple[str, str, int]] = []
    if opts.device_id is not None:
        rows.append((f"CAL_ACC{n}_ID", str(int(opts.device_id)), _INT32))
        rows.append((f"CAL_ACC{n}_PRIO", "50", _INT32))
    else:
        notes.append(
            f"CAL_ACC{n}_ID/TC_A{n}_ID not written (no --device-id): the vehicle's own "
            f"slot-{n} accelerometer takes these values; check it is this unit"
        )
    for j, a in enumerate(_AXES):
        rows.append((f"CAL_ACC{n}_{a}OFF", c.float32_text(off[j, 0]), _REAL32))
    for j, a in enumerate(_AXES):
        rows.append((f"CAL_ACC{n}_{a}SCALE", c.float32_text(scale[j]), _REAL32))
    rows.append(("TC_A_ENABLE", "1" if thermal else "0", _INT32))
    if thermal:
        (lo, hi), range_notes = c.declared_range(cal, opts, _DEFAULT_RANGE)
        notes.extend(range_notes)
        if opts.device_id is not None:
            rows.append((f"TC_A{n}_ID", str(int(opts.device_id)), _INT32))
        for p in range(4):
            for j in range(3):
                val = 0.0 if p == 0 else off[j, p]
                rows.append((f"TC_A{n}_X{p}_{j}", c.float32_text(val), _REAL32))
        rows.append((f"TC_A{n}_TREF", c.float32_text(25.0), _REAL32))
        rows.append((f"TC_A{n}_TMIN", c.float32_text(lo), _REAL32))
        rows.append((f"TC_A{n}_TMAX", c.float32_text(hi), _REAL32))
        info.append(
            "TC_A_ENABLE applies to every accelerometer of the vehicle; reboot after loading"
        )
    elif cal.is_thermal:
        info.append("no bias temperature terms: thermal compensation written as disabled")
    dropped = offset_scale_dropped(cal)
    head = c.comment_block(
        cal,
        "calibfit export --format px4 (QGroundControl parameter file)",
        [
            "equation: a = (x - TC_offset(T) - CAL_OFF) * CAL_SCALE, x = (raw - B_D)/k in m/s^2",
            f"nominal scale k = {k:.17g} {cal.raw_units} per m/s^2",
            f"scales evaluated at {opts.temperature_c:g} C",
            *notes,
            *info,
        ],
    )
    body = "".join(f"1\t1\t{name}\t{val}\t{typ}\n" for name, val, typ in rows)
    text = (
        "# Onboard parameters for Vehicle 1\n#\n"
        + head
        + "#\n# Vehicle-Id Component-Id Name Value Type\n"
        + body
    )
    return text, notes, dropped


def parse(text: str) -> dict[str, float]:
    """Parameter name → value of a QGroundControl ``.params`` text."""
    out: dict[str, float] = {}
    for lineno, line in enumerate(text.splitlines(), 1):
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        parts = line.split("\t")
        if len(parts) != 5:
            raise ValueError(f"line {lineno}: expected 5 tab-separated fields, got {len(parts)}")
        out[parts[2]] = float(parts[3])
    return out


def correct(
    params: dict[str, float], x: NDArray[np.float64], temperature_c: float
) -> NDArray[np.float64]:
    """PX4's correction of driver output ``x`` (N, 3) at ``temperature_c``, float32 parameters."""
    n = next(int(k[7]) for k in params if k.startswith("CAL_ACC") and k.endswith("XOFF"))
    f = {k: float(np.float32(v)) for k, v in params.items()}
    off = np.array([f[f"CAL_ACC{n}_{a}OFF"] for a in _AXES])
    scale = np.array([f[f"CAL_ACC{n}_{a}SCALE"] for a in _AXES])
    thermal = np.zeros(3)
    if f.get("TC_A_ENABLE", 0) == 1:
        d = min(max(temperature_c, f[f"TC_A{n}_TMIN"]), f[f"TC_A{n}_TMAX"]) - f[f"TC_A{n}_TREF"]
        x_ = [np.array([f[f"TC_A{n}_X{p}_{j}"] for j in range(3)]) for p in range(4)]
        thermal = x_[0] + x_[1] * d + x_[2] * d**2 + x_[3] * d**3
    return (np.asarray(x, dtype=float) - thermal - off) * scale
