"""A recording as a source of validated chunks: whole in memory, or read from HDF5 in chunks.

Every step after reading (window statistics, detection, apply, validation)
consumes a :class:`RecordingSource`: a :class:`~calibfit.core.rules.RecordingHeader`
and, in order, the :class:`Chunk` s of its samples. A recording in memory
(:class:`MemorySource`, also every CSV file) is one chunk; a long HDF5
recording (:class:`Hdf5Source`) is read chunk by chunk, aligned with the
file's own chunking so that each stored chunk is decompressed once, and
memory stays bounded by the chunk size.

Both check the recording by the same rules in the same order
(:mod:`calibfit.core.rules`): :class:`~calibfit.core.recording.Recording`
over its arrays as one chunk, :class:`Hdf5Source` over each chunk as it is
read. A chunk is handed on only when no rule is broken so far; on a broken
rule the rest of the recording is still reduced, so the message (counts,
first bad sample) is the one a whole read gives.
"""

from __future__ import annotations

import math
import sys
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np
from numpy.typing import NDArray

from calibfit.core.errors import RecordingError
from calibfit.core.recording import Recording
from calibfit.core.rules import (
    RecordingHeader,
    RecordingSpec,
    SampleStats,
    check_metadata,
    check_recording,
)
from calibfit.io.hdf5 import GroupMeta, group_of, open_file, read_dataset, read_group_meta

if TYPE_CHECKING:  # pragma: no cover
    import h5py

__all__ = [
    "DEFAULT_CHUNK_SAMPLES",
    "Chunk",
    "Hdf5Source",
    "MemorySource",
    "RecordingSource",
    "drain",
    "with_progress",
]

#: Samples per chunk read (rounded to a multiple of the file's HDF5 chunk length).
DEFAULT_CHUNK_SAMPLES = 1 << 20
_CACHE = {"rdcc_nbytes": 4 << 20, "rdcc_nslots": 10_007}


@dataclass(frozen=True)
class Chunk:
    """Samples ``start … start + n − 1`` of a recording, checked.

    Attributes
    ----------
    start : int
        Index of the first sample in the recording.
    time : ndarray, shape (n,)
    raw : ndarray, shape (n, 3)
    temperature : ndarray, shape (n,), or None
        Also from a constant ``temperature_c``.
    pose : ndarray of int64, shape (n,), or None
    """

    start: int
    time: NDArray[np.float64]
    raw: NDArray[np.float64]
    temperature: NDArray[np.float64] | None = None
    pose: NDArray[np.int64] | None = None

    @property
    def n(self) -> int:
        """Samples in the chunk."""
        return int(self.time.shape[0])

    @property
    def stop(self) -> int:
        """Index after the last sample."""
        return self.start + self.n

    def part(self, a: int, b: int) -> Chunk:
        """Samples ``a … b − 1`` of this chunk (indices relative to it), as views."""
        def cut(x: NDArray[Any] | None) -> NDArray[Any] | None:
            return None if x is None else x[a:b]

        return Chunk(self.start + a, self.time[a:b], self.raw[a:b], cut(self.temperature),
                     cut(self.pose))

    @staticmethod
    def join(parts: Sequence[Chunk]) -> Chunk:
        """Consecutive chunks as one (the single part itself when there is one)."""
        if len(parts) == 1:
            return parts[0]

        def cat(key: str) -> NDArray[Any] | None:
            arrays = [getattr(p, key) for p in parts]
            return None if arrays[0] is None else np.concatenate(arrays)

        return Chunk(parts[0].start, cat("time"), cat("raw"), cat("temperature"), cat("pose"))


class RecordingSource(Protocol):
    """A recording's header and, in order, its checked chunks."""

    @property
    def header(self) -> RecordingHeader:
        """The checked metadata."""
        ...

    @property
    def chunked(self) -> bool:
        """True when the samples come in more than one chunk (worth a progress bar)."""
        ...

    def chunks(self, chunk_samples: int | None = None) -> Iterator[Chunk]:
        """Every sample, once, in order; raises RecordingError on a broken rule."""
        ...

    def read(self, start: int, stop: int) -> Chunk:
        """Samples ``start … stop − 1`` again (after a full pass has checked them)."""
        ...


class MemorySource:
    """A :class:`~calibfit.core.recording.Recording` in memory: one chunk.

    Parameters
    ----------
    recording : Recording
    """

    def __init__(self, recording: Recording) -> None:
        self.recording = recording
        self._header = recording.header

    @property
    def header(self) -> RecordingHeader:
        """The recording's header."""
        return self._header

    @property
    def chunked(self) -> bool:
        """Never: one chunk."""
        return False

    def chunks(self, chunk_samples: int | None = None) -> Iterator[Chunk]:
        """The whole recording (checked when it was built), ``chunk_samples`` aside."""
        yield self.read(0, self._header.n_samples)

    def read(self, start: int, stop: int) -> Chunk:
        """Views of the recording's arrays."""
        r = self.recording
        return Chunk(start, r.time[start:stop], r.raw[start:stop],
                     None if r.temperature is None else r.temperature[start:stop],
                     None if r.pose is None else r.pose[start:stop])


class _Datasets:
    """How to read one group's sample datasets by ranges, as stored."""

    def __init__(self, meta: GroupMeta) -> None:
        self.path, self.name = meta.path, meta.name
        self.keys = tuple(meta.datasets)
        # the stored name of each ('raw' is 'gyro' or 'mag' in a gyroscope's or magnetometer's view)
        self.stored = {k: d.name.rsplit("/", 1)[-1] for k, d in meta.datasets.items()}
        self.temperature_c = meta.temperature_c
        lengths = [int(d.chunks[0]) for d in meta.datasets.values() if d.chunks]
        lcm = 1 if not lengths else math.lcm(*lengths)
        #: The file's HDF5 chunk length along the samples (lcm over the datasets), or 1.
        self.file_chunk = lcm if lcm <= 1 << 22 else max(lengths)

    def fail(self, fld: str, msg: str) -> RecordingError:
        return RecordingError(msg, file=self.path, recording=self.name, field=fld)

    def arrays(self, fh: h5py.File, a: int, b: int) -> dict[str, NDArray[Any]]:
        """Every sample dataset's samples ``a … b − 1``, as stored."""
        g = fh["recordings"][self.name]
        out = {k: read_dataset(g[self.stored[k]], self.fail, self.stored[k], a, b)
               for k in self.keys}
        if "temperature" not in out and self.temperature_c is not None:
            out["temperature"] = np.asarray(self.temperature_c)
        return out

    def reduce(self, fh: h5py.File, stats: SampleStats, start: int, stop: int,
               step: int) -> None:
        """Feed samples ``start … stop − 1`` to ``stats``, ``step`` at a time (nothing else)."""
        for a in range(start, stop, step):
            stats.add(**self.arrays(fh, a, min(a + step, stop)))


class Hdf5Source:
    """One recording of a contract HDF5 file, read chunk by chunk.

    Use :meth:`open`, which checks the group's metadata first.

    Parameters
    ----------
    datasets : _Datasets
        How to read the group's samples (the file is opened for each pass).
    spec : RecordingSpec
    header : RecordingHeader
    default_chunk : int
        Samples per chunk when :meth:`chunks` is not told.
    """

    def __init__(self, datasets: _Datasets, spec: RecordingSpec, header: RecordingHeader,
                 default_chunk: int = DEFAULT_CHUNK_SAMPLES) -> None:
        self._data, self.spec, self._header = datasets, spec, header
        self.path, self.name = datasets.path, datasets.name
        self.file_chunk, self.default_chunk = datasets.file_chunk, default_chunk

    @classmethod
    def open(cls, path: Path, name: str, *, default_chunk: int | None = None,
             sensor: str = "accelerometer") -> Hdf5Source:
        """Check a recording's metadata (reading its samples only to report a problem).

        Parameters
        ----------
        path : Path
        name : str
        default_chunk : int, optional
            Samples per chunk (default :data:`DEFAULT_CHUNK_SAMPLES`).
        sensor : str
            Which triad to read as ``raw`` (:func:`calibfit.io.hdf5.read_group_meta`).

        Returns
        -------
        Hdf5Source

        Raises
        ------
        RecordingError
            The group breaks a rule: the first in the rules' order, as a whole read reports.
        """
        with open_file(path, **_CACHE) as fh:
            meta = read_group_meta(path, name, group_of(fh, path, name), sensor)
            spec = meta.spec()
            data = _Datasets(meta)
            header, error, samples_first = check_metadata(spec)
            if error is not None:
                if samples_first:  # a sample rule comes first: it may be the one broken
                    stats = SampleStats(spec)
                    data.reduce(fh, stats, 0, spec.time.shape[0],
                                max(data.file_chunk, DEFAULT_CHUNK_SAMPLES))
                    check_recording(spec, stats)
                raise error
        assert header is not None
        return cls(data, spec, header, default_chunk or DEFAULT_CHUNK_SAMPLES)

    @property
    def header(self) -> RecordingHeader:
        """The checked metadata."""
        return self._header

    @property
    def chunked(self) -> bool:
        """True: read in chunks."""
        return True

    def step(self, chunk_samples: int | None) -> int:
        """Samples per chunk: ``chunk_samples`` rounded down to a multiple of the file's chunk."""
        want = int(chunk_samples or self.default_chunk)
        if want < 1:
            raise ValueError(f"chunk_samples must be positive, got {chunk_samples}")
        return max(self.file_chunk, (want // self.file_chunk) * self.file_chunk)

    def chunks(self, chunk_samples: int | None = None) -> Iterator[Chunk]:
        """Every sample once, in order, each chunk checked before it is handed on.

        Parameters
        ----------
        chunk_samples : int, optional
            Rounded down to a multiple of the file's HDF5 chunk length (at least one).

        Yields
        ------
        Chunk

        Raises
        ------
        RecordingError
            The first rule broken, with the message of a whole read.
        """
        n, step = self._header.n_samples, self.step(chunk_samples)
        stats = SampleStats(self.spec)
        with open_file(self.path, **_CACHE) as fh:
            for a in range(0, n, step):
                b = min(a + step, n)
                arrays = self._data.arrays(fh, a, b)
                stats.add(**arrays)
                try:
                    check_recording(self.spec, stats)
                except RecordingError:
                    self._data.reduce(fh, stats, b, n, step)  # the whole recording's counts
                    check_recording(self.spec, stats)
                    raise
                yield _chunk(a, b, arrays)

    def read(self, start: int, stop: int) -> Chunk:
        """Samples ``start … stop − 1`` again (already checked by a full pass)."""
        with open_file(self.path, **_CACHE) as fh:
            return _chunk(start, stop, self._data.arrays(fh, start, stop))


def _chunk(a: int, b: int, arrays: dict[str, NDArray[Any]]) -> Chunk:
    temp = arrays.get("temperature")
    if temp is not None:
        temp = np.full(b - a, float(temp)) if temp.ndim == 0 else temp.astype(np.float64,
                                                                               copy=False)
    pose = arrays.get("pose")
    return Chunk(a, arrays["time"].astype(np.float64, copy=False),
                 arrays["raw"].astype(np.float64, copy=False), temp,
                 None if pose is None else pose.astype(np.int64, copy=False))


def drain(sources: Iterable[RecordingSource]) -> None:
    """Read every chunk of every source: their sample rules checked, nothing else done.

    Parameters
    ----------
    sources : iterable of RecordingSource
    """
    for src in sources:
        for _ in src.chunks():
            pass


def with_progress(chunks: Iterable[Chunk], source: RecordingSource, what: str,
                  enabled: bool) -> Iterator[Chunk]:
    """Pass chunks through, with a progress bar over the samples on a terminal.

    Shown only for a chunked source, when ``enabled`` and stderr is a terminal.

    Parameters
    ----------
    chunks : iterable of Chunk
    source : RecordingSource
    what : str
        The verb shown (``reading``, ``applying``).
    enabled : bool

    Yields
    ------
    Chunk
    """
    if not enabled or not source.chunked or not sys.stderr.isatty():
        yield from chunks
        return
    from tqdm import tqdm  # a progress bar only on a terminal; tqdm is slow to import

    hdr = source.header
    with tqdm(total=hdr.n_samples, desc=f"calibfit {what} {hdr.name}", unit="sample",
              unit_scale=True, file=sys.stderr, leave=False) as bar:
        for c in chunks:
            yield c
            bar.update(c.n)
