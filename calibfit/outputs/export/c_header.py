"""A self-contained C99 header for firmware: the full model, no allocation.

It defines

    void calibfit_correct(const double raw[3], double temperature_c, double accel[3]);
    void calibfit_correct_f(const float raw[3], float temperature_c, float accel[3]);
    int  calibfit_is_extrapolated(double temperature_c);

for an accelerometer; a gyroscope's header defines ``calibfit_correct_gyro(raw,
temperature_c, rate)`` (and ``_gyro_f``, ``calibfit_gyro_is_extrapolated``,
``CALIBFIT_GYRO_…``), a magnetometer's ``calibfit_correct_mag(raw,
temperature_c, field)``: every identifier distinct, so the three headers can
be included in one translation unit (contract section 5).

(``static inline``, so the header can be included in several translation units
without unused-function warnings), which evaluate the 12 cubics by Horner's
scheme at ``ΔT = T − 25 °C`` and apply ``A = M·diag(1/S)·(B_D + B − V)``.
``raw`` and ``accel`` may be the same array. Coefficients are ``static const``
tables printed with ``%.17g`` (doubles round-trip exactly) and, for the float
variant, ``%.9g`` (floats round-trip exactly). ``CALIBFIT_T_MIN_C`` and
``CALIBFIT_T_MAX_C`` give the fitted range; ``calibfit_is_extrapolated`` says
whether a temperature lies more than ``CALIBFIT_T_TOLERANCE_C`` (0.5 °C, as
``calibfit apply``) outside it. Nothing is lost.
"""

from __future__ import annotations

import json
import re
from typing import Final

import numpy as np
from numpy.typing import NDArray

from calibfit.core import model
from calibfit.core.calibration import Calibration
from calibfit.io.safe_text import escape_controls
from calibfit.outputs.export import _common as c

NAME = "c-header"
SUFFIX = ".h"
SUMMARY = "self-contained C99 header: calibfit_correct (double) and calibfit_correct_f (float)"
OPTIONS: frozenset[str] = frozenset()
LOSSY = False
DRIVER_UNITS = False

GUARD = "CALIBFIT_COEFFICIENTS_H"


def _comment_safe(text: str) -> str:
    """Text for inside the header's ``/* */`` comment: one line, ASCII, no ``*/`` nor ``/*``."""
    line = escape_controls(text).encode("ascii", "backslashreplace").decode("ascii")
    return line.replace("*/", "* /").replace("/*", "/ *")


_C_ESCAPES = {'"': '\\"', "\\": "\\\\", "?": "\\?", "\n": "\\n", "\r": "\\r", "\t": "\\t",
              "\b": "\\b", "\f": "\\f"}


def _c_char(ch: str) -> str:
    code = ord(ch)
    if ch in _C_ESCAPES:
        return _C_ESCAPES[ch]
    if 0x20 <= code < 0x7F:
        return ch
    if code < 0xA0 or 0xD800 <= code < 0xE000:  # controls: no universal character name
        return "".join(f"\\{b:03o}" for b in ch.encode("utf-8", "replace"))
    return f"\\u{code:04x}" if code < 0x10000 else f"\\U{code:08x}"


def _c_string(text: str) -> str:
    """A C99 string literal of ``text``: ASCII, every byte the compiler accepts, no trigraph."""
    return '"' + "".join(_c_char(ch) for ch in text) + '"'


def _d(x: float) -> str:
    s = f"{x:.17g}"
    return s if any(ch in s for ch in ".en") else s + ".0"


def _f(x: float) -> str:
    s = f"{float(np.float32(x)):.9g}"
    return (s if any(ch in s for ch in ".en") else s + ".0") + "f"


#: The header's functions: the model in double and single precision (no allocation).
_C_FUNCTIONS: Final = """\
/* 1 when temperature_c lies outside the fitted range (beyond the tolerance). */
static inline int calibfit_is_extrapolated(double temperature_c)
{
    return CALIBFIT_HAS_T_RANGE &&
           (temperature_c < CALIBFIT_T_MIN_C - CALIBFIT_T_TOLERANCE_C ||
            temperature_c > CALIBFIT_T_MAX_C + CALIBFIT_T_TOLERANCE_C);
}

/* raw output -> specific force in m/s^2 at temperature_c (double precision). */
static inline void calibfit_correct(const double raw[3], double temperature_c, double accel[3])
{
    const double dt = temperature_c - CALIBFIT_T_REF_C;
    double k[12];
    double u[3];
    int i;
    for (i = 0; i < 12; ++i) {
        k[i] = calibfit_terms[i][0] + dt * (calibfit_terms[i][1] +
               dt * (calibfit_terms[i][2] + dt * calibfit_terms[i][3]));
    }
    for (i = 0; i < 3; ++i) {
        u[i] = (calibfit_b_d[i] + k[9 + i] - raw[i]) / k[6 + i];
    }
    accel[0] = u[0] + k[0] * u[1] + k[1] * u[2];
    accel[1] = k[2] * u[0] + u[1] + k[3] * u[2];
    accel[2] = k[4] * u[0] + k[5] * u[1] + u[2];
}

/* the same in single precision, for small MCUs. */
static inline void calibfit_correct_f(const float raw[3], float temperature_c, float accel[3])
{
    const float dt = temperature_c - (float)CALIBFIT_T_REF_C;
    float k[12];
    float u[3];
    int i;
    for (i = 0; i < 12; ++i) {
        k[i] = calibfit_terms_f[i][0] + dt * (calibfit_terms_f[i][1] +
               dt * (calibfit_terms_f[i][2] + dt * calibfit_terms_f[i][3]));
    }
    for (i = 0; i < 3; ++i) {
        u[i] = (calibfit_b_d_f[i] + k[9 + i] - raw[i]) / k[6 + i];
    }
    accel[0] = u[0] + k[0] * u[1] + k[1] * u[2];
    accel[1] = k[2] * u[0] + u[1] + k[3] * u[2];
    accel[2] = k[4] * u[0] + k[5] * u[1] + u[2];
}

"""


def render(cal: Calibration, opts: c.ExportOptions) -> tuple[str, list[str], tuple[str, ...]]:
    """The header text (no notes, nothing dropped)."""
    valid = cal.valid_temperature_c
    lo, hi = valid if valid is not None else (model.REFERENCE_TEMPERATURE_C,) * 2
    check = int(valid is not None and cal.is_thermal)
    prov = json.dumps(dict(cal.provenance), sort_keys=True, default=str, ensure_ascii=True)
    rows_d = ",\n".join(
        "    {" + ", ".join(_d(v) for v in cal.terms[i]) + "}" + f" /* {n} */"
        for i, n in enumerate(model.COEFF_NAMES)
    )
    rows_f = ",\n".join(
        "    {" + ", ".join(_f(v) for v in cal.terms[i]) + "}" + f" /* {n} */"
        for i, n in enumerate(model.COEFF_NAMES)
    )
    header = f"""/*
 * calibfit export --format c-header: accelerometer calibration, C99.
 * sensor_id: {_comment_safe(cal.sensor_id)}
 * raw_units: {_comment_safe(cal.raw_units)}; output m/s^2; frame: {cal.frame}
 * valid_temperature_c: {"none" if valid is None else f"{lo:g} to {hi:g}"}
 * uncertainty: {_comment_safe(cal.uncertainty_method)}
 * provenance: {_comment_safe(prov)}
 *
 * Model: A = M * diag(1/S) * (B_D + B - V), V = raw output, A in m/s^2.
 * M has a unit diagonal and rows [1, M_XY, M_XZ], [M_YX, 1, M_YZ], [M_ZX, M_ZY, 1].
 * Every coefficient C = C0 + C1*dT + C2*dT^2 + C3*dT^3, dT = T - 25 C (Horner).
 * Tables are in the order M_XY M_XZ M_YX M_YZ M_ZX M_ZY S_X S_Y S_Z B_X B_Y B_Z.
 * Nothing allocated; raw and accel may be the same array.
 */
#ifndef {GUARD}
#define {GUARD}

#define CALIBFIT_SENSOR_ID {_c_string(cal.sensor_id)}
#define CALIBFIT_T_REF_C 25.0
/* fitted temperature range; CALIBFIT_HAS_T_RANGE is 0 when the file had none or no tempco */
#define CALIBFIT_HAS_T_RANGE {check}
#define CALIBFIT_T_MIN_C ({_d(lo)})
#define CALIBFIT_T_MAX_C ({_d(hi)})
#define CALIBFIT_T_TOLERANCE_C 0.5

static const double calibfit_terms[12][4] = {{
{rows_d}
}};
static const double calibfit_b_d[3] = {{{", ".join(_d(v) for v in cal.b_d)}}};

static const float calibfit_terms_f[12][4] = {{
{rows_f}
}};
static const float calibfit_b_d_f[3] = {{{", ".join(_f(v) for v in cal.b_d)}}};

{_C_FUNCTIONS}#endif /* {GUARD} */
"""
    return _for_sensor(header, cal), [], ()


#: The infix of a gyroscope's or magnetometer's identifiers (contract section 5).
_INFIX: Final = {"gyroscope": "gyro", "magnetometer": "mag"}
_WHAT: Final = {"gyroscope": ("gyroscope", "angular rate in rad/s", "rad/s", "rate"),
                "magnetometer": ("magnetometer", "magnetic field in uT", "uT", "field")}


def _for_sensor(header: str, cal: Calibration) -> str:
    """A gyroscope's or magnetometer's header: every identifier of its own, so all three
    headers can be included together (``calibfit_correct_gyro``, ``CALIBFIT_GYRO_…``)."""
    if cal.sensor_type not in _INFIX:
        return header
    k, (name, what, units, out) = _INFIX[cal.sensor_type], _WHAT[cal.sensor_type]
    text = header.replace("accelerometer calibration", f"{name} calibration")
    text = text.replace("output m/s^2", f"output {units}").replace("A in m/s^2", f"A: {what}")
    text = text.replace("specific force in m/s^2", what)
    text = text.replace("calibfit_correct_f(", f"calibfit_correct_{k}_f(")
    text = text.replace("calibfit_correct(", f"calibfit_correct_{k}(")
    text = text.replace("accel[", f"{out}[").replace("raw and accel", f"raw and {out}")
    for ident in ("calibfit_terms", "calibfit_b_d", "calibfit_is_extrapolated"):
        text = text.replace(ident, ident.replace("calibfit_", f"calibfit_{k}_"))
    return re.sub(r"\bCALIBFIT_", f"CALIBFIT_{k.upper()}_", text)


_NUM = r"[-+0-9.eE]+"


def parse(text: str) -> dict[str, NDArray[np.float64]]:
    """The double tables of a header: ``{'terms': (12, 4), 'b_d': (3,), 'range': (2,)}``."""
    m = re.search(r"calibfit_(?:gyro_|mag_)?terms\[12\]\[4\] = \{(.*?)\n\};", text, re.S)
    b = re.search(r"calibfit_(?:gyro_|mag_)?b_d\[3\] = \{(.*?)\};", text)
    lo = re.search(rf"#define CALIBFIT_(?:GYRO_|MAG_)?T_MIN_C \(({_NUM})\)", text)
    hi = re.search(rf"#define CALIBFIT_(?:GYRO_|MAG_)?T_MAX_C \(({_NUM})\)", text)
    if not (m and b and lo and hi):
        raise ValueError("not a calibfit C header")
    rows = re.findall(r"\{([^}]*)\}", m.group(1))
    terms = np.array([[float(v) for v in r.split(",")] for r in rows])
    if terms.shape != (12, 4):
        raise ValueError(f"coefficient table has shape {terms.shape}, expected (12, 4)")
    return {
        "terms": terms,
        "b_d": np.array([float(v) for v in b.group(1).split(",")]),
        "range": np.array([float(lo.group(1)), float(hi.group(1))]),
    }
