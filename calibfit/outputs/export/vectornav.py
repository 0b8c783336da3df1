"""VectorNav VN-100 class: the command that writes register 25, Accelerometer Compensation.

Register 25 holds a 3×3 matrix ``C`` and a bias ``B`` (m/s²) that the device
applies to its own factory-calibrated acceleration ``x`` (VN-100 user manual
UM001, "Accelerometer Compensation", register ID 25, 12 floats
``C00 C01 C02 C10 … C22 B0 B1 B2``):

    a = C · (x − B).

With ``x = (V − B_D)/k`` (``k`` = 1 when the recording is the device's own
m/s² output taken with register 25 at its default, identity and zero) the
model maps over exactly at one temperature: ``C = −k·M·diag(1/S)``,
``B = B/k``, evaluated at ``--temperature`` (default 25 °C). The register has
no temperature terms (the device's factory calibration does its own thermal
compensation), so every temperature term is dropped.

The command is ``$VNWRG,25,<12 values>*XX`` with the 8-bit checksum of the
manual (XOR of every byte between ``$`` and ``*``); the device also accepts
the literal ``XX`` in place of a checksum. ``$VNWNV*57`` (Write Settings)
stores it in flash.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from calibfit.core import model
from calibfit.core.calibration import Calibration
from calibfit.outputs.export import _common as c
from calibfit.outputs.export._loss import nonzero_terms

NAME = "vectornav"
SUFFIX = ".txt"
SUMMARY = "VectorNav $VNWRG,25 command (Accelerometer Compensation C·(x − B)), no thermal terms"
OPTIONS = frozenset({"nominal_scale", "temperature_c"})
LOSSY = True
DRIVER_UNITS = True

REGISTER = 25


def checksum(body: str) -> str:
    """The 8-bit XOR checksum, two upper-case hex digits, of the text between ``$`` and ``*``."""
    cs = 0
    for b in body.encode("ascii"):
        cs ^= b
    return f"{cs:02X}"


def command(body: str) -> str:
    """``$body*CS``."""
    return f"${body}*{checksum(body)}"


def render(cal: Calibration, opts: c.ExportOptions) -> tuple[str, list[str], tuple[str, ...]]:
    """The command text, notes for the user, and the dropped terms."""
    k = c.nominal_scale(cal, opts, NAME)
    M, S, B = model.unpack(cal.values_at(opts.temperature_c))
    C = -k * model.k_from_ms(M, S)
    b = B / k
    values = [c.float32_text(v) for v in (*C.ravel(), *b)]
    notes = [
        "register 25 acts on the device's factory-calibrated output: the recording must have "
        "been made with register 25 at its default (identity, zero), which this replaces",
    ]
    info = ["send each line that starts with $ from a serial terminal; $VNWNV stores it in flash"]
    if cal.is_thermal:
        info.append(f"thermal terms dropped: C and B are evaluated at {opts.temperature_c:g} C")
    dropped = tuple(nonzero_terms(cal, range(12), range(1, 4)))
    head = c.comment_block(
        cal,
        "calibfit export --format vectornav (register 25, Accelerometer Compensation)",
        [
            "equation: a = C * (x - B), x = (raw - B_D)/k in m/s^2",
            f"nominal scale k = {k:.17g} {cal.raw_units} per m/s^2",
            *notes,
            *info,
        ],
    )
    body = f"VNWRG,{REGISTER}," + ",".join(values)
    return head + command(body) + "\n" + command("VNWNV") + "\n", notes, dropped


def parse(text: str) -> dict[str, NDArray[np.float64]]:
    """``{'C': (3, 3), 'B': (3,)}`` from the ``$VNWRG,25`` line; checks its checksum."""
    for line in text.splitlines():
        s = line.strip()
        if not s.startswith(f"$VNWRG,{REGISTER},"):
            continue
        body, _, cs = s[1:].partition("*")
        if cs != "XX" and cs.upper() != checksum(body):
            raise ValueError(f"checksum {cs} of {s!r} is wrong (expected {checksum(body)})")
        fields = body.split(",")[2:]
        if len(fields) != 12:
            raise ValueError(f"register {REGISTER} needs 12 values, got {len(fields)}")
        vals = np.array([float(v) for v in fields])
        return {"C": vals[:9].reshape(3, 3), "B": vals[9:]}
    raise ValueError(f"no $VNWRG,{REGISTER} command found")


def correct(
    params: dict[str, NDArray[np.float64]], x: NDArray[np.float64], temperature_c: float
) -> NDArray[np.float64]:
    """The device's ``C·(x − B)`` on ``x`` (N, 3), float32 register values; no temperature."""
    C = params["C"].astype(np.float32).astype(float)
    B = params["B"].astype(np.float32).astype(float)
    return (np.asarray(x, dtype=float) - B) @ C.T
