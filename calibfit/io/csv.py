"""Recordings from CSV text, in three documented dialects.

- ``calibfit``: the contract's sketch. ``# key: value`` metadata lines at the
  top, a header row, then one row per sample with columns ``time, raw_x,
  raw_y, raw_z`` and optional ``temperature``, ``pose`` and ``recording``.
- ``imucal``: the annotated sessions of the imucal package (columns ``part,
  samples, acc_x, acc_y, acc_z, gyr_*``; ``part`` names the segment).
- ``mpu6050``: logs of the tomisuarez2 MPU-6050 logger (``Fs,100`` style
  ``key,value`` lines, then ``ax, ay, az, gx, gy, gz``; no time column).
- ``imu_tk``: the whitespace-separated text of imu_tk and most published
  tumbles: no header, one sample per line, ``t ax ay az`` and optionally
  more columns (ignored).

Cells are separated by commas, tabs (``.tsv`` files, and lines with tabs but
no comma) or runs of whitespace (lines with neither). A missing
``raw_units`` is inferred from the samples with a warning
(:mod:`calibfit.io.text_units`), never silently taken as ``counts``.

The dialect is detected from the first lines unless given. The exact rules
are in ``docs/recording-format.md``; every broken rule is a
:class:`~calibfit.core.errors.RecordingError` naming the file, the recording, the
column (field) and the line.
"""

from __future__ import annotations

import os
import re
from pathlib import Path
from typing import Any, Final

import numpy as np
from numpy.typing import NDArray

from calibfit.core.errors import RecordingError
from calibfit.core.recording import NAME_PATTERN, Recording, resolve_g_local
from calibfit.io.csv_text import (
    FLOAT_KEYS,
    STRING_KEYS,
    VECTOR_KEYS,
    CsvText,
    column,
    is_number,
    load_text,
    parse_number,
    parse_reference,
    parse_vector,
    positional_table,
    stem_name,
    table,
)
from calibfit.io.text_layout import delimiter_name, delimiter_of, split_cells
from calibfit.io.text_units import TIME_UNITS, infer_raw_units, time_unit_factor

__all__ = [
    "DIALECTS",
    "FACE_REFERENCE",
    "IMUCAL_FACES",
    "IMUCAL_SAMPLE_RATE_HZ",
    "detect_dialect",
    "read_csv",
]

#: The dialects :func:`read_csv` knows (``auto`` detects one of the others).
DIALECTS: Final = ("auto", "calibfit", "imucal", "mpu6050", "imu_tk")
#: Dialects whose raw units are counts by definition (no inference).
_COUNTS_DIALECTS: Final = ("imucal", "mpu6050")
#: imucal ``part`` names of the six static faces, in the order of their pose labels 0…5.
IMUCAL_FACES: Final = ("x_p", "x_a", "y_p", "y_a", "z_p", "z_a")
#: Nominal specific force of each face in g (row p for label p): ``x_p`` is x axis up.
FACE_REFERENCE: Final = np.array(
    [[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], dtype=float
)
FACE_REFERENCE.setflags(write=False)
#: Sample rate of imucal's annotated example session (the file does not say it).
IMUCAL_SAMPLE_RATE_HZ: Final = 204.8

_MPU_KEYS: Final = {
    "fs": "sample_rate_hz",
    "logging type": "logging_type",
    "initialization time": "initialization_time_s",
    "waiting time": "waiting_time_s",
}


def detect_dialect(path: str | os.PathLike[str]) -> str:
    """The dialect :func:`read_csv` would use for ``path`` with ``dialect='auto'``.

    Parameters
    ----------
    path
        A CSV file.

    Returns
    -------
    str
        ``'calibfit'``, ``'imucal'``, ``'mpu6050'`` or ``'imu_tk'``.
    """
    t = load_text(Path(path))
    return _detect(t, _delimiter(t))


def _delimiter(t: CsvText) -> str | None:
    return delimiter_of(t.path, t.lines[0][1] if t.lines else None)


def _detect(t: CsvText, delim: str | None) -> str:
    if not t.lines:
        return "calibfit"
    first = [f.strip().lower() for f in split_cells(t.lines[0][1], delim)]
    if len(first) == 2 and first[0] == "fs":
        return "mpu6050"
    if "part" in first and "samples" in first:
        return "imucal"
    numbers = t.lines[0][1].split()  # imu_tk separates by any whitespace, tabs included
    if delim in (None, "\t") and len(numbers) >= 4 and all(map(is_number, numbers)):
        return "imu_tk"
    return "calibfit"


def read_csv(path: str | os.PathLike[str], *, dialect: str = "auto") -> tuple[Recording, ...]:
    """Read the recordings of a CSV file.

    Parameters
    ----------
    path
        The file (UTF-8 text; ``.tsv`` files are tab-separated, others by
        their first line: commas, else tabs, else runs of whitespace).
    dialect : {'auto', 'calibfit', 'imucal', 'mpu6050', 'imu_tk'}
        How to read it; ``auto`` looks at the first line after the metadata
        (see :func:`detect_dialect` and ``docs/recording-format.md``).

    Returns
    -------
    tuple of Recording
        One per value of the ``recording`` column in order of first
        appearance, or one recording (named by the ``name`` metadata, else
        the file's stem).

    Raises
    ------
    RecordingError
        The file is missing, not text, or breaks a rule; the message names
        the file, the recording, the column and the line.
    """
    p = Path(path)
    if dialect not in DIALECTS:
        raise RecordingError(f"unknown CSV dialect {dialect!r} (known: {', '.join(DIALECTS)})",
                             file=p)
    t = load_text(p)
    delim = _delimiter(t)
    found = _detect(t, delim)
    if dialect == "auto":
        dialect = found
    elif dialect != found and found != "calibfit":
        raise RecordingError(f"looks like a {found} CSV, not {dialect}", file=p)
    meta = dict(t.meta)
    lines = t.lines
    if dialect == "imu_tk":
        delim = None  # tabs, spaces or both: imu_tk reads any whitespace
    attrs: dict[str, Any] = {"csv_dialect": dialect, "csv_delimiter": delimiter_name(delim)}
    if dialect == "mpu6050":
        lines = _mpu_preamble(p, lines, delim, meta, attrs)
    default_name = meta["name"][0] if "name" in meta else stem_name(p)

    def fail_meta(key: str, msg: str) -> RecordingError:
        return RecordingError(f"line {meta[key][1]}: {msg}" if key in meta else msg,
                              file=p, field=key)

    if dialect == "imu_tk":
        if not lines:
            raise RecordingError("has no samples (empty recording)", file=p)
        cells, nos = positional_table(t, lines, default_name)
    else:
        cells, nos = table(t, lines, delim, dialect, default_name)
    values: dict[str, Any] = {}
    for key, (value, _no) in meta.items():
        if key in FLOAT_KEYS:
            values[key] = parse_number(value, fail_meta, key)
        elif key in VECTOR_KEYS:
            values[key] = parse_vector(value, fail_meta, key)
        elif key == "reference":
            if dialect == "imucal" and value.strip().lower() == "faces":
                values[key] = FACE_REFERENCE
            else:
                values[key] = parse_reference(value, fail_meta)
        elif key in STRING_KEYS:
            if not value:
                raise fail_meta(key, "is empty")
            if key == "time_unit" and value not in TIME_UNITS:
                raise fail_meta(key, f"must be one of {', '.join(TIME_UNITS)}, got {value!r}")
            values[key] = value
        else:
            attrs[key] = value
    if values.get("sample_rate_hz", 1.0) <= 0:
        raise fail_meta("sample_rate_hz", f"must be a positive number, got "
                        f"{values['sample_rate_hz']}")
    if "name" in values and "recording" in cells:
        raise fail_meta("name", "conflicts with the 'recording' column; give one of them")
    if dialect == "imucal" and "sample_rate_hz" not in values:
        values["sample_rate_hz"] = IMUCAL_SAMPLE_RATE_HZ
    if dialect == "mpu6050" and "raw_dtype" not in values:
        values["raw_dtype"] = "int16"

    if "recording" in cells:
        groups: dict[str, list[int]] = {}
        for i, (rec_name, no) in enumerate(zip(cells["recording"], nos, strict=True)):
            if not NAME_PATTERN.match(rec_name):
                raise RecordingError(f"line {no}: recording name {rec_name!r} must be letters, "
                                     "digits, '_', '-' or '.'", file=p, field="recording")
            groups.setdefault(rec_name, []).append(i)
    else:
        if not NAME_PATTERN.match(default_name):
            raise fail_meta("name", f"{default_name!r} must be letters, digits, '_', '-' or '.'")
        groups = {default_name: list(range(len(nos)))}
    with np.errstate(all="ignore"):  # huge values are judged by the checks, not warned about
        return tuple(
            _build(p, name, np.asarray(idx), cells, nos, values, attrs, dialect)
            for name, idx in groups.items()
        )


def _mpu_preamble(
    p: Path,
    lines: list[tuple[int, str]],
    delim: str,
    meta: dict[str, tuple[str, int]],
    attrs: dict[str, Any],
) -> list[tuple[int, str]]:
    """Take the ``key,value`` lines above the header: ``Fs`` into ``meta``, the rest to attrs."""
    k = 0
    while k < len(lines):
        no, text = lines[k]
        parts = [s.strip() for s in text.split(delim)]
        if len(parts) != 2 or not is_number(parts[1]) or is_number(parts[0]):
            break
        key = _MPU_KEYS.get(parts[0].lower(), re.sub(r"\W+", "_", parts[0].lower()).strip("_"))
        value = parse_number(
            parts[1], lambda f, m, no=no: RecordingError(f"line {no}: {m}", file=p, field=f), key
        )
        if key == "sample_rate_hz":
            if key in meta and is_number(meta[key][0]) and float(meta[key][0]) != value:
                raise RecordingError(f"line {no}: Fs conflicts with line {meta[key][1]}",
                                     file=p, field=key)
            meta[key] = (parts[1], no)
        else:
            attrs[key] = value
        k += 1
    return lines[k:]


def _build(
    p: Path,
    name: str,
    idx: NDArray[np.int64],
    cells: dict[str, list[str]],
    nos_all: list[int],
    values: dict[str, Any],
    attrs: dict[str, Any],
    dialect: str,
) -> Recording:
    def fail(fld: str, msg: str) -> RecordingError:
        return RecordingError(msg, file=p, recording=name, field=fld)

    nos = [nos_all[i] for i in idx]

    def col(fld: str, integer: bool = False) -> NDArray[Any]:
        return column([cells[fld][i] for i in idx], nos, fail, fld, integer)

    raw = np.column_stack([col("raw_x"), col("raw_y"), col("raw_z")])
    temperature = col("temperature") if "temperature" in cells else values.get("temperature_c")
    rate = values.get("sample_rate_hz")
    rec_attrs = dict(attrs)
    pose = col("pose", integer=True) if "pose" in cells else None
    if dialect == "imucal":
        # the file lists the segments grouped by part; `samples` gives the time order
        samples = col("samples", integer=True)
        order = np.argsort(samples, kind="stable")
        samples = samples[order]
        dup = np.flatnonzero(np.diff(samples) == 0)
        if dup.size:
            raise fail("samples", f"sample index {samples[dup[0]]} appears twice")
        raw = raw[order]
        if "temperature" in cells:
            temperature = temperature[order]
        time = samples / rate
        pose = _imucal_pose([cells["part"][i] for i in idx[order]],
                            [nos[i] for i in order], fail)
        rec_attrs["pose_names"] = list(IMUCAL_FACES)
    elif "time" in cells:
        time = col("time")
        if dialect == "imu_tk" or "time_unit" in values:
            time = time * time_unit_factor(time, values.get("time_unit"), f"{p}: {name}")
        dt = np.diff(time)
        if np.any(dt <= 0):
            i = int(np.argmax(dt <= 0))
            raise fail("time", f"line {nos[i + 1]}: time {float(time[i + 1])!r} does not "
                       f"increase (previous sample {float(time[i])!r}); time must be strictly "
                       "increasing")
        if rate is None:
            if time.size < 2:
                raise fail("sample_rate_hz", "is needed for a recording of one sample")
            rate = 1.0 / float(np.median(dt))
            rec_attrs["sample_rate_from_time"] = True
    else:
        if rate is None:
            raise fail("time", "no time column: give '# sample_rate_hz: …' so that time = "
                       "index / rate")
        time = np.arange(idx.size) / rate
    g_local = resolve_g_local(
        values.get("g_local"), values.get("latitude_deg"), values.get("height_m")
    )
    for key in ("g_local", "latitude_deg", "height_m"):
        if key in values:
            rec_attrs[key] = values[key]
    raw_units = values.get("raw_units")
    if raw_units is None:
        if dialect in _COUNTS_DIALECTS or str(values.get("raw_dtype", "")).startswith(
                ("int", "uint")):
            raw_units = "counts"  # integer samples by the dialect or by raw_dtype
        else:
            raw_units = infer_raw_units(raw, g_local, f"{p}: {name}")
            rec_attrs["raw_units_inferred"] = True
    return Recording(
        name=name,
        sensor_id=values.get("sensor_id", stem_name(p)),
        sample_rate_hz=rate,
        raw_units=raw_units,
        time=time,
        raw=raw,
        temperature=temperature,
        pose=pose,
        reference=values.get("reference"),
        b_d=values.get("B_D", 0.0),
        g_local=g_local,
        scale_sign=values.get("scale_sign", -1.0),
        source=str(p),
        full_scale=values.get("full_scale"),
        attrs=rec_attrs,
        raw_dtype=values.get("raw_dtype"),
    )


def _imucal_pose(parts: list[str], nos: list[int], fail: Any) -> NDArray[np.int64]:
    """``part`` names to labels: the six faces 0…5, ``*_rot`` segments −1."""
    out = np.empty(len(parts), dtype=np.int64)
    for i, (part, no) in enumerate(zip(parts, nos, strict=True)):
        if part in IMUCAL_FACES:
            out[i] = IMUCAL_FACES.index(part)
        elif part.endswith("_rot"):
            out[i] = -1
        else:
            raise fail("part", f"line {no}: unknown segment {part!r} (known: "
                       f"{', '.join(IMUCAL_FACES)}, *_rot)")
    return out
