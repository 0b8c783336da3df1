"""How a text recording is laid out: its cell separator, and messages about the layout.

The CSV reader (:mod:`calibfit.io.csv_text`, :mod:`calibfit.io.csv`) splits
lines with :func:`split_cells` at the separator :func:`delimiter_of` chose
from the file's suffix and first line: comma, tab, or runs of whitespace.
"""

from __future__ import annotations

from pathlib import Path

__all__ = ["delimiter_name", "delimiter_of", "headerless_message", "shown", "split_cells"]


def delimiter_of(path: Path, first_line: str | None = None) -> str | None:
    """The cell separator of ``path``: by suffix, else sniffed from its first table line.

    Parameters
    ----------
    path : Path
        A CSV file.
    first_line : str, optional
        The first line below the metadata (the header, or the first row of a
        header-less file). Without it, the suffix alone decides.

    Returns
    -------
    str or None
        ``'\\t'`` for ``.tsv`` files and for lines with tabs but no comma;
        ``None`` (runs of whitespace, as :meth:`str.split` with no argument)
        for lines with neither commas nor tabs but several fields; else ``','``.
    """
    if path.suffix.lower() == ".tsv":
        return "\t"
    if first_line is None or "," in first_line:
        return ","
    if "\t" in first_line:
        return "\t"
    return None if len(first_line.split()) > 1 else ","


def split_cells(text: str, delim: str | None) -> list[str]:
    """The cells of one line: split at ``delim``, or at runs of whitespace for ``None``.

    Parameters
    ----------
    text : str
        A stripped line.
    delim : str or None
        As from :func:`delimiter_of`.

    Returns
    -------
    list of str
    """
    return text.split() if delim is None else text.split(delim)


def delimiter_name(delim: str | None) -> str:
    """How ``delim`` is named in messages and ``attrs['csv_delimiter']``."""
    return {",": "comma", "\t": "tab", None: "whitespace"}.get(delim, repr(delim))


def shown(value: str, limit: int = 40) -> str:
    """``repr(value)``, cut to ``limit`` characters with its length said (for messages).

    Parameters
    ----------
    value : str
    limit : int

    Returns
    -------
    str
    """
    if len(value) <= limit:
        return repr(value)
    return f"{value[:limit]!r}… ({len(value)} characters)"


def headerless_message(no: int, delim: str | None, width: int) -> str:
    """The refusal of a file whose first table line is numbers, naming the dialects.

    Parameters
    ----------
    no : int
        The line number.
    delim : str or None
        Its cell separator.
    width : int
        Its number of cells.

    Returns
    -------
    str
    """
    hint = (" or, if it is imu_tk text (`t ax ay az …`, no header), separate the "
            "numbers by spaces or tabs" if width >= 4 else "")
    return (f"line {no}: a header row is required (e.g. time,raw_x,raw_y,raw_z), found "
            f"{width} {delimiter_name(delim)}-separated number(s): add a header{hint}. "
            "Dialects: calibfit and imucal (header row), mpu6050 ('Fs,RATE' lines, then "
            "ax,ay,az,…), imu_tk (whitespace-separated numbers, no header); see "
            "docs/recording-format.md")
