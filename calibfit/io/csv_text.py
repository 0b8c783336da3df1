"""The text layer of the CSV reader: a file read into metadata lines, a header and a table.

:func:`load_text` splits a file into ``# key: value`` metadata and the lines
below (:class:`CsvText`), :func:`table` those into cells per field, and
:func:`column` one field's cells into numbers; ``parse_*`` read metadata
values. The dialects are in :mod:`calibfit.io.csv`, which builds on this module
(never the other way round). Errors are :class:`~calibfit.core.errors.RecordingError`.
"""

from __future__ import annotations

import json
import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Final

import numpy as np
from numpy.typing import NDArray

from calibfit.core.errors import RecordingError
from calibfit.io.input_files import MAX_CSV_BYTES, check_input_file
from calibfit.io.text_layout import headerless_message, shown, split_cells

__all__ = [
    "FLOAT_KEYS",
    "IMU_TK_COLUMNS",
    "STRING_KEYS",
    "VECTOR_KEYS",
    "CsvText",
    "column",
    "is_number",
    "load_text",
    "parse_number",
    "parse_reference",
    "parse_vector",
    "positional_table",
    "stem_name",
    "table",
]

_HDF5_MAGIC = b"\x89HDF\r\n\x1a\n"
_KEY = re.compile(r"^[A-Za-z_][A-Za-z0-9_.\-]*$")
_INT = re.compile(r"^[+-]?\d+$")
_INT64 = (-(2**63), 2**63 - 1)


def _fits_int64(v: str) -> bool:
    """Whether the integer text ``v`` is an int64 (never converting more than 19 digits)."""
    digits = v.lstrip("+-").lstrip("0") or "0"
    return len(digits) <= 19 and _INT64[0] <= int(v[0] + digits if v[0] in "+-" else digits) \
        <= _INT64[1]
#: Metadata keys whose value is one number.
FLOAT_KEYS = ("sample_rate_hz", "g_local", "latitude_deg", "height_m", "temperature_c",
              "full_scale")  # fmt: skip
#: Metadata keys whose value is a number or 3 numbers.
VECTOR_KEYS = ("B_D", "scale_sign")
#: Metadata keys whose value is a non-empty string.
STRING_KEYS = ("sensor_id", "raw_units", "name", "raw_dtype", "reference", "time_unit")
_KNOWN_KEYS = {k.lower(): k for k in (*FLOAT_KEYS, *VECTOR_KEYS, *STRING_KEYS)}
#: Accepted column names (lower case) of each field.
_ALIASES: Final = {
    "time": ("time", "time_s", "t"),
    "raw_x": ("raw_x", "acc_x", "accel_x", "ax"),
    "raw_y": ("raw_y", "acc_y", "accel_y", "ay"),
    "raw_z": ("raw_z", "acc_z", "accel_z", "az"),
    "temperature": ("temperature", "temperature_c", "temp"),
    "pose": ("pose",),
    "recording": ("recording",),
    "part": ("part",),
    "samples": ("samples",),
}
#: Gyroscope columns: recognised and ignored (calibfit calibrates accelerometers).
_IGNORED: Final = ("gyr_x", "gyr_y", "gyr_z", "gyro_x", "gyro_y", "gyro_z", "gx", "gy", "gz")
#: Fields each dialect accepts.
_DIALECT_FIELDS: Final = {
    "calibfit": ("time", "raw_x", "raw_y", "raw_z", "temperature", "pose", "recording"),
    "imucal": ("part", "samples", "raw_x", "raw_y", "raw_z", "temperature"),
    "mpu6050": ("raw_x", "raw_y", "raw_z", "temperature"),
}
#: The imu_tk dialect's columns, by position (further columns are ignored).
IMU_TK_COLUMNS: Final = ("time", "raw_x", "raw_y", "raw_z")


@dataclass(frozen=True)
class CsvText:
    """A CSV file split into metadata and the lines below it.

    Attributes
    ----------
    path : Path
        The file.
    meta : dict of str to (str, int)
        Metadata key (canonical spelling) to its value and line number.
    lines : list of (int, str)
        Line number and stripped text of each non-empty line from the first
        non-metadata line on (header, rows and any dialect preamble).
    """

    path: Path
    meta: dict[str, tuple[str, int]]  # key -> (value, line number)
    lines: list[tuple[int, str]]  # (line number, text) from the first non-metadata line


def stem_name(path: Path) -> str:
    """The default recording name of ``path``: its stem, unsafe characters as ``_``.

    Parameters
    ----------
    path : Path
        A recording file.

    Returns
    -------
    str
        The stem with every character outside ``A-Za-z0-9_.-`` replaced by
        ``_``, or ``'recording'`` if that is empty.
    """
    name = re.sub(r"[^A-Za-z0-9_.\-]", "_", path.stem)
    return name or "recording"


def load_text(path: Path) -> CsvText:
    """Read ``path`` as UTF-8 text into its metadata lines and the lines below.

    Parameters
    ----------
    path : Path
        A CSV file.

    Returns
    -------
    CsvText
        The ``# key: value`` metadata and the remaining non-empty lines.

    Raises
    ------
    RecordingError
        The file is missing, a folder, unreadable, HDF5, not UTF-8 text, holds
        NUL bytes, or has a bad or repeated metadata key.
    """
    check_input_file(path, max_bytes=MAX_CSV_BYTES)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise RecordingError(f"cannot be read ({exc.strerror or exc})", file=path) from None
    if data.startswith(_HDF5_MAGIC):
        raise RecordingError("is an HDF5 file, not CSV text; give it an .h5 suffix", file=path)
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise RecordingError(
            f"is not UTF-8 text (byte {exc.start}); is it a CSV file?", file=path
        ) from None
    if "\x00" in text:
        raise RecordingError("holds NUL bytes: not a CSV text file", file=path)
    meta: dict[str, tuple[str, int]] = {}
    lines: list[tuple[int, str]] = []
    in_meta = True
    for no, line in enumerate(text.splitlines(), start=1):
        line = line.strip()
        if in_meta and (not line or line.startswith("#")):
            body = line[1:].strip()
            if ":" in body:
                key, value = (s.strip() for s in body.split(":", 1))
                if not _KEY.match(key):
                    raise RecordingError(
                        f"line {no}: metadata key {key!r} must be letters, digits, '_', '-', '.'",
                        file=path,
                    )
                canon = _KNOWN_KEYS.get(key.lower(), key)
                if canon in meta:
                    raise RecordingError(
                        f"line {no}: metadata key given twice (first on line {meta[canon][1]})",
                        file=path, field=canon,
                    )
                meta[canon] = (value, no)
            continue
        in_meta = False
        if line:
            lines.append((no, line))
    return CsvText(path, meta, lines)


def parse_vector(value: str, fail: Any, key: str) -> float | NDArray[np.float64]:
    """Parse a metadata value that is one number or 3 numbers.

    Parameters
    ----------
    value : str
        The text: a JSON list, or numbers separated by commas or spaces.
    fail : callable
        ``fail(key, message)`` returns the error to raise.
    key : str
        The metadata key.

    Returns
    -------
    float or ndarray
        A float for one number, else an array of shape (3,).
    """
    text = value.strip()
    try:
        obj = json.loads(text) if text.startswith("[") else [float(x) for x in
                                                             re.split(r"[\s,]+", text) if x]
    except (ValueError, RecursionError):  # bad JSON, nested too deep, > 4300 digits
        raise fail(key, f"must be a number or 3 numbers, got {shown(value)}") from None
    if (
        not isinstance(obj, list)
        or len(obj) not in (1, 3)
        or not all(isinstance(x, int | float) and not isinstance(x, bool) for x in obj)
    ):
        raise fail(key, f"must be a number or 3 numbers, got {shown(value)}")
    arr = np.asarray(obj, dtype=float)
    if not np.all(np.isfinite(arr)):
        raise fail(key, f"must be finite, got {shown(value)}")
    return float(arr[0]) if arr.size == 1 else arr


def parse_number(value: str, fail: Any, key: str) -> float:
    """Parse a metadata value that is one finite number.

    Parameters
    ----------
    value : str
        The text.
    fail, key
        As for :func:`parse_vector`.

    Returns
    -------
    float
    """
    try:
        f = float(value)
    except ValueError:
        raise fail(key, f"must be a number, got {shown(value)}") from None
    if not np.isfinite(f):
        raise fail(key, f"must be finite, got {shown(value)}")
    return f


def parse_reference(value: str, fail: Any) -> NDArray[np.float64]:
    """Parse the ``reference`` metadata: a JSON list of ``[x, y, z]`` rows.

    Parameters
    ----------
    value : str
        The text.
    fail : callable
        ``fail('reference', message)`` returns the error to raise.

    Returns
    -------
    ndarray
        Shape (n, 3), n ≥ 1.
    """
    try:
        obj = json.loads(value)
    except (ValueError, RecursionError):  # bad JSON, nested too deep, > 4300 digits
        obj = None
    try:
        arr = np.asarray(obj, dtype=float)
    except (TypeError, ValueError):
        arr = np.empty(0)
    if arr.ndim != 2 or arr.shape[1:] != (3,) or arr.shape[0] == 0:
        raise fail("reference", "must be a JSON list of [x, y, z] rows, e.g. [[0, 0, -1], ...]")
    return arr


def column(
    vals: Sequence[str], nos: Sequence[int], fail: Any, fld: str, integer: bool = False
) -> NDArray[Any]:
    """Parse one column; the first bad cell is reported with its line number.

    Parameters
    ----------
    vals : sequence of str
        The cells.
    nos : sequence of int
        The line number of each cell.
    fail : callable
        ``fail(field, message)`` returns the error to raise.
    fld : str
        The field name, for the error.
    integer : bool
        Parse integer labels instead of finite floats.

    Returns
    -------
    ndarray
        int64 labels or float64 values.
    """
    if integer:
        for v, no in zip(vals, nos, strict=True):
            if not _INT.match(v):
                raise fail(fld, f"line {no}: {shown(v)} is not an integer label")
            if not _fits_int64(v):
                raise fail(fld, f"line {no}: label {shown(v)} is outside the int64 range")
        return np.array([int(v) for v in vals], dtype=np.int64)
    try:
        arr = np.array(vals, dtype=np.float64)
    except ValueError:
        arr = None
    if arr is None:
        for v, no in zip(vals, nos, strict=True):
            try:
                float(v)
            except ValueError:
                what = "an empty cell" if not v else f"{shown(v)} is not a number"
                raise fail(fld, f"line {no}: {what}") from None
    bad = np.flatnonzero(~np.isfinite(arr))
    if bad.size:
        raise fail(fld, f"line {nos[bad[0]]}: {shown(vals[bad[0]])} is not a finite number")
    return arr


def table(
    t: CsvText, lines: list[tuple[int, str]], delim: str | None, dialect: str, name: str
) -> tuple[dict[str, list[str]], list[int]]:
    """Header and rows: field name -> cells, and the line numbers of the rows.

    Parameters
    ----------
    t : CsvText
        The file (its path names the errors).
    lines : list of (int, str)
        The header line and the rows below it.
    delim : str or None
        The cell separator (:func:`delimiter_of`; None: runs of whitespace).
    dialect : {'calibfit', 'imucal', 'mpu6050'}
        Which columns are accepted.
    name : str
        The recording name, for the errors.

    Returns
    -------
    cells : dict of str to list of str
        Stripped cells of each field found, in row order.
    nos : list of int
        The line number of each row.
    """

    def fail(fld: str | None, msg: str) -> RecordingError:
        return RecordingError(msg, file=t.path, recording=name, field=fld)

    if not lines:
        raise fail(None, "has no header row and no samples (empty recording)")
    hno, htext = lines[0]
    header = [h.strip().lower() for h in split_cells(htext, delim)]
    if all(is_number(h) for h in header):
        raise fail(None, headerless_message(hno, delim, len(header)))
    allowed = _DIALECT_FIELDS[dialect]
    where: dict[str, int] = {}
    for i, h in enumerate(header):
        if h in _IGNORED:
            continue
        fld = next((f for f in allowed if h in _ALIASES[f]), None)
        if fld is None:
            names = ", ".join(a for f in allowed for a in _ALIASES[f])
            sep = (" — the header is one column: cells must be separated by commas, tabs or "
                   "spaces" if len(header) == 1 else "")
            raise fail(shown(h) if h else "(empty)", f"line {hno}: unknown column in a "
                       f"{dialect} CSV (known: {names}; gyroscope columns are ignored){sep}")
        if fld in where:
            raise fail(fld, f"line {hno}: given twice (columns {where[fld] + 1} and {i + 1})")
        where[fld] = i
    rows = lines[1:]
    cells: dict[str, list[str]] = {f: [] for f in where}
    nos: list[int] = []
    width = len(header)
    for no, text in rows:
        if text.startswith("#"):
            raise fail(None, f"line {no}: '#' lines are allowed only above the header")
        parts = split_cells(text, delim)
        if len(parts) != width:
            raise fail(None, f"line {no}: has {len(parts)} fields, the header has {width}")
        for f, i in where.items():
            cells[f].append(parts[i].strip())
        nos.append(no)
    for f in ("raw_x", "raw_y", "raw_z"):
        if f not in where:
            raise fail(f, f"line {hno}: required column is missing (also accepted: "
                       f"{', '.join(_ALIASES[f])})")
    if not nos:
        raise fail(None, "has a header but no samples (empty recording)")
    return cells, nos


def positional_table(
    t: CsvText, lines: list[tuple[int, str]], name: str
) -> tuple[dict[str, list[str]], list[int]]:
    """Cells of a header-less imu_tk file: columns by position, ``t ax ay az`` first.

    Parameters
    ----------
    t : CsvText
        The file (its path names the errors).
    lines : list of (int, str)
        The rows (there is no header).
    name : str
        The recording name, for the errors.

    Returns
    -------
    cells, nos
        As for :func:`table`; fields :data:`IMU_TK_COLUMNS`.
    """
    width = len(lines[0][1].split())
    cells: dict[str, list[str]] = {f: [] for f in IMU_TK_COLUMNS}
    nos: list[int] = []
    for no, text in lines:
        if text.startswith("#"):
            raise RecordingError(f"line {no}: '#' lines are allowed only above the samples",
                                 file=t.path, recording=name)
        parts = text.split()
        if len(parts) != width:
            raise RecordingError(f"line {no}: has {len(parts)} fields, the first row has "
                                 f"{width}", file=t.path, recording=name)
        for f, cell in zip(IMU_TK_COLUMNS, parts, strict=False):
            cells[f].append(cell)
        nos.append(no)
    return cells, nos


def is_number(s: str) -> bool:
    """Whether ``s`` parses as a float.

    Parameters
    ----------
    s : str
        A cell.

    Returns
    -------
    bool
    """
    try:
        float(s)
    except ValueError:
        return False
    return True
