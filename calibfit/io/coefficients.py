"""The contract's coefficient file (JSON, ``format_version`` 1).

The reader is strict: it refuses another ``format``, a newer
``format_version``, a key repeated in one JSON object, an empty ``sensor_id``
or ``raw_units``, a missing or misshapen coefficient, non-finite values, an
unknown frame, and a calibration that cannot be inverted somewhere in its
valid range (:func:`check_invertible`), with a :class:`CoefficientFileError`
that names the file and the field. The writer is atomic.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any, Final

import numpy as np
from numpy.typing import NDArray

from calibfit.core import model
from calibfit.core.calibration import FRAMES, Calibration
from calibfit.core.errors import CoefficientFileError
from calibfit.core.sensor import SENSORS
from calibfit.io.atomic import atomic_write_text
from calibfit.io.input_files import MAX_DOCUMENT_BYTES, check_input_file

__all__ = [
    "FORMAT",
    "FORMAT_VERSION",
    "calibration_from_dict",
    "calibration_to_dict",
    "check_invertible",
    "jsonable",
    "read_coefficients",
    "write_coefficients",
]

FORMAT = "calibfit.coefficients"
FORMAT_VERSION = 1
#: Largest condition number of ``M·diag(1/S)`` accepted anywhere in the valid range.
MAX_CONDITION: Final = 1e10
#: Temperatures checked across the valid range (plus the roots of each S(T)).
_GRID: Final = 201


def jsonable(obj: Any) -> Any:
    """Numpy scalars and arrays to plain JSON values, NaN and infinities to None, recursively.

    Parameters
    ----------
    obj : object

    Returns
    -------
    object
        Serialisable by :func:`json.dumps` with ``allow_nan=False``.
    """
    if isinstance(obj, Mapping):
        return {str(k): jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return jsonable(obj.tolist())
    if isinstance(obj, np.bool_ | bool):
        return bool(obj)
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, np.floating | float):
        f = float(obj)
        return f if math.isfinite(f) else None
    return obj


def calibration_to_dict(cal: Calibration) -> dict[str, Any]:
    """The contract's JSON object for ``cal``.

    Parameters
    ----------
    cal : Calibration

    Returns
    -------
    dict
        JSON-serialisable.
    """
    names = model.COEFF_NAMES
    unc: dict[str, Any] = {
        "method": cal.uncertainty_method,
        "std": {n: cal.std[i].tolist() for i, n in enumerate(names)},
    }
    if cal.covariance is not None:
        unc["covariance"] = {"names": list(model.TERM_NAMES), "matrix": cal.covariance.tolist()}
    out = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "sensor_id": cal.sensor_id,
        "sensor_type": cal.sensor_type,
        "raw_units": cal.raw_units,
        "units_out": cal.units_out,
        "model": cal.model_name,
        "frame": cal.frame,
        "B_D": cal.b_d.tolist(),
        "reference_temperature_c": cal.reference_temperature_c,
        "valid_temperature_c": (
            None if cal.valid_temperature_c is None else list(cal.valid_temperature_c)
        ),
        "coefficients": {n: cal.terms[i].tolist() for i, n in enumerate(names)},
        "uncertainty": unc,
        "fit": jsonable(cal.fit),
        "provenance": jsonable(cal.provenance),
    }
    return out


def _finite(x: float) -> bool:
    """``math.isfinite`` that also says False for integers too large for a float."""
    try:
        return math.isfinite(x)
    except OverflowError:
        return False


def _fail(file: object, field: str, msg: str) -> CoefficientFileError:
    return CoefficientFileError(msg, file=file, field=field)


def _terms(obj: Any, file: object, where_: str, allow_missing: bool = False) -> np.ndarray:
    if not isinstance(obj, Mapping):
        raise _fail(file, where_, "must be an object with the 12 coefficient names")
    unknown = sorted(set(obj) - set(model.COEFF_NAMES))
    if unknown:
        raise _fail(file, where_, f"unknown coefficient name(s) {', '.join(unknown)}")
    out = np.zeros((len(model.COEFF_NAMES), model.N_TERMS))
    for i, name in enumerate(model.COEFF_NAMES):
        if name not in obj:
            if allow_missing:
                continue
            raise _fail(file, f"{where_}.{name}", "is missing")
        val = obj[name]
        if (
            not isinstance(val, list)
            or len(val) != model.N_TERMS
            or not all(isinstance(x, int | float) and not isinstance(x, bool) for x in val)
        ):
            raise _fail(file, f"{where_}.{name}", "must be a list of 4 numbers [C0, C1, C2, C3]")
        if not all(_finite(x) for x in val):
            raise _fail(file, f"{where_}.{name}", "has a non-finite value")
        out[i] = val
    return out


def check_invertible(terms: np.ndarray, valid: tuple[float, float] | None,
                     file: object = None) -> None:
    """Refuse a calibration whose ``K = M·diag(1/S)`` is singular or nearly so where it is valid.

    ``apply`` computes ``A = K·(B_D + B − V)``: where a scale factor ``S(T)``
    crosses 0, or ``M`` loses rank, ``A`` is infinite or meaningless. The
    check covers the valid temperature range (25 °C alone when the file has
    none): every real root of each ``S(T)`` inside it, and a grid of 201
    temperatures, where ``K`` must be finite with a condition number below
    :data:`MAX_CONDITION`.

    Parameters
    ----------
    terms : ndarray, shape (12, 4)
    valid : (low, high) or None
        ``valid_temperature_c``.
    file : path-like, optional
        Named in the message.

    Raises
    ------
    CoefficientFileError
        Naming the coefficient and the temperature where it fails.
    """
    t_ref = model.REFERENCE_TEMPERATURE_C
    lo, hi = valid if valid is not None else (t_ref, t_ref)
    where = f"inside the valid range {lo:.4g} … {hi:.4g} °C" if valid is not None \
        else "the file has no valid range: checked at 25 °C"
    for j, name in enumerate(("S_X", "S_Y", "S_Z")):
        for root in _real_roots(terms[6 + j], lo - t_ref, hi - t_ref):
            raise _fail(file, f"coefficients.{name}",
                        f"{name}(T) crosses 0 at {root + t_ref:.4g} °C, {where}: the "
                        "calibration is singular there")  # fmt: skip
    temps = np.linspace(lo, hi, _GRID) if hi > lo else np.array([lo])
    with np.errstate(all="ignore"):
        M, S, _ = model.unpack(model.coefficients_at(terms, temps))
        K = model.k_from_ms(M, S)
        finite = np.all(np.isfinite(K), axis=(1, 2))
        cond = np.full(len(temps), np.inf)
        cond[finite] = np.linalg.cond(K[finite])
    if not np.all(finite):
        i = int(np.argmin(finite))
        j = int(np.argmin(np.abs(S[i])))
        name = ("S_X", "S_Y", "S_Z")[j]
        raise _fail(file, f"coefficients.{name}",
                    f"{name} = {S[i, j]:.3g} at {temps[i]:.4g} °C ({where}) is too close to 0: "
                    f"1/{name} overflows")  # fmt: skip
    bad = ~(cond < MAX_CONDITION)
    if not np.any(bad):
        return
    i = int(np.argmax(bad))  # the first (coolest) temperature where it fails
    raise _fail(file, "coefficients",
                f"M·diag(1/S) is singular or nearly so at {temps[i]:.4g} °C ({where}): "
                f"condition number {cond[i]:.3g}, above {MAX_CONDITION:.0e}")


def _real_roots(c: np.ndarray, lo: float, hi: float) -> list[float]:
    """Real roots in ``[lo, hi]`` of ``c0 + c1·x + c2·x² + c3·x³`` (none for a constant)."""
    if not np.any(c[1:] != 0):
        return []
    with np.errstate(all="ignore"):
        roots = np.roots(np.asarray(c, dtype=float)[::-1])
    return sorted(float(r.real) for r in roots
                  if abs(r.imag) <= 1e-9 * max(1.0, abs(r.real)) and lo <= r.real <= hi)


def calibration_from_dict(doc: Any, file: object = None) -> Calibration:
    """Build a :class:`Calibration` from a contract JSON object, strictly.

    Parameters
    ----------
    doc : object
        The parsed JSON.
    file : path-like, optional
        Named in error messages.

    Returns
    -------
    Calibration

    Raises
    ------
    CoefficientFileError
        Another format, a newer version, or anything malformed.
    """
    if not isinstance(doc, Mapping):
        raise CoefficientFileError("is not a JSON object", file=file)
    frame = _checked_header(doc, file)
    bd_arr = _checked_b_d(doc, file)
    valid = _checked_valid_range(doc, file)
    terms = _checked_terms(doc, frame, valid, file)
    method, std, cov = _checked_uncertainty(doc, frame, file)
    fit = doc.get("fit", {})
    prov = doc.get("provenance", {})
    if not isinstance(fit, Mapping):
        raise _fail(file, "fit", "must be an object")
    if not isinstance(prov, Mapping):
        raise _fail(file, "provenance", "must be an object")
    return Calibration(
        sensor_id=doc["sensor_id"],
        raw_units=doc["raw_units"],
        frame=frame,
        b_d=bd_arr,
        terms=terms,
        std=std,
        uncertainty_method=method,
        covariance=cov,
        valid_temperature_c=valid,
        fit=fit,
        provenance=prov,
        sensor_type=str(doc.get("sensor_type", "accelerometer")),
    )


def _checked_header(doc: Mapping[str, Any], file: object) -> str:
    """Format, version, sensor kind, ids and frame; return the frame."""
    fmt = doc.get("format")
    if fmt != FORMAT:
        raise _fail(file, "format", f"is {fmt!r}, expected {FORMAT!r}")
    ver = doc.get("format_version")
    if not isinstance(ver, int) or isinstance(ver, bool) or ver < 1:
        raise _fail(file, "format_version", f"must be a positive integer, got {ver!r}")
    if ver > FORMAT_VERSION:
        raise _fail(
            file,
            "format_version",
            f"is {ver}, newer than this calibfit reads ({FORMAT_VERSION}); upgrade calibfit",
        )
    kind = doc.get("sensor_type", "accelerometer")
    if kind not in SENSORS:
        raise _fail(file, "sensor_type", f"is {kind!r}; this calibfit reads "
                    f"{', '.join(repr(k) for k in SENSORS)}")
    for key, expected in (
        ("model", "linear-misalignment-scale-bias"),
        ("units_out", SENSORS[kind].field.units),
    ):
        if key in doc and doc[key] != expected:
            raise _fail(file, key, f"is {doc[key]!r}; this calibfit reads only {expected!r}"
                        + (f" for a {kind}" if key == "units_out" else ""))
    for key in ("sensor_id", "raw_units"):
        if not isinstance(doc.get(key), str):
            raise _fail(file, key, "must be a string")
        if not doc[key].strip():
            raise _fail(file, key, "must be a non-empty string")
    frame = doc.get("frame")
    if frame not in FRAMES:
        raise _fail(file, "frame", f"must be one of {', '.join(FRAMES)}, got {frame!r}")
    if frame == "accelerometer" and kind == "accelerometer":
        raise _fail(file, "frame", "is 'accelerometer', which only a gyroscope or a "
                    "magnetometer file may be (aligned to an accelerometer calibration)")
    ref_t = doc.get("reference_temperature_c", model.REFERENCE_TEMPERATURE_C)
    if ref_t != model.REFERENCE_TEMPERATURE_C:
        raise _fail(
            file, "reference_temperature_c", f"must be 25.0 (ΔT = T − 25 °C), got {ref_t!r}"
        )
    return str(frame)


def _checked_b_d(doc: Mapping[str, Any], file: object) -> NDArray[np.float64]:
    bd = doc.get("B_D", 0.0)
    try:
        bd_arr = np.asarray(bd, dtype=float)
    except (TypeError, ValueError, OverflowError):
        raise _fail(file, "B_D", "must be a number or a list of 3 numbers") from None
    if bd_arr.shape not in ((), (3,)) or not np.all(np.isfinite(bd_arr)):
        raise _fail(file, "B_D", "must be a finite number or a list of 3 finite numbers")
    return bd_arr


def _checked_valid_range(doc: Mapping[str, Any], file: object) -> tuple[float, float] | None:
    valid = doc.get("valid_temperature_c")
    if valid is None:
        return None
    if (
        not isinstance(valid, list)
        or len(valid) != 2
        or not all(
            isinstance(x, int | float) and not isinstance(x, bool) and _finite(x)
            for x in valid
        )
        or valid[0] > valid[1]
    ):
        raise _fail(file, "valid_temperature_c", "must be [low, high] in °C")
    return float(valid[0]), float(valid[1])


def _gauge_zero(arr: NDArray[np.float64], frame: str, file: object, where: str) -> None:
    """In frame ``sensor-x-xy`` the gauge-fixed terms must be exactly 0."""
    if frame != "sensor-x-xy":
        return
    for name in model.GAUGE_FIXED:
        if np.any(arr[model.COEFF_NAMES.index(name)] != 0):
            raise _fail(file, f"{where}.{name}", "must be exactly 0 in frame 'sensor-x-xy'")


def _checked_terms(doc: Mapping[str, Any], frame: str, valid: tuple[float, float] | None,
                   file: object) -> NDArray[np.float64]:
    terms = _terms(doc.get("coefficients"), file, "coefficients")
    if np.any(terms[6:9, 0] == 0):
        bad = [n for n, s in zip(("S_X", "S_Y", "S_Z"), terms[6:9, 0], strict=True) if s == 0]
        raise _fail(file, f"coefficients.{bad[0]}", "scale factor C0 is zero")
    _gauge_zero(terms, frame, file, "coefficients")
    check_invertible(terms, valid, file=file)
    return terms


def _checked_uncertainty(
    doc: Mapping[str, Any], frame: str, file: object
) -> tuple[str, NDArray[np.float64], NDArray[np.float64] | None]:
    """(method, std, covariance or None) of the ``uncertainty`` object."""
    unc = doc.get("uncertainty")
    if not isinstance(unc, Mapping):
        raise _fail(file, "uncertainty", "is missing or not an object")
    method = unc.get("method")
    if not isinstance(method, str):
        raise _fail(file, "uncertainty.method", "must be a string")
    std = _terms(unc.get("std"), file, "uncertainty.std")
    if np.any(std < 0):
        bad = model.COEFF_NAMES[int(np.argmax(np.any(std < 0, axis=1)))]
        raise _fail(file, f"uncertainty.std.{bad}", "has a negative standard deviation")
    _gauge_zero(std, frame, file, "uncertainty.std")
    cov_doc = unc.get("covariance")
    return method, std, None if cov_doc is None else _checked_covariance(cov_doc, file)


def _checked_covariance(cov_doc: object, file: object) -> NDArray[np.float64]:
    k = len(model.TERM_NAMES)
    if not isinstance(cov_doc, Mapping) or cov_doc.get("names") != list(model.TERM_NAMES):
        raise _fail(file, "uncertainty.covariance.names", "must list the 48 NAME.k terms")
    try:
        cov = np.asarray(cov_doc.get("matrix"), dtype=float)
    except (TypeError, ValueError, OverflowError):
        raise _fail(file, "uncertainty.covariance.matrix", "must be a 48×48 matrix") from None
    if cov.shape != (k, k) or not np.all(np.isfinite(cov)):
        raise _fail(file, "uncertainty.covariance.matrix", "must be a finite 48×48 matrix")
    scale = float(np.max(np.abs(cov), initial=0.0))
    if np.any(np.abs(cov - cov.T) > 1e-9 * scale) or np.any(np.diag(cov) < 0):
        raise _fail(
            file, "uncertainty.covariance.matrix",
            "must be symmetric with a non-negative diagonal",
        )
    return cov


def read_coefficients(path: str | os.PathLike[str]) -> Calibration:
    """Read a contract coefficient file.

    Parameters
    ----------
    path
        The JSON file.

    Returns
    -------
    Calibration

    Raises
    ------
    CoefficientFileError
        The file is missing, not JSON, or not a valid coefficient file.
    """
    p = Path(path)
    check_input_file(p, what="coefficient file", max_bytes=MAX_DOCUMENT_BYTES,
                     error=CoefficientFileError)
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise CoefficientFileError("no such file", file=p) from None
    except (OSError, UnicodeDecodeError) as exc:
        raise CoefficientFileError(f"cannot be read ({exc.__class__.__name__})", file=p) from None
    try:
        doc = json.loads(text, object_pairs_hook=_unique_keys)
    except _DuplicateKey as exc:
        raise CoefficientFileError(
            f"has the key {exc.key!r} twice in one JSON object: which one counts is ambiguous; "
            "refused", file=p, field=exc.key) from None
    except json.JSONDecodeError as exc:
        raise CoefficientFileError(
            f"is not valid JSON ({exc.msg} at line {exc.lineno}); truncated or not a "
            "coefficient file?", file=p
        ) from None
    except RecursionError:
        raise CoefficientFileError("is not a coefficient file (JSON nested too deeply)",
                                   file=p) from None
    except ValueError:  # Python refuses integers of more than 4300 digits
        raise CoefficientFileError("is not a coefficient file (a JSON number of more than 4300 "
                                   "digits)", file=p) from None
    return calibration_from_dict(doc, file=p)


class _DuplicateKey(ValueError):
    def __init__(self, key: str) -> None:
        super().__init__(key)
        self.key = key


def _unique_keys(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    """``json.loads`` object hook: a dict, refusing a key given twice (RFC 8259 allows it)."""
    out: dict[str, Any] = {}
    for key, value in pairs:
        if key in out:
            raise _DuplicateKey(key)
        out[key] = value
    return out


def write_coefficients(cal: Calibration, path: str | os.PathLike[str]) -> None:
    """Write ``cal`` as a contract coefficient file, atomically.

    Parameters
    ----------
    cal : Calibration
    path
        Destination; an existing file is replaced only once the new one is whole.
    """
    text = json.dumps(calibration_to_dict(cal), indent=2, allow_nan=False) + "\n"
    atomic_write_text(path, text)
