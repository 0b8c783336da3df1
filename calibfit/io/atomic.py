"""Atomic output: a file appears whole or not at all.

Every writer of calibfit writes to a temporary file in the destination's
folder, flushes and fsyncs it, then renames it over the destination. When
anything fails (including Ctrl-C), the temporary file is removed and an
existing destination is left byte for byte as it was.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path

__all__ = ["atomic_path", "atomic_write_text"]


@contextlib.contextmanager
def atomic_path(destination: str | os.PathLike[str]) -> Iterator[Path]:
    """Yield a temporary path to write; rename it to ``destination`` on success.

    Parameters
    ----------
    destination
        The final path. Its folder must exist.

    Yields
    ------
    Path
        A fresh, empty temporary file in the same folder; write it (for
        example with h5py) and close it before the block ends.
    """
    dest = Path(destination)
    if dest.exists() and not dest.is_file():
        from calibfit.core.errors import CalibfitError

        # renaming over a device, fifo or folder (as root: /dev/null) would replace it
        raise CalibfitError("output exists and is not a regular file; give a file path", file=dest)
    folder = dest.parent if str(dest.parent) else Path(".")
    fd, tmp = tempfile.mkstemp(prefix=f".{dest.name}.", suffix=".tmp", dir=folder)
    os.close(fd)
    tmp_path = Path(tmp)
    try:
        yield tmp_path
        with open(tmp_path, "rb+") as fh:
            os.fsync(fh.fileno())
        if dest.exists():
            with contextlib.suppress(OSError):
                os.chmod(tmp_path, dest.stat().st_mode & 0o7777)
        else:
            os.chmod(tmp_path, 0o666 & ~_umask())
        os.replace(tmp_path, dest)
    except BaseException:
        with contextlib.suppress(OSError):
            tmp_path.unlink()
        raise


def atomic_write_text(destination: str | os.PathLike[str], text: str) -> None:
    """Write ``text`` (UTF-8) to ``destination`` atomically.

    Parameters
    ----------
    destination
        The final path.
    text
        The whole content.
    """
    with atomic_path(destination) as tmp:
        tmp.write_text(text, encoding="utf-8")


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask
