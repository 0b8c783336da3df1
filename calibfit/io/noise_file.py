"""The noise file (``calibfit noise -o NOISE.json``): writing it, and reading its figures back.

Schema ``calibfit-noise/1``, documented field by field in ``docs/noise.md``.
The writer is atomic. The reader (:func:`read_noise_file`, for ``calibfit
plan`` and scripts) checks the schema and version, and returns the figures
every axis must carry as typed values; anything else in the file is the
writer's detail.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from calibfit.core.errors import CalibfitError
from calibfit.io.atomic import atomic_write_text
from calibfit.io.coefficients import jsonable

__all__ = ["FIGURES", "MODEL_TEXT", "SCHEMA", "AxisFigures", "NoiseFile", "RecordingFigures",
           "read_noise_file", "write_noise_file"]

SCHEMA = "calibfit-noise/1"
MODEL_TEXT = ("IEEE Std 952-1997 Annex C / IEEE Std 1293-2018 Allan variance "
              "3Q²/τ² + N²/τ + (2 ln2/π)B² + K²τ/3 + R²τ²/2 (two-sided PSDs), "
              "overlapping ADEV (allantools)")
#: Keys every axis carries: a number, or null when the term was not resolved.
FIGURES = ("white_raw_sqrt_s", "bias_instability_raw", "bias_instability_tau_s",
           "random_walk_raw_per_sqrt_s", "quantization_raw", "optimal_tau_s")


@dataclass(frozen=True)
class AxisFigures:
    """The headline figures of one axis (None: not resolved).

    Attributes
    ----------
    white_raw_sqrt_s : float or None
        ``N``: ``ADEV(τ) = N/√τ`` on the white part, raw·√s.
    bias_instability_raw : float or None
        ``B`` (the ADEV floor is ``0.664·B``), raw.
    bias_instability_tau_s : float or None
        τ of the fitted ADEV's minimum, s.
    random_walk_raw_per_sqrt_s : float or None
        ``K``: ``ADEV(τ) = K·√(τ/3)``, raw/√s.
    quantization_raw : float or None
        ``Q``: ``ADEV(τ) = √3·Q/τ``, raw·s.
    optimal_tau_s : float or None
        Where more averaging stops helping, s (None: still helping at the longest τ).
    sample_rate_hz : float
    units : str
    """

    white_raw_sqrt_s: float | None
    bias_instability_raw: float | None
    bias_instability_tau_s: float | None
    random_walk_raw_per_sqrt_s: float | None
    quantization_raw: float | None
    optimal_tau_s: float | None
    sample_rate_hz: float
    units: str


@dataclass(frozen=True)
class RecordingFigures:
    """One recording of a noise file: the sensor and its three axes."""

    sensor: str
    axes: dict[str, AxisFigures]


@dataclass(frozen=True)
class NoiseFile:
    """A noise file as read: its recordings by name, and the raw object."""

    path: str
    recordings: dict[str, RecordingFigures]
    document: dict[str, Any]


def write_noise_file(doc: dict[str, Any], path: str | os.PathLike[str]) -> None:
    """Write the noise object (:func:`calibfit.windows.noise_report.noise_document`), atomically."""
    atomic_write_text(path, json.dumps(jsonable(doc), indent=2, allow_nan=False) + "\n")


def _bad(path: str, field: str, msg: str) -> CalibfitError:
    return CalibfitError(f"not a calibfit noise file: {msg}", file=path, field=field)


def _figure(path: str, where: str, axis: dict[str, Any], key: str) -> float | None:
    if key not in axis:
        raise _bad(path, f"{where}.{key}", "missing")
    v = axis[key]
    if v is None:
        return None
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v) or v < 0:
        raise _bad(path, f"{where}.{key}", f"must be a number ≥ 0 or null, got {v!r}")
    return float(v)


def read_noise_file(path: str | os.PathLike[str]) -> NoiseFile:
    """Read and check a noise file.

    Raises
    ------
    CalibfitError
        Not JSON, another schema, a newer version, or a missing or ill-typed figure
        (exit status 2), naming the file and the field.
    """
    p = str(path)
    try:
        doc = json.loads(Path(p).read_text(encoding="utf-8"))
    except OSError as exc:
        raise CalibfitError(f"cannot read the noise file: {exc.strerror or exc}", file=p) from None
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise _bad(p, "", f"not JSON ({exc})") from None
    if not isinstance(doc, dict):
        raise _bad(p, "", "the top level must be an object")
    schema = doc.get("schema")
    name, _, ver = str(schema).partition("/")
    if name != "calibfit-noise" or not ver.isdigit():
        raise _bad(p, "schema", f"expected {SCHEMA!r}, got {schema!r}")
    if int(ver) > int(SCHEMA.rsplit("/", 1)[1]):
        raise CalibfitError(f"noise file schema {schema!r} is newer than this calibfit reads "
                            f"({SCHEMA!r}); upgrade calibfit", file=p, field="schema")
    recs = doc.get("recordings")
    if not isinstance(recs, dict) or not recs:
        raise _bad(p, "recordings", "must be a non-empty object")
    out: dict[str, RecordingFigures] = {}
    for rname, rec in recs.items():
        where = f"recordings.{rname}"
        if not isinstance(rec, dict) or not isinstance(rec.get("axes"), dict):
            raise _bad(p, f"{where}.axes", "missing")
        axes = {}
        for ax in ("x", "y", "z"):
            a = rec["axes"].get(ax)
            if not isinstance(a, dict):
                raise _bad(p, f"{where}.axes.{ax}", "missing")
            rate = _figure(p, f"{where}.axes.{ax}", a, "sample_rate_hz")
            if rate is None or rate <= 0:
                raise _bad(p, f"{where}.axes.{ax}.sample_rate_hz", "must be a number > 0")
            figs = {k: _figure(p, f"{where}.axes.{ax}", a, k) for k in FIGURES}
            axes[ax] = AxisFigures(**figs, sample_rate_hz=rate, units=str(a.get("units", "")))
        out[str(rname)] = RecordingFigures(str(rec.get("sensor", "accelerometer")), axes)
    return NoiseFile(p, out, doc)
