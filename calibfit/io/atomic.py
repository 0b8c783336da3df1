"""Atomic output: a file appears whole or not at all, and a command's files as a set.

Every writer of calibfit writes to a temporary file ``.<name>.<random>.tmp``
in the destination's folder, flushes and fsyncs it, then renames it over the
destination. When anything fails (including Ctrl-C), the temporary file is
removed and an existing destination is left byte for byte as it was.

Inside :func:`output_set` the renames wait: every file of the block is
written to its temporary first, and only when the whole block has succeeded
are they renamed, one after the other with SIGINT and SIGTERM held back
(noted, and raised again once the last file is in place), so
that a command's outputs (``fit``'s coefficient and samples files, say)
change together. A failure anywhere in the block removes every temporary.

A full disk, a read-only file system or a folder without write permission
(``ENOSPC``, ``EDQUOT``, ``EFBIG``, ``EROFS``, ``EACCES``, ``EPERM``) while
writing is an :class:`~calibfit.core.errors.OutputWriteError` (exit status
4), never a crash: HDF5 files are built in memory by :func:`atomic_hdf5` and
written by Python, because libhdf5 can crash when a write fails under it.
"""

from __future__ import annotations

import contextlib
import contextvars
import errno
import io
import itertools
import os
import signal
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

from calibfit.core.errors import CalibfitError, OutputWriteError
from calibfit.io.signals import deferred_signals, hold_signals, note_commit

if TYPE_CHECKING:  # pragma: no cover
    import h5py

__all__ = [
    "WRITE_FAULTS",
    "atomic_hdf5",
    "atomic_path",
    "atomic_write_bytes",
    "atomic_write_text",
    "file_identity",
    "make_temporary",
    "output_set",
    "write_fault",
]

#: errno values that mean "the machine cannot store this file", not bad input nor a bug.
WRITE_FAULTS = frozenset({errno.ENOSPC, errno.EDQUOT, errno.EFBIG, errno.EROFS, errno.EACCES,
                          errno.EPERM})  # fmt: skip
_ROOM_FAULTS = frozenset({errno.ENOSPC, errno.EDQUOT, errno.EFBIG})  # never raised by a read


@dataclass
class _Set:
    """The temporaries of an :func:`output_set` block, waiting for their rename."""

    allowed: frozenset[str] | None
    staged: list[tuple[Path, Path]] = field(default_factory=list)


_MEMORY_FILES = itertools.count()
_ACTIVE: contextvars.ContextVar[_Set | None] = contextvars.ContextVar("calibfit_output_set",
                                                                     default=None)


def file_identity(path: str | os.PathLike[str]) -> str:
    """The real path of ``path`` (symbolic links of it and of its folders resolved).

    Parameters
    ----------
    path
        A file that may not exist yet.

    Returns
    -------
    str
    """
    return os.path.realpath(os.path.abspath(os.fspath(path)))


def write_fault(exc: OSError, destination: str | os.PathLike[str], *,
                others: Iterable[str | os.PathLike[str]] = (),
                any_file: bool = False) -> OutputWriteError | None:
    """The :class:`OutputWriteError` that ``exc`` means while writing ``destination``, or None.

    Parameters
    ----------
    exc : OSError
        Raised while ``destination`` (or its temporary file) was being written.
    destination
        The output, named in the message.
    others : iterable of path
        Other names of the file being written (its temporary).
    any_file : bool
        ``exc`` came from an operation on the output alone (creating the
        temporary, renaming it): no need to check which file it names.

    Returns
    -------
    OutputWriteError or None
        None when ``exc`` is not a fault of the machine, or concerns another
        file (an input read in the same block).
    """
    code = exc.errno
    if code not in WRITE_FAULTS:
        return None
    if not any_file:
        names = {os.fspath(destination), *(os.fspath(p) for p in others)}
        if exc.filename is not None:
            if os.fspath(exc.filename) not in names:
                return None
        elif code not in _ROOM_FAULTS and not any(n in str(exc) for n in names):
            return None
    return OutputWriteError(
        f"cannot be written: {os.strerror(code)} ({errno.errorcode.get(code, code)}); "
        "nothing was written", file=destination,
    )


@contextlib.contextmanager
def output_set(allowed: Iterable[str | os.PathLike[str]] | None = None) -> Iterator[None]:
    """Write every file of the block first, then rename them all, or none.

    Parameters
    ----------
    allowed : iterable of path, optional
        The planned outputs (:class:`calibfit.io.outputs.OutputPlan`); writing
        any other file inside the block is a bug and raises RuntimeError.

    Yields
    ------
    None
    """
    s = _Set(None if allowed is None else frozenset(file_identity(p) for p in allowed))
    token = _ACTIVE.set(s)
    try:
        yield
    except BaseException:
        _ACTIVE.reset(token)
        _discard(s.staged)
        raise
    _ACTIVE.reset(token)
    _rename_all(s.staged)


@contextlib.contextmanager
def atomic_path(destination: str | os.PathLike[str]) -> Iterator[Path]:
    """Yield a temporary path to write; rename it to ``destination`` on success.

    Inside :func:`output_set` the rename waits for the end of the set.

    Parameters
    ----------
    destination
        The final path. Its folder must exist.

    Yields
    ------
    Path
        A fresh, empty temporary file in the same folder; write it (for
        example with h5py) and close it before the block ends.

    Raises
    ------
    CalibfitError
        The destination exists and is not a regular file.
    OutputWriteError
        The disk is full, or the folder read-only or not writable.
    """
    dest = Path(destination)
    active = _ACTIVE.get()
    if active is not None and active.allowed is not None \
            and file_identity(dest) not in active.allowed:
        raise RuntimeError(f"{dest} was not planned as an output of this command")
    if dest.exists() and not dest.is_file():
        # renaming over a device, fifo or folder (as root: /dev/null) would replace it
        raise CalibfitError("output exists and is not a regular file; give a file path", file=dest)
    folder = dest.parent if str(dest.parent) else Path(".")
    try:
        tmp_path = make_temporary(folder, dest.name)
    except OSError as exc:
        fault = write_fault(exc, dest, any_file=True)
        if fault is None:
            raise
        raise fault from None
    try:
        yield tmp_path
        with open(tmp_path, "rb+") as fh:
            os.fsync(fh.fileno())
        _set_mode(tmp_path, dest)
        if active is None:
            os.replace(tmp_path, dest)
            note_commit()
        else:
            active.staged.append((tmp_path, dest))
    except OSError as exc:
        with contextlib.suppress(OSError):
            tmp_path.unlink()
        fault = write_fault(exc, dest, others=(tmp_path,))
        if fault is None:
            raise
        raise fault from None
    except BaseException:
        with contextlib.suppress(OSError):
            tmp_path.unlink()
        raise


def make_temporary(folder: str | os.PathLike[str], name: str) -> Path:
    """Create a new, empty file ``folder/.<name>.<random>.tmp`` (mode 0600) and return it.

    What :func:`tempfile.mkstemp` does, without importing :mod:`tempfile`
    (which ``calibfit --help`` would pay for).

    Parameters
    ----------
    folder : path
    name : str
        The destination's file name.

    Returns
    -------
    Path

    Raises
    ------
    OSError
        The file cannot be created (read-only file system, no permission, …).
    """
    for _ in range(100):
        path = Path(folder) / f".{name}.{os.urandom(6).hex()}.tmp"
        try:
            os.close(os.open(path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o600))
        except FileExistsError:
            continue
        return path
    raise FileExistsError(errno.EEXIST, "no free temporary file name", os.fspath(folder))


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


def atomic_write_bytes(destination: str | os.PathLike[str], data: bytes) -> None:
    """Write ``data`` to ``destination`` atomically.

    Parameters
    ----------
    destination
        The final path.
    data
        The whole content.
    """
    with atomic_path(destination) as tmp:
        tmp.write_bytes(data)


@contextlib.contextmanager
def atomic_hdf5(destination: str | os.PathLike[str], *,
                in_memory: bool = True) -> Iterator[h5py.File]:
    """Yield a new, writable HDF5 file that replaces ``destination`` once whole.

    Parameters
    ----------
    destination
        The final path.
    in_memory : bool
        True (default): the file is built in memory (HDF5's ``core`` driver,
        the same bytes as on disk) and written by Python, so a full disk is a
        clean :class:`OutputWriteError`. False, for files too large to hold
        in memory (streamed writers): written to the temporary file through
        a guard that records the first failed write and lets libhdf5 close
        cleanly, then raises it. SIGINT and SIGTERM are then held
        (:func:`calibfit.io.signals.deferred_signals`): the writer calls
        :func:`~calibfit.io.signals.check_signals` between chunks, and a
        signal still pending at the end stops the rename.

    Yields
    ------
    h5py.File
    """
    import h5py  # reason: heavy; calibfit --help must not import it

    if in_memory:
        # a name libhdf5 needs but never opens; unique among the files open at once
        fh = h5py.File(f"calibfit-in-memory-{next(_MEMORY_FILES)}", "w", driver="core",
                       backing_store=False)
        try:
            yield fh
            fh.flush()
            image = fh.id.get_file_image()
        finally:
            fh.close()
        atomic_write_bytes(destination, image)
        return
    # libhdf5 calls back into the guard: a KeyboardInterrupt raised there would be ignored
    # (and the write left half done), so signals wait for check_signals() or the end
    with atomic_path(destination) as tmp, deferred_signals():
        with open(tmp, "r+b", buffering=0) as raw:
            guard = _GuardedFile(raw)
            with h5py.File(guard, "w") as fh:
                yield fh
            if guard.error is not None:
                raise guard.error


class _GuardedFile(io.RawIOBase):
    """A file for libhdf5 that never fails a write: the first error is kept to raise later."""

    def __init__(self, raw: io.FileIO) -> None:
        super().__init__()
        self._raw = raw
        self.error: OSError | None = None

    def readable(self) -> bool:
        return True

    def writable(self) -> bool:
        return True

    def seekable(self) -> bool:
        return True

    def seek(self, offset: int, whence: int = 0) -> int:
        return self._raw.seek(offset, whence)

    def tell(self) -> int:
        return self._raw.tell()

    def readinto(self, buffer: bytearray | memoryview) -> int:  # type: ignore[override]
        return self._raw.readinto(buffer) or 0

    def write(self, data: bytes | bytearray | memoryview) -> int:  # type: ignore[override]
        n = len(memoryview(data).cast("B"))
        if self.error is None:
            try:
                written = self._raw.write(data)
                return n if written is None else written
            except OSError as exc:
                self.error = exc
        self._raw.seek(n, os.SEEK_CUR)
        return n

    def truncate(self, size: int | None = None) -> int:
        if self.error is None:
            try:
                return self._raw.truncate(size)
            except OSError as exc:
                self.error = exc
        return self.tell() if size is None else size

    def flush(self) -> None:
        if self.error is None:
            try:
                self._raw.flush()
            except OSError as exc:
                self.error = exc


# ----------------------------------------------------------------------------- steps
def _set_mode(tmp: Path, dest: Path) -> None:
    """The destination's permissions when it exists, else the umask's."""
    if dest.exists():
        with contextlib.suppress(OSError):
            os.chmod(tmp, dest.stat().st_mode & 0o7777)
    else:
        os.chmod(tmp, 0o666 & ~_umask())


def _discard(staged: list[tuple[Path, Path]]) -> None:
    for tmp, _ in staged:
        with contextlib.suppress(OSError):
            tmp.unlink()


def _rename_all(staged: list[tuple[Path, Path]]) -> None:
    """Rename every staged temporary over its destination, SIGINT and SIGTERM held meanwhile.

    The Python handlers are swapped for one that only notes the signal (a
    signal mask would not do: another thread, OpenBLAS's say, would take the
    signal); once the last file is in place the old handlers are back and a
    noted signal is raised again, so Ctrl-C still ends the command.
    """
    pending: list[int] = []
    previous = hold_signals(pending)
    try:
        for i, (tmp, dest) in enumerate(staged):
            try:
                os.replace(tmp, dest)
                note_commit()
            except OSError as exc:
                _discard(staged[i:])
                fault = write_fault(exc, dest, any_file=True)
                if fault is None:
                    raise
                raise fault from None
    finally:
        for signum, handler in previous.items():
            signal.signal(signum, handler)
        for signum in dict.fromkeys(pending):
            signal.raise_signal(signum)


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask
