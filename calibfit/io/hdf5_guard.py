"""What an HDF5 recording file may make the reader do, checked before anything is read.

Two kinds of hostile (or merely broken) file are refused from their
metadata alone:

- a link or a dataset that leaves the file: an external link, a soft link
  that reaches one (or loops), a virtual dataset with a source in another
  file, a dataset whose raw data live in external files. calibfit hashes
  only the file it was given, so data read from elsewhere would change
  without ``batch`` resume seeing it;
- a dataset that declares far more samples than the file stores (a 285 KB
  file declaring ``raw`` as (1e9, 3) would make a whole read allocate 24 GB);
- a file whose metadata send libhdf5 into an endless loop (a flipped byte in
  an attribute's heap), which ignores Ctrl-C and SIGTERM: before a file is
  first opened, its metadata (every attribute, link and dataset header under
  ``/recordings``) are read once in a forked child process that must finish
  within :data:`METADATA_TIMEOUT_S` (about 5 ms per file).
"""

from __future__ import annotations

import os
import select
import signal
import time
from collections.abc import Callable
from pathlib import Path, PurePosixPath
from typing import TYPE_CHECKING

import numpy as np

from calibfit.core.errors import RecordingError
from calibfit.io.input_files import check_input_file

if TYPE_CHECKING:  # pragma: no cover
    import h5py

__all__ = [
    "MAX_EXPANSION",
    "MAX_LINK_HOPS",
    "METADATA_TIMEOUT_S",
    "MIN_CHECKED_BYTES",
    "check_dataset",
    "member",
    "open_file",
]

#: ``fail(field, message)``: the error to raise, naming the file and the recording.
Fail = Callable[[str, str], RecordingError]

#: Datasets larger than this (bytes, as read) are checked against what the file stores.
MIN_CHECKED_BYTES = 64 << 20
#: At most this many bytes read per byte stored (deflate, HDF5's standard filter, gives ≤ 1,032).
MAX_EXPANSION = 1100
#: Seconds a file's metadata may take to read (in a child process) before it is refused.
METADATA_TIMEOUT_S = 10.0
#: Soft links followed one after the other before the chain is called a loop.
MAX_LINK_HOPS = 32


def _link_target(root: h5py.Group, path: str, fail: Fail, key: str, hops: int) -> None:
    """Walk ``path`` from the root one name at a time, refusing what leaves the file."""
    import h5py  # slow to import: only when a file is read (calibfit --help)

    if hops > MAX_LINK_HOPS:
        raise fail(key, f"is a soft link that loops (more than {MAX_LINK_HOPS} links in a row); "
                   "refused")
    here = "/"
    for part in PurePosixPath(path).parts:
        if part == "/":
            continue
        parent = root[here]
        if not isinstance(parent, h5py.Group):
            return  # a path through a dataset: h5py reports it as missing
        link = parent.get(part, getlink=True)
        if isinstance(link, h5py.ExternalLink):
            raise fail(key, f"is a link to another file ({link.filename!r}: {link.path!r}); "
                       "calibfit reads only what the file itself holds: refused")
        if isinstance(link, h5py.SoftLink):
            _link_target(root, link.path, fail, key, hops + 1)
            here = link.path
        else:
            here = f"{here.rstrip('/')}/{part}"


def member(parent: h5py.Group, key: str, fail: Fail) -> h5py.Group | h5py.Dataset:
    """``parent[key]`` once its link is known to stay inside the file (and not to loop).

    Parameters
    ----------
    parent : h5py.Group
    key : str
        A name in ``parent`` (present: the caller checked).
    fail : callable
        ``fail(field, message)`` returns the error to raise.

    Returns
    -------
    h5py.Group or h5py.Dataset

    Raises
    ------
    RecordingError
        An external link, a soft link reaching one or looping, a virtual
        dataset with a source elsewhere, or raw data in external files.
    """
    import h5py  # slow to import: only when a file is read (calibfit --help)

    link = parent.get(key, getlink=True)
    if isinstance(link, h5py.ExternalLink):
        raise fail(key, f"is a link to another file ({link.filename!r}: {link.path!r}); "
                   "calibfit reads only what the file itself holds: refused")
    if isinstance(link, h5py.SoftLink):
        _link_target(parent.file, link.path, fail, key, 1)
    try:
        obj = parent[key]
    except (KeyError, RuntimeError):  # a dangling soft link
        raise fail(key, "is a soft link to nothing (dangling)") from None
    if isinstance(obj, h5py.Dataset):
        _stays_inside(obj, fail, key)
    return obj


def _stays_inside(ds: h5py.Dataset, fail: Fail, key: str) -> None:
    if ds.external:
        raise fail(key, f"keeps its data in external files ({ds.external[0][0]!r}); calibfit "
                   "reads only what the file itself holds: refused")
    if ds.is_virtual:
        outside = [s.file_name for s in ds.virtual_sources() if s.file_name != "."]
        if outside:
            raise fail(key, f"is a virtual dataset with data in another file ({outside[0]!r}); "
                       "calibfit reads only what the file itself holds: refused")


def check_dataset(ds: h5py.Dataset, fail: Fail, key: str) -> None:
    """Refuse a dataset that declares far more samples than the file stores (nothing read).

    Unwritten chunks read as the fill value, so a few bytes can declare
    gigabytes. A dataset of more than :data:`MIN_CHECKED_BYTES` whose samples
    take more than :data:`MAX_EXPANSION` times its stored bytes is refused.

    Parameters
    ----------
    ds : h5py.Dataset
    fail : callable
    key : str
        The dataset's name, for the message.

    Raises
    ------
    RecordingError
    """
    declared = int(np.prod(ds.shape, dtype=np.float64) * ds.dtype.itemsize)
    if declared <= MIN_CHECKED_BYTES:
        return
    stored = int(ds.id.get_storage_size())
    if declared > MAX_EXPANSION * stored:
        raise fail(key, f"declares shape {list(ds.shape)} ({declared} bytes) but the file "
                   f"stores only {stored} bytes of it: unwritten or hostile data; refused "
                   "before reading")


def open_file(path: Path, **kwargs: int) -> h5py.File:
    """``h5py.File(path, 'r')``, or a RecordingError saying why the file cannot be read.

    Parameters
    ----------
    path : Path
    **kwargs
        Passed to :class:`h5py.File` (cache sizes).

    Returns
    -------
    h5py.File
    """
    import h5py  # slow to import: only when a file is read (calibfit --help)

    check_input_file(path)
    probe_metadata(path)
    try:
        return h5py.File(path, "r", **kwargs)
    except (OSError, ValueError) as exc:
        text = str(exc)
        if path.is_file() and path.stat().st_size == 0:
            msg = "is empty (0 bytes), not a readable HDF5 file"
        elif "truncated" in text:
            msg = "is truncated: not a readable HDF5 file (an interrupted copy or write?)"
        elif "signature" in text:
            msg = "is not a readable HDF5 file (no HDF5 signature; a CSV file needs a .csv suffix)"
        else:
            msg = f"is not a readable HDF5 file ({text.split('(')[0].strip() or 'OSError'})"
        raise RecordingError(msg, file=path) from None


_PROBED: set[tuple[int, int, int, int]] = set()


def _walk_metadata(path: Path) -> None:
    """Read every attribute, link and dataset header of the root and ``/recordings``."""
    import h5py  # slow to import: only when a file is read (calibfit --help)

    def visit(group: h5py.Group, depth: int) -> None:
        dict(group.attrs)
        for key in group:
            if not isinstance(group.get(key, getlink=True), h5py.HardLink):
                continue  # links are checked, not followed, by member()
            obj = group[key]
            if isinstance(obj, h5py.Group) and depth < 2:
                visit(obj, depth + 1)
            elif isinstance(obj, h5py.Dataset):
                dict(obj.attrs)
                _ = (obj.shape, obj.dtype, obj.chunks, obj.id.get_storage_size())

    with h5py.File(path, "r") as fh:
        dict(fh.attrs)
        recs = fh.get("recordings", getlink=True)
        if isinstance(recs, h5py.HardLink) and isinstance(fh["recordings"], h5py.Group):
            visit(fh["recordings"], 0)


def _wait(pid: int, timeout: float) -> bool:
    """Whether child ``pid`` ended within ``timeout`` seconds (it is reaped either way)."""
    deadline = time.monotonic() + timeout
    try:
        fd = os.pidfd_open(pid)
    except (AttributeError, OSError):
        fd = None
    try:
        while True:
            done, _status = os.waitpid(pid, os.WNOHANG)
            left = deadline - time.monotonic()
            if done or left <= 0:
                break
            if fd is not None:
                select.select([fd], [], [], left)
            else:
                time.sleep(min(left, 0.002))
    finally:
        if fd is not None:
            os.close(fd)
        if not done:
            os.kill(pid, signal.SIGKILL)
            os.waitpid(pid, 0)
    return bool(done)


def probe_metadata(path: Path, timeout: float | None = None) -> None:
    """Read a file's metadata once in a forked child; refuse the file if that does not end.

    A damaged HDF5 file can send libhdf5 into an endless loop that no signal
    interrupts; in a child it costs ``timeout`` seconds, not the command (or a
    fleet). Each file (by device, inode, size and modification time) is probed
    once per process; errors the child meets are left for the reader to report.

    Parameters
    ----------
    path : Path
    timeout : float, optional
        Seconds; default :data:`METADATA_TIMEOUT_S`.

    Raises
    ------
    RecordingError
        The metadata did not finish reading in time.
    """
    st = os.stat(path)
    key = (st.st_dev, st.st_ino, st.st_size, st.st_mtime_ns)
    if key in _PROBED or not hasattr(os, "fork"):
        return
    limit = METADATA_TIMEOUT_S if timeout is None else timeout
    pid = os.fork()
    if pid == 0:  # the child: read, and leave without running any of the parent's exit code
        try:
            _walk_metadata(path)
        finally:
            os._exit(0)
    if not _wait(pid, limit):
        raise RecordingError(f"reading its metadata did not finish within {limit:g} s "
                             "(a damaged file can send libhdf5 into an endless loop): refused",
                             file=path)
    _PROBED.add(key)

