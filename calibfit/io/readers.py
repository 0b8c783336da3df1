"""Read recording files of any supported format, chosen by suffix: whole, or as sources.

:func:`read_recordings` returns the recordings in memory. :func:`open_sources`
hands them out one at a time as :class:`~calibfit.io.chunks.RecordingSource` s,
read whole (``streaming=False``) or, for HDF5, chunk by chunk
(``streaming=True``; :func:`should_stream` chooses by size); the verbs run
one body over either.
"""

from __future__ import annotations

import hashlib
import os
import stat
from collections.abc import Callable, Iterable, Iterator, Sequence
from pathlib import Path

from calibfit.core.errors import CalibfitError, RecordingError
from calibfit.core.options.reading import LogOptions
from calibfit.core.recording import Recording
from calibfit.io.chunks import Hdf5Source, MemorySource, RecordingSource
from calibfit.io.csv import read_csv
from calibfit.io.dataflash import DATAFLASH_MAGIC, is_dataflash_text, read_dataflash
from calibfit.io.flightlog import FlightLog, log_recording
from calibfit.io.hdf5 import group_of, iter_hdf5, open_file, recording_names
from calibfit.io.hdf5_guard import member
from calibfit.io.input_files import check_input_file
from calibfit.io.ulog import ULOG_MAGIC, read_ulog

__all__ = [
    "CSV_SUFFIXES",
    "HDF5_SUFFIXES",
    "LOG_SUFFIXES",
    "STREAM_THRESHOLD",
    "file_sha256",
    "is_flight_log",
    "is_hdf5",
    "open_sources",
    "read_flight_log",
    "read_recordings",
    "should_stream",
]

HDF5_SUFFIXES = (".h5", ".hdf5", ".hdf", ".he5")
CSV_SUFFIXES = (".csv", ".txt", ".tsv")
#: Flight-controller logs: PX4 ULog, ArduPilot DataFlash binary and text.
LOG_SUFFIXES = (".ulg", ".bin", ".log")
#: Recordings with more samples than this are read chunk by chunk unless told otherwise.
STREAM_THRESHOLD = 4_000_000

_HDF5_MAGIC = b"\x89HDF\r\n\x1a\n"


def is_hdf5(path: Path) -> bool:
    """True when ``path`` is a readable file starting with the HDF5 signature."""
    try:
        if not stat.S_ISREG(os.stat(path).st_mode):
            return False  # a FIFO or a device would block or never end
        with open(path, "rb") as fh:
            return fh.read(8) == _HDF5_MAGIC
    except OSError:
        return False


def _is_csv(path: Path) -> bool:
    return path.suffix.lower() in CSV_SUFFIXES and not is_hdf5(path)


def is_flight_log(path: str | os.PathLike[str]) -> bool:
    """True for a PX4 ULog or ArduPilot DataFlash log: by its first bytes, else its suffix.

    A file that starts with the ULog or binary DataFlash header is a log
    whatever its name; otherwise a suffix in :data:`LOG_SUFFIXES` is (and is
    refused by its reader when it is not one).
    """
    p = Path(path)
    try:
        with open(p, "rb") as fh:
            head = fh.read(len(ULOG_MAGIC))
    except OSError:
        return False
    if head.startswith(ULOG_MAGIC) or head.startswith(DATAFLASH_MAGIC):
        return True
    return p.suffix.lower() in LOG_SUFFIXES and not is_hdf5(p)


def read_flight_log(path: str | os.PathLike[str]) -> FlightLog:
    """Read a flight log, ULog or DataFlash by its first bytes (``.ulg``: ULog).

    Parameters
    ----------
    path : path

    Returns
    -------
    FlightLog

    Raises
    ------
    RecordingError
        Not a readable log of either kind.
    """
    p = Path(path)
    check_input_file(p)
    with open(p, "rb") as fh:
        head = fh.read(len(ULOG_MAGIC))
    if head.startswith(ULOG_MAGIC) or p.suffix.lower() == ".ulg":
        return read_ulog(p)
    if head.startswith(DATAFLASH_MAGIC) or is_dataflash_text(p):
        return read_dataflash(p)
    raise RecordingError("is neither a PX4 ULog nor an ArduPilot DataFlash log", file=p)


def file_sha256(path: str | os.PathLike[str]) -> str:
    """SHA-256 of a file's bytes, hex."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def should_stream(inputs: Sequence[str | os.PathLike[str]], streaming: bool | None) -> bool:
    """Whether to read HDF5 recordings chunk by chunk: as asked, or (None) by size.

    Parameters
    ----------
    inputs : sequence of path
    streaming : bool or None
        True or False forces; None streams when any recording of an HDF5
        input has more than :data:`STREAM_THRESHOLD` samples.

    Returns
    -------
    bool
    """
    if streaming is not None:
        return bool(streaming)
    for p in inputs:
        path = Path(p)
        if not is_hdf5(path):
            continue
        try:
            with open_file(path) as fh:
                for name in recording_names(fh, path):
                    g = group_of(fh, path, name)
                    t = member(g, "time", _fail_of(path)) if "time" in g else None
                    if t is not None and t.shape and t.shape[0] > STREAM_THRESHOLD:
                        return True
        except (CalibfitError, OSError, KeyError, ValueError, AttributeError, TypeError,
                RuntimeError):
            continue  # the reader reports what is wrong
    return False


def _fail_of(path: Path) -> Callable[[str, str], RecordingError]:
    def fail(fld: str, msg: str) -> RecordingError:
        return RecordingError(msg, file=path, field=fld)

    return fail


def _hdf5_sources(path: Path, streaming: bool, chunk_samples: int | None,
                  sensor: str = "accelerometer") -> Iterator[RecordingSource]:
    if not streaming:
        for rec in iter_hdf5(path, sensor):
            yield MemorySource(rec)
        return
    with open_file(path) as fh:
        names = recording_names(fh, path)
    for name in names:
        yield Hdf5Source.open(path, name, default_chunk=chunk_samples, sensor=sensor)


def open_sources(paths: str | os.PathLike[str] | Iterable[str | os.PathLike[str]], *,
                 streaming: bool = False, chunk_samples: int | None = None,
                 log: LogOptions | None = None,
                 sensor: str = "accelerometer") -> Iterator[RecordingSource]:
    """The recordings of one or more files, one at a time, in order.

    Parameters
    ----------
    paths
        One path or several, as for :func:`read_recordings`.
    streaming : bool
        HDF5 recordings chunk by chunk (:class:`~calibfit.io.chunks.Hdf5Source`)
        instead of whole; CSV files are always read whole.
    chunk_samples : int, optional
        Samples per chunk when streaming.
    log : LogOptions, optional
        How flight logs (:func:`is_flight_log`) are read: one recording each,
        the ``sensor``'s stream chosen (:func:`calibfit.io.flightlog.log_recording`).
    sensor : str
        Which triad each recording's ``raw`` holds (contract section 5):
        ``'accelerometer'`` (``raw``), ``'gyroscope'`` (``gyro``) or
        ``'magnetometer'`` (``mag``). CSV files carry the accelerometer only.

    Yields
    ------
    RecordingSource
        A file is opened when its first recording is asked for; the check
        that two files do not hold the same recording runs when the next
        file is.

    Raises
    ------
    RecordingError
        A file is unreadable or breaks the contract; two recordings of
        different files share a name and a sensor (ambiguous).
    """
    if isinstance(paths, str | os.PathLike):
        paths = [paths]
    seen: dict[tuple[str, str], str] = {}
    for p in paths:
        path = Path(p)
        check_input_file(path)
        if _is_csv(path):
            if sensor != "accelerometer":
                raise RecordingError(f"is CSV, which carries an accelerometer only: a {sensor} "
                                     "recording must be HDF5 (contract section 5)", file=path)
            sources: Iterable[RecordingSource] = [MemorySource(r) for r in read_csv(path)]
        elif is_flight_log(path):
            sources = [MemorySource(log_recording(read_flight_log(path), log, sensor))]
        else:
            sources = _hdf5_sources(path, streaming, chunk_samples, sensor)
        names = []
        for src in sources:
            names.append((src.header.sensor_id, src.header.name))
            yield src
        for key in names:
            if key in seen and seen[key] != str(path):
                raise RecordingError(
                    f"has the same name and sensor as a recording of {seen[key]}; rename one",
                    file=path, recording=key[1])
            seen[key] = str(path)


def read_recordings(paths: str | os.PathLike[str] | Iterable[str | os.PathLike[str]], *,
                    log: LogOptions | None = None,
                    sensor: str = "accelerometer") -> tuple[Recording, ...]:
    """Read all recordings of one or more files (HDF5, CSV or flight logs).

    Parameters
    ----------
    paths
        One path or several. A file that starts with the HDF5 signature is
        read as HDF5 whatever its name; otherwise a suffix in
        :data:`CSV_SUFFIXES` is read as CSV (:func:`calibfit.io.csv.read_csv`,
        dialect detected), a flight log (:func:`is_flight_log`) as one
        recording of its chosen accelerometer stream, and anything else as HDF5.
    log : LogOptions, optional
        How flight logs are read.
    sensor : str
        Which triad to read as ``raw`` (:func:`open_sources`).

    Returns
    -------
    tuple of Recording
        In the order of the files, then of the recordings in each.

    Raises
    ------
    RecordingError
        A file is unreadable or breaks the contract; two recordings of
        different files share a name and a sensor (ambiguous).
    """
    return tuple(s.recording for s in open_sources(paths, log=log, sensor=sensor)
                 if isinstance(s, MemorySource))
