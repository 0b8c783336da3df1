"""Hostile strings made harmless where calibfit writes text: CSV cells, code files, terminals.

Strings that come from a user's files (``sensor_id``, ``raw_units``, a
recording name, a field of a coefficient file's ``fit``) can hold anything.
calibfit writes them into four kinds of places, and neutralises them in one
function for each (HTML has its own, :mod:`calibfit.outputs._html`):

- :func:`csv_cell`, every cell of every CSV calibfit writes (``export --format
  csv``, ``fleet.csv``): a *text* cell that starts with ``=``, ``+``, ``-``,
  ``@``, a tab or a carriage return would be a formula to a spreadsheet
  (CSV or formula injection); it gets a leading single quote, the OWASP
  convention (``=HYPERLINK(...)`` is written ``'=HYPERLINK(...)``). Numbers
  are written as numbers, never quoted, so ``-0.5`` stays ``-0.5``. Control
  characters inside a text cell are escaped as in :func:`escape_controls`.
- :func:`escape_controls`, every string written into a firmware or code
  file (PX4 ``.params``, ArduPilot ``.parm``, VectorNav commands, the C
  header): line breaks and other control and invisible format characters
  become visible escapes (``\\n``, ``\\x1b``, ``\\u202e``), so a string can
  never start a new, live line (``1\\t1\\tSYS_AUTOSTART\\t4001\\t6``) nor hide
  code behind bidirectional overrides.
- :func:`terminal_text`, text printed to a terminal: the same, except that
  line breaks and tabs of calibfit's own layout are kept (escape sequences
  such as ``\\x1b]0;...`` or ``\\x1b[2J`` are not).
"""

from __future__ import annotations

import io
from typing import Any, Final, TextIO

__all__ = [
    "FORMULA_STARTS",
    "TerminalText",
    "csv_cell",
    "csv_row",
    "escape_controls",
    "terminal_text",
]

#: First characters that make a spreadsheet read a text cell as a formula (OWASP).
FORMULA_STARTS: Final = ("=", "+", "-", "@", "\t", "\r")
_SHORT: Final = {"\n": "\\n", "\r": "\\r", "\t": "\\t"}


def _escape(ch: str) -> str:
    if ch in _SHORT:
        return _SHORT[ch]
    code = ord(ch)
    return f"\\x{code:02x}" if code < 0x100 else f"\\u{code:04x}" if code < 0x10000 \
        else f"\\U{code:08x}"


def escape_controls(text: str, keep: str = "") -> str:
    """``text`` with every non-printable character as a visible escape.

    Non-printable as :meth:`str.isprintable` says: controls (C0, DEL, C1),
    format characters (bidirectional overrides, zero-width joiners),
    surrogates, private-use and unassigned code points, and every separator
    but the plain space (line and paragraph separators, no-break spaces).

    Parameters
    ----------
    text : str
    keep : str
        Characters left as they are (for example ``"\\n\\t"``).

    Returns
    -------
    str
        ``text`` itself when it holds nothing to escape.
    """
    if text.isprintable():
        return text
    return "".join(ch if ch in keep or ch.isprintable() else _escape(ch) for ch in text)


def terminal_text(text: str) -> str:
    """``text`` safe to print: escape sequences and other controls shown, layout kept.

    Parameters
    ----------
    text : str

    Returns
    -------
    str
        Line breaks and tabs are kept; every other control character
        (ESC, BEL, backspace, carriage return, C1 controls such as CSI) and
        invisible format character becomes a visible escape.
    """
    return escape_controls(text, keep="\n\t")


def csv_cell(value: str | float | bool | None) -> str:
    """One cell of a CSV file calibfit writes.

    Parameters
    ----------
    value : str, int, float, bool or None
        None is written empty, a float as ``repr`` (exact), an int or bool as
        ``str``; a string is neutralised (see the module docstring).

    Returns
    -------
    str
    """
    if value is None:
        return ""
    if isinstance(value, bool | int):
        return str(value)
    if isinstance(value, float):
        return repr(value)
    text = str(value)
    prefix = "'" if text.startswith(FORMULA_STARTS) else ""
    return prefix + escape_controls(text)


def csv_row(values: list[str | float | bool | None]) -> list[str]:
    """:func:`csv_cell` of every value of a row."""
    return [csv_cell(v) for v in values]


class TerminalText(io.TextIOBase):
    """A text stream that passes everything written through :func:`terminal_text`.

    ``calibfit``'s command line puts one in front of ``sys.stdout`` while a
    verb runs, so that no report, table or summary line can carry a
    terminal escape sequence from a file's string to the user's terminal.

    Parameters
    ----------
    stream : TextIO
        The real stream (its other attributes are passed through).
    """

    def __init__(self, stream: TextIO) -> None:
        super().__init__()
        self._stream = stream

    def write(self, text: str) -> int:  # type: ignore[override]
        self._stream.write(terminal_text(text))
        return len(text)

    def flush(self) -> None:
        self._stream.flush()

    def isatty(self) -> bool:
        return self._stream.isatty()

    def writable(self) -> bool:
        return True

    def __getattr__(self, name: str) -> Any:
        return getattr(self._stream, name)
