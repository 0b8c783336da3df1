"""Writing the contract's recording file (HDF5), atomically.

Split from :mod:`calibfit.io.hdf5` (the reader), which re-exports it.
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Mapping
from typing import Any

import numpy as np

from calibfit.core.recording import Recording
from calibfit.io.atomic import atomic_hdf5

__all__ = ["write_hdf5"]


def write_hdf5(
    path: str | os.PathLike[str],
    recordings: Iterable[Recording],
    *,
    datasets: Mapping[str, Mapping[str, np.ndarray]] | None = None,
    file_attrs: Mapping[str, Any] | None = None,
    compression: str | None = "gzip",
) -> None:
    """Write recordings as a contract HDF5 file, atomically.

    Parameters
    ----------
    path
        Destination.
    recordings
        What to write. ``raw`` is stored as float64 unless every value is an
        integer that fits int32 (then int32, as a logger would write counts).
    datasets
        Extra datasets per recording name (for example ``accel`` from apply).
    file_attrs
        Attributes of the root group (provenance).
    compression
        h5py compression filter of the large datasets.
    """
    datasets = datasets or {}
    with atomic_hdf5(path) as fh:
        for k, v in (file_attrs or {}).items():
            fh.attrs[k] = v
        root = fh.create_group("recordings")
        for rec in recordings:
            g = root.create_group(rec.name)
            g.attrs["sensor_id"] = rec.sensor_id
            g.attrs["sample_rate_hz"] = rec.sample_rate_hz
            g.attrs["raw_units"] = rec.raw_units
            g.attrs["B_D"] = rec.b_d if np.ptp(rec.b_d) else float(rec.b_d[0])
            g.attrs["g_local"] = rec.g_local
            g.attrs["scale_sign"] = (
                rec.scale_sign if np.ptp(rec.scale_sign) else float(rec.scale_sign[0])
            )
            if rec.full_scale is not None:
                g.attrs["full_scale"] = rec.full_scale
            for k, v in rec.attrs.items():
                if k not in g.attrs and v is not None:
                    g.attrs[k] = v
            kw = {"compression": compression} if compression and rec.n_samples > 1000 else {}
            g.create_dataset("time", data=rec.time, **kw)
            raw = rec.raw
            if rec.raw_dtype is not None:
                raw = raw.astype(rec.raw_dtype)  # validated to fit when the Recording was built
            elif np.all(raw == np.round(raw)) and np.all(np.abs(raw) < 2**31 - 1):
                raw = raw.astype(np.int32)
            g.create_dataset("raw", data=raw, **kw)
            if rec.temperature is not None:
                g.create_dataset("temperature", data=rec.temperature, **kw)
            if rec.pose is not None:
                g.create_dataset("pose", data=rec.pose.astype(np.int32), **kw)
            if rec.reference is not None:
                g.create_dataset("reference", data=rec.reference)
            if rec.attitude is not None:
                g.create_dataset("attitude", data=rec.attitude, **kw)
            for k, v in datasets.get(rec.name, {}).items():
                g.create_dataset(k, data=v, **kw)
