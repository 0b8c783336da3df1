"""ArduPilot: a ``.parm`` file with ``INS_ACC*OFFS``, ``INS_ACC*SCAL`` and ``INS_TCALn_*``.

ArduPilot corrects its driver's m/s² output ``x`` (``libraries/AP_InertialSensor/
AP_InertialSensor_Backend.cpp``, ``_rotate_and_correct_accel``) as

    x' = x − [p(clip(T) − 35) − p(clip(T_cal) − 35)]      (temperature, tempcal.cpp)
    a  = R_board · ((x' − INS_ACCOFFS) ⊙ INS_ACCSCAL),

with ``clip`` to ``[INS_TCALn_TMIN, INS_TCALn_TMAX]``, ``T_cal =
INS_ACCn_CALTEMP``, the fixed reference ``TEMP_REFERENCE = 35 °C`` and

    p(y) = (c1 + (c2 + c3·y)·y)·y · 1e−6,   c_p = INS_TCALn_ACCp_{X,Y,Z}

(``AP_InertialSensor_tempcal.cpp``, ``polynomial_eval``; the 1e6
``SCALE_FACTOR`` of ``Tools/scripts/tempcal_IMU.py``). ``p`` has no constant:
the constant lives in ``INS_ACCOFFS``.

The export re-expands calibfit's bias cubic (ΔT = T − 25) about 35 °C, which is
exact, sets ``INS_ACCn_CALTEMP = --temperature`` (default 25 °C, clipped to
the declared range) and ``INS_ACCOFFS = B(T_cal)/k``; the scale is evaluated
at the same temperature. Misalignment and scale tempco are dropped.
"""

from __future__ import annotations

import numpy as np
from numpy.polynomial import Polynomial
from numpy.typing import NDArray

from calibfit.core.calibration import Calibration
from calibfit.core.errors import CalibfitError
from calibfit.outputs.export import _common as c
from calibfit.outputs.export._loss import offset_scale_dropped

NAME = "ardupilot"
SUFFIX = ".parm"
SUMMARY = (
    "ArduPilot .parm: INS_ACCOFFS/INS_ACCSCAL and the INS_TCALn thermal cubic (35 °C reference)"
)
OPTIONS = frozenset({"nominal_scale", "temperature_c", "temperature_range_c", "instance"})
LOSSY = True
DRIVER_UNITS = True

TEMP_REFERENCE = 35.0
SCALE_FACTOR = 1.0e6
#: @Range of INS_TCALn_TMIN / TMAX.
_LIMITS = (-70.0, 80.0)
#: ArduPilot's defaults for INS_TCALn_TMIN / TMAX.
_DEFAULT_RANGE = (0.0, 70.0)
_AXES = "XYZ"


def _names(n: int) -> tuple[str, str, str, str]:
    acc = "" if n == 1 else str(n)
    return f"INS_ACC{acc}OFFS", f"INS_ACC{acc}SCAL", f"INS_ACC{n}_CALTEMP", f"INS_TCAL{n}"


def _instance(opts: c.ExportOptions) -> int:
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


def render(cal: Calibration, opts: c.ExportOptions) -> tuple[str, list[str], tuple[str, ...]]:
    """The ``.parm`` text, notes for the user, and the dropped terms."""
    k = c.nominal_scale(cal, opts, NAME)
    n = _instance(opts)
    offs_name, scal_name, caltemp_name, tcal = _names(n)
    notes: list[str] = []
    info: list[str] = []  # header only, no warning
    off = c.driver_offset_terms(cal, k)
    thermal = bool(np.any(off[:, 1:] != 0))
    t_cal = float(opts.temperature_c)
    lines: list[tuple[str, str]] = []
    if thermal:
        (lo, hi), range_notes = c.declared_range(cal, opts, _DEFAULT_RANGE, _LIMITS)
        notes.extend(range_notes)
        if not lo <= t_cal <= hi:
            notes.append(
                f"{caltemp_name} {t_cal:g} °C lies outside {lo:g} to {hi:g} °C; "
                f"clipped to {min(max(t_cal, lo), hi):g} °C as the firmware would"
            )
            t_cal = min(max(t_cal, lo), hi)
    scale = c.driver_scale(cal, k, t_cal)
    if np.any(scale <= 0):
        bad = _AXES[int(np.argmin(scale))]
        raise CalibfitError(
            f"the {bad} scale −k/S would be {scale.min():.4g} (not positive): the sign of "
            "--nominal-scale or of the driver axis disagrees with S",
            field=f"S_{bad}",
        )
    offset = cal.values_at(t_cal)[9:12] / k
    if np.any(np.abs(scale - 1) > 0.2):
        notes.append(f"{scal_name} outside ArduPilot's range 0.8 to 1.2 (check --nominal-scale)")
    if np.any(np.abs(offset) > 3.5):
        notes.append(f"{offs_name} outside ArduPilot's range ±3.5 m/s² (check --nominal-scale)")
    for j, a in enumerate(_AXES):
        lines.append((f"{offs_name}_{a}", c.float32_text(offset[j])))
    for j, a in enumerate(_AXES):
        lines.append((f"{scal_name}_{a}", c.float32_text(scale[j])))
    lines.append((caltemp_name, c.float32_text(t_cal)))
    lines.append((f"{tcal}_ENABLE", "1" if thermal else "0"))
    if thermal:
        e = shifted_terms(off, TEMP_REFERENCE - 25.0)
        lines.append((f"{tcal}_TMIN", c.float32_text(lo)))
        lines.append((f"{tcal}_TMAX", c.float32_text(hi)))
        for p in range(1, 4):
            for j, a in enumerate(_AXES):
                lines.append((f"{tcal}_ACC{p}_{a}", c.float32_text(e[j, p] * SCALE_FACTOR)))
        info.append(
            f"{tcal}_ENABLE needs a reboot; the gyro terms {tcal}_GYR* are left as they are"
        )
    elif cal.is_thermal:
        info.append("no bias temperature terms: temperature calibration written as disabled")
    dropped = offset_scale_dropped(cal)
    head = c.comment_block(
        cal,
        "calibfit export --format ardupilot (MAVProxy/Mission Planner .parm)",
        [
            "equation: a = (x - [p(T-35) - p(CALTEMP-35)] - OFFS) * SCAL",
            "x = (raw - B_D)/k in m/s^2",
            f"nominal scale k = {k:.17g} {cal.raw_units} per m/s^2; offsets/scales at {t_cal:g} C",
            *notes,
            *info,
        ],
    )
    return head + "".join(f"{name} {val}\n" for name, val in lines), notes, dropped


def parse(text: str) -> dict[str, float]:
    """Parameter name → value of a ``.parm`` text (``NAME VALUE`` or ``NAME,VALUE``)."""
    out: dict[str, float] = {}
    for lineno, line in enumerate(text.splitlines(), 1):
        s = line.strip()
        if not s or s.startswith("#"):
            continue
        parts = s.replace(",", " ").split()
        if len(parts) != 2:
            raise ValueError(f"line {lineno}: expected NAME VALUE, got {line!r}")
        out[parts[0]] = float(parts[1])
    return out


def correct(
    params: dict[str, float], x: NDArray[np.float64], temperature_c: float
) -> NDArray[np.float64]:
    """ArduPilot's correction of driver output ``x`` (N, 3) at ``temperature_c``."""
    caltemp = next(k for k in params if k.startswith("INS_ACC") and k.endswith("_CALTEMP"))
    n = int(caltemp[7])
    offs_name, scal_name, _, tcal = _names(n)
    f = {k: float(np.float32(v)) for k, v in params.items()}
    off = np.array([f[f"{offs_name}_{a}"] for a in _AXES])
    scale = np.array([f[f"{scal_name}_{a}"] for a in _AXES])
    v = np.asarray(x, dtype=float)
    if f.get(f"{tcal}_ENABLE", 0) == 1:
        lo, hi = f[f"{tcal}_TMIN"], f[f"{tcal}_TMAX"]
        cc = [np.array([f[f"{tcal}_ACC{p}_{a}"] for a in _AXES]) for p in (1, 2, 3)]

        def poly(y: float) -> NDArray[np.float64]:
            return (cc[0] + (cc[1] + cc[2] * y) * y) * y / SCALE_FACTOR

        t = min(max(temperature_c, lo), hi)
        tc = min(max(f[caltemp], lo), hi)
        v = v - poly(t - TEMP_REFERENCE) + poly(tc - TEMP_REFERENCE)
    return (v - off) * scale
