"""What an input file must be before a byte of it is read: a regular file of a sane size.

A device (``/dev/zero``, ``/dev/urandom``), a FIFO or a socket never ends or
blocks forever; a text file (CSV recording, coefficient JSON, TOML recipe)
is read whole, so its size is bounded. :func:`check_input_file` refuses them
from the file's metadata (``os.stat``, which neither opens nor blocks), with
one line naming the file.
"""

from __future__ import annotations

import os
import stat
from pathlib import Path

from calibfit.core.errors import CalibfitError, RecordingError

__all__ = ["MAX_CSV_BYTES", "MAX_DOCUMENT_BYTES", "check_input_file"]

#: A CSV recording is read whole; larger ones are refused (store long recordings as HDF5).
MAX_CSV_BYTES = 2 << 30
#: A coefficient file or a recipe is a small document; larger ones are refused.
MAX_DOCUMENT_BYTES = 64 << 20


def _kind(mode: int) -> str:
    if stat.S_ISFIFO(mode):
        return "a FIFO (named pipe)"
    if stat.S_ISSOCK(mode):
        return "a socket"
    if stat.S_ISCHR(mode) or stat.S_ISBLK(mode):
        return "a device"
    return "not a regular file"


def check_input_file(path: str | os.PathLike[str], *, what: str = "recording file",
                     max_bytes: int | None = None,
                     error: type[CalibfitError] = RecordingError) -> int:
    """Refuse an input that is missing, a folder, not a regular file, or too large.

    Parameters
    ----------
    path : path
        Followed through symbolic links (a link to ``/dev/zero`` is a device).
    what : str
        What the file should be, for the message (``recording file``).
    max_bytes : int, optional
        The largest size accepted (files read whole); None: any size.
    error : type of CalibfitError
        The error raised (:class:`~calibfit.core.errors.RecordingError` by default).

    Returns
    -------
    int
        The file's size in bytes.

    Raises
    ------
    CalibfitError
        Of type ``error``, naming the file: missing, a folder, a device, FIFO
        or socket, a symbolic-link loop, or larger than ``max_bytes``.
    """
    p = Path(path)
    try:
        st = os.stat(p)
    except FileNotFoundError:
        raise error("no such file", file=p) from None
    except OSError as exc:  # a link loop (ELOOP), a name too long, no permission
        raise error(f"cannot be read ({exc.strerror or exc.__class__.__name__})",
                    file=p) from None
    if stat.S_ISDIR(st.st_mode):
        raise error(f"is a folder, not a {what}", file=p)
    if not stat.S_ISREG(st.st_mode):
        raise error(f"is {_kind(st.st_mode)}, not a {what}: calibfit reads only regular files",
                    file=p)
    if max_bytes is not None and st.st_size > max_bytes:
        raise error(f"is {st.st_size} bytes, more than the {max_bytes >> 20} MiB a {what} may "
                    "hold (it is read whole)", file=p)
    return int(st.st_size)
