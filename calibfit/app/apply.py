"""``calibfit apply``: a calibration (or one per sensor of a unit) on every recording of a file.

Split from :mod:`calibfit.app.pipeline`, which re-exports :func:`apply_file`.
Each coefficient file's ``sensor_type`` picks the dataset read (``raw``,
``gyro``, ``mag``: the recording's sensor view) and the dataset written
(``accel``, ``gyro``, ``mag``, contract section 5), streamed chunk by chunk for
long recordings.
"""

from __future__ import annotations

import os
import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from calibfit.checks.validate import check_units
from calibfit.core import model
from calibfit.core.calibration import Calibration
from calibfit.core.errors import CalibfitError, ExtrapolationWarning
from calibfit.core.options import LogOptions
from calibfit.core.recording import RecordingHeader
from calibfit.io.atomic import atomic_hdf5
from calibfit.io.chunks import RecordingSource, drain, with_progress
from calibfit.io.readers import file_sha256, open_sources, should_stream
from calibfit.io.signals import check_signals
from calibfit.io.unit_coefficients import read_unit_coefficients

if TYPE_CHECKING:  # pragma: no cover
    import h5py

__all__ = ["APPLY_CHUNK_SAMPLES", "apply_file"]

#: Samples per chunk of a streamed ``apply`` (the model makes (n, 3, 3) temporaries).
APPLY_CHUNK_SAMPLES = 1 << 18


def apply_file(
    coeffs: str | os.PathLike[str],
    input_path: str | os.PathLike[str],
    output: str | os.PathLike[str],
    *,
    streaming: bool | None = None,
    chunk_samples: int | None = None,
    also: Sequence[str | os.PathLike[str]] = (),
    log: LogOptions | None = None,
) -> None:
    """Write each recording of ``input_path`` calibrated: ``accel``, ``gyro`` or ``mag``.

    Parameters
    ----------
    coeffs
        Contract coefficient file; its ``sensor_type`` says which dataset is
        read (``raw``, ``gyro``, ``mag``) and written (``accel`` in m/s²,
        ``gyro`` in rad/s, ``mag`` in µT).
    input_path
        Recording file (HDF5, CSV or a flight log).
    output
        HDF5 file with ``/recordings/<name>/accel`` (or ``gyro``, ``mag``)
        [N, 3] float64, plus ``time`` and (when present) ``temperature``,
        ``pose`` and ``reference`` (``rate_reference``); written atomically.
    streaming : bool or None
        Read, correct and write chunk by chunk; None: when a recording has
        more than :data:`calibfit.io.readers.STREAM_THRESHOLD` samples.
    chunk_samples : int, optional
        Samples per chunk when streaming (default :data:`APPLY_CHUNK_SAMPLES`).
    also : sequence of path
        Coefficient files of the unit's other sensors (``--also``): each
        writes its dataset beside the first's, one file per sensor type.
    log : LogOptions, optional
        How a flight log is read (:func:`calibfit.io.readers.open_sources`).

    Raises
    ------
    CalibfitError
        Two files of the same sensor type; a recording without a sensor's
        dataset; raw units that differ.
    """
    paths = [coeffs, *also]
    cals = read_unit_coefficients(paths)
    stream = should_stream([input_path], streaming)
    # a streamed output is too long to build in memory first
    with atomic_hdf5(output, in_memory=not stream) as fh:
        fh.attrs["calibfit_coefficients"] = str(Path(coeffs))
        fh.attrs["calibfit_coefficients_sha256"] = file_sha256(coeffs)
        for p, cal in zip(paths[1:], cals[1:], strict=True):
            fh.attrs[f"calibfit_{cal.sensor_type}_coefficients"] = str(Path(p))
            fh.attrs[f"calibfit_{cal.sensor_type}_coefficients_sha256"] = file_sha256(p)
        root = fh.create_group("recordings")
        for cal in cals:
            sources = open_sources([input_path], streaming=stream,
                                   chunk_samples=chunk_samples or APPLY_CHUNK_SAMPLES,
                                   sensor=cal.sensor_type, log=log)
            for src in sources:
                try:
                    check_units(cal, src.header)  # other raw units: refused; else warned
                except CalibfitError:
                    drain([src])  # every recording's samples are checked first
                    drain(sources)
                    raise
                _apply_one(cal, src, root)


def _new_group(root: h5py.Group, hdr: RecordingHeader, cal: Calibration
               ) -> tuple[h5py.Group, dict[str, Any]]:
    """The output group of a recording, with copies of time, temperature, pose, reference."""
    n = hdr.n_samples
    kw: dict[str, Any] = {"compression": "gzip"} if n > 1000 else {}
    g = root.create_group(hdr.name)
    g.attrs["sensor_id"] = hdr.sensor_id
    g.attrs["sample_rate_hz"] = hdr.sample_rate_hz
    g.attrs["units"] = cal.units_out
    g.attrs["sensor_type"] = cal.sensor_type
    g.create_dataset("time", (n,), np.float64, **kw)
    if hdr.has_temperature:
        g.create_dataset("temperature", (n,), np.float64, **kw)
    if hdr.has_pose:
        g.create_dataset("pose", (n,), np.int32, **kw)
    return g, kw


def _apply_one(cal: Calibration, src: RecordingSource, root: h5py.Group) -> None:
    """One recording's calibrated dataset (the first sensor also copies time, temperature, pose)."""
    hdr, n = src.header, src.header.n_samples
    first = hdr.name not in root
    if first:
        g, kw = _new_group(root, hdr, cal)
    else:
        g, kw = root[hdr.name], ({"compression": "gzip"} if n > 1000 else {})
    if cal.sensor_type == "accelerometer":
        g.attrs["g_local"] = hdr.g_local
    elif cal.sensor_type == "magnetometer":
        g.attrs["field_ut"] = hdr.g_local
    if hdr.reference is not None:
        g.create_dataset("rate_reference" if hdr.sensor == "gyroscope" else "reference",
                         data=hdr.reference)
    # contract section 5: accel in m/s², gyro in rad/s, mag in µT (one coefficient file each)
    d_out = g.create_dataset(hdr.kind.output, (n, 3), np.float64, **kw)
    d_out.attrs["units"] = cal.units_out
    d_time = g["time"] if first else None
    d_temp = g["temperature"] if first and hdr.has_temperature else None
    d_pose = g["pose"] if first and hdr.has_pose else None
    t_lo, t_hi = np.inf, -np.inf
    for c in with_progress(src.chunks(), src, "applying", True):
        check_signals()  # a Ctrl-C noted while libhdf5 wrote the last chunk ends the command here
        d_out[c.start:c.stop] = model.forward(c.raw, cal.terms, c.temperature, cal.b_d)
        if d_time is not None:
            d_time[c.start:c.stop] = c.time
        if c.temperature is not None:
            if d_temp is not None:
                d_temp[c.start:c.stop] = c.temperature
            t_lo, t_hi = min(t_lo, float(c.temperature.min())), max(t_hi,
                                                                    float(c.temperature.max()))
        if d_pose is not None and c.pose is not None:
            d_pose[c.start:c.stop] = c.pose.astype(np.int32)
    if hdr.has_temperature and cal.extrapolated(np.array([t_lo, t_hi])):
        warnings.warn(cal.extrapolation_message(t_lo, t_hi, hdr.label), ExtrapolationWarning,
                      stacklevel=3)
