"""What an HDF5 recording file may make the reader do, checked before anything is read.

Two kinds of hostile (or merely broken) file are refused from their
metadata alone:

- a link or a dataset that leaves the file: an external link, a soft link
  that reaches one (or loops), a virtual dataset with a source in another
  file, a dataset whose raw data live in external files. calibfit hashes
  only the file it was given, so data read from elsewhere would change
  without ``batch`` resume seeing it;
- a dataset that declares far more samples than the file stores (a 285 KB
  file declaring ``raw`` as (1e9, 3) would make a whole read allocate 24 GB).
"""

from __future__ import annotations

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
