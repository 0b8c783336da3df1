"""VectorNav VN-100 class: the command that writes a user compensation register.

By the calibration's ``sensor_type``: register 25 (Accelerometer
Compensation, m/s²), 84 (Gyro Compensation, rad/s) or 23 (Magnetometer
Compensation, gauss); each holds a 3×3 matrix ``C`` and a bias ``B`` that the
device applies to its own factory-calibrated measurement ``x`` (VN-100 user
manual UM001, 12 floats ``C00 C01 C02 C10 … C22 B0 B1 B2``), and then
register 26 (Reference Frame Rotation, ``R``) rotates the result
(:mod:`calibfit.core.firmware.vectornav`):

    y = R · C · (x − B).

With ``x = (V − B_D)/k`` (``k`` = 1 when the recording is the device's own
output taken with the register at its default, identity and zero; 0.01 for a
magnetometer recorded in gauss) the model maps over exactly at one
temperature: ``C_fit = −k·M·diag(1/S)``, ``b_fit = B/k`` (gauss: /100),
evaluated at ``--temperature`` (default 25 °C). A recording made with
register 26 = ``R`` ≠ identity saw ``y = R·x``; the register then holds
``C = R⁻¹·C_fit·R`` and ``B = R⁻¹·b_fit`` (``--frame-rotation``), so that the
device's output after ``R`` is calibfit's. The registers have no temperature
terms (the factory calibration does its own thermal compensation), so every
temperature term is dropped.

The command is ``$VNWRG,<register>,<12 values>*XX`` with the 8-bit checksum of
the manual (XOR of every byte between ``$`` and ``*``); the device also
accepts the literal ``XX`` in place of a checksum. ``$VNWNV*57`` (Write
Settings) stores it in flash.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from calibfit.core import model
from calibfit.core.calibration import Calibration
from calibfit.core.errors import CalibfitError
from calibfit.core.firmware import vectornav as fw
from calibfit.outputs.export import _common as c
from calibfit.outputs.export._loss import Loss, compute_loss, nonzero_terms

NAME = "vectornav"
SUFFIX = ".txt"
#: The sensors this format writes parameters for (contract section 5).
SENSORS = ("accelerometer", "gyroscope", "magnetometer")
SUMMARY = ("VectorNav $VNWRG,25/84/23 command (accelerometer/gyro/magnetometer compensation "
           "C·(x − B)), no thermal terms")
OPTIONS = frozenset({"nominal_scale", "temperature_c", "frame_rotation"})
LOSSY = True
DRIVER_UNITS = True

#: The accelerometer's register (all: :data:`calibfit.core.firmware.vectornav.REGISTERS`).
REGISTER = 25
#: calibfit output unit per device unit (the magnetometer: µT per gauss).
_OUT_PER_DEVICE = {"accelerometer": 1.0, "gyroscope": 1.0, "magnetometer": 100.0}


def checksum(body: str) -> str:
    """The 8-bit XOR checksum, two upper-case hex digits, of the text between ``$`` and ``*``."""
    cs = 0
    for b in body.encode("ascii"):
        cs ^= b
    return f"{cs:02X}"


def command(body: str) -> str:
    """``$body*CS``."""
    return f"${body}*{checksum(body)}"


def frame_rotation(opts: c.ExportOptions) -> NDArray[np.float64] | None:
    """``--frame-rotation`` as a 3×3 matrix (None: identity).

    Raises
    ------
    CalibfitError
        Not 9 numbers, or not a rotation (``RᵀR = I`` to 1e-4, ``det R = +1``).
    """
    if opts.frame_rotation is None:
        return None
    v = np.asarray(opts.frame_rotation, dtype=float)
    if v.size != 9:
        raise CalibfitError(f"--frame-rotation needs 9 numbers (register 26, row-major), got "
                            f"{v.size}", field="--frame-rotation")
    R = v.reshape(3, 3)
    if np.max(np.abs(R.T @ R - np.eye(3))) > 1e-4 or np.linalg.det(R) <= 0:
        raise CalibfitError("--frame-rotation is not a rotation matrix (RᵀR ≠ I or det ≠ +1)",
                            field="--frame-rotation")
    return R


def _register(cal: Calibration) -> int:
    sensor = c.sensor_of(cal)
    if sensor not in fw.REGISTERS:
        raise CalibfitError(f"vectornav export has no register for sensor_type {sensor!r}",
                            field="sensor_type")
    return fw.REGISTERS[sensor]


def register_values(cal: Calibration, opts: c.ExportOptions
                    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """``C`` (3, 3) and ``B`` (3,) of the register, in the device's units."""
    k = c.nominal_scale(cal, opts, NAME)
    M, S, B = model.unpack(cal.values_at(opts.temperature_c))
    unit = _OUT_PER_DEVICE[c.sensor_of(cal)]
    return fw.compensation_for(-k * model.k_from_ms(M, S), B / k / unit, frame_rotation(opts))


def render(cal: Calibration, opts: c.ExportOptions) -> tuple[str, list[str], tuple[str, ...]]:
    """The command text, notes for the user, and the dropped terms."""
    reg = _register(cal)
    k = c.nominal_scale(cal, opts, NAME)
    C, b = register_values(cal, opts)
    values = [c.float32_text(v) for v in (*C.ravel(), *b)]
    unit = fw.UNITS[c.sensor_of(cal)]
    notes = [
        f"register {reg} acts on the device's factory-calibrated output: the recording must "
        f"have been made with register {reg} at its default (identity, zero), which this "
        "replaces",
    ]
    R = frame_rotation(opts)
    if R is None:
        notes.append("register 26 (reference frame rotation) is applied after this one: the "
                     "recording must have been made with register 26 at identity and it must "
                     "stay so; otherwise give --frame-rotation (its value then and now)")
    info = ["send each line that starts with $ from a serial terminal; $VNWNV stores it in flash"]
    if R is not None:
        info.append("register 26 = --frame-rotation during the recording and after: the register "
                    "holds R^-1 C R and R^-1 B")
    if cal.is_thermal:
        info.append(f"thermal terms dropped: C and B are evaluated at {opts.temperature_c:g} C")
    dropped = tuple(nonzero_terms(cal, range(12), range(1, 4)))
    head = c.comment_block(
        cal,
        f"calibfit export --format vectornav (register {reg}, {c.sensor_of(cal)} compensation)",
        [
            f"equation: y = R26 * C * (x - B), x = (raw - B_D)/k, B in {unit}",
            f"nominal scale k = {k:.17g} {cal.raw_units} per calibfit output unit",
            *notes,
            *info,
        ],
    )
    body = f"VNWRG,{reg}," + ",".join(values)
    return head + command(body) + "\n" + command("VNWNV") + "\n", notes, dropped


def parse(text: str) -> dict[str, NDArray[np.float64]]:
    """``{'C': (3, 3), 'B': (3,), 'register': ()}`` from the ``$VNWRG,23|25|84`` line.

    Checks the checksum.
    """
    for line in text.splitlines():
        s = line.strip()
        reg = next((r for r in fw.REGISTERS.values() if s.startswith(f"$VNWRG,{r},")), None)
        if reg is None:
            continue
        body, _, cs = s[1:].partition("*")
        if cs != "XX" and cs.upper() != checksum(body):
            raise ValueError(f"checksum {cs} of {s!r} is wrong (expected {checksum(body)})")
        fields = body.split(",")[2:]
        if len(fields) != 12:
            raise ValueError(f"register {reg} needs 12 values, got {len(fields)}")
        vals = np.array([float(v) for v in fields])
        return {"C": vals[:9].reshape(3, 3), "B": vals[9:], "register": np.array(reg)}
    raise ValueError("no $VNWRG,23/25/84 command found")


def correct(
    params: dict[str, NDArray[np.float64]], x: NDArray[np.float64], temperature_c: float,
    frame_rotation: NDArray[np.float64] | None = None,
) -> NDArray[np.float64]:
    """The device's ``R·C·(x − B)`` on ``x`` (N, 3), float32 register values; no temperature."""
    return fw.apply(x, params["C"], params["B"], frame_rotation)


def loss(cal: Calibration, opts: c.ExportOptions, params: dict[str, NDArray[np.float64]]
         ) -> Loss:
    """The worst difference of the parsed command through the device's path.

    The device sees ``x = R⁻¹·y`` (``y`` the recorded output) and outputs
    ``R·C·(x − B)``, in its units (gauss for the field).
    """
    k = c.nominal_scale(cal, opts, NAME)
    R = frame_rotation(opts)
    unit = _OUT_PER_DEVICE[c.sensor_of(cal)]

    def path(raw: NDArray[np.float64], t: float) -> NDArray[np.float64]:
        y = c.driver_input(raw, cal, k) / unit
        x = y if R is None else y @ np.linalg.inv(R).T
        return fw.apply(x, params["C"], params["B"], R) * unit

    return compute_loss(cal, path, tuple(nonzero_terms(cal, range(12), range(1, 4))))
