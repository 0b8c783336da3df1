"""A recording as CSV text in calibfit's own dialect (see docs/recording-format.md).

``# key: value`` metadata lines, a header row, then ``time, raw_x, raw_y,
raw_z`` and, when present, ``temperature`` and ``pose``. Datasets the CSV
dialect has no column for (``attitude`` and the truth datasets) are left out.
"""

from __future__ import annotations

import io
import json

import numpy as np

from calibfit.core.recording import Recording

__all__ = ["recording_csv"]


def recording_csv(rec: Recording) -> str:
    """The CSV text of one recording.

    Parameters
    ----------
    rec : Recording

    Returns
    -------
    str
    """
    meta = {
        "name": rec.name,
        "sensor_id": rec.sensor_id,
        "sample_rate_hz": repr(rec.sample_rate_hz),
        "raw_units": rec.raw_units,
        "B_D": json.dumps(rec.b_d.tolist()) if np.ptp(rec.b_d) else repr(float(rec.b_d[0])),
        "g_local": repr(rec.g_local),
        "scale_sign": (json.dumps(rec.scale_sign.tolist()) if np.ptp(rec.scale_sign)
                       else repr(float(rec.scale_sign[0]))),
    }
    if rec.full_scale is not None:
        meta["full_scale"] = repr(rec.full_scale)
    if rec.reference is not None:
        meta["reference"] = json.dumps(rec.reference.tolist())
    const_t = "temperature_c" in rec.attrs
    if const_t:
        meta["temperature_c"] = repr(float(rec.attrs["temperature_c"]))
    for k in ("scenario", "seed", "unit_seed", "generator"):
        if k in rec.attrs:
            meta[k] = str(rec.attrs[k])
    buf = io.StringIO()
    for k, v in meta.items():
        buf.write(f"# {k}: {v}\n")
    cols = ["time", "raw_x", "raw_y", "raw_z"]
    integer = bool(np.all(rec.raw == np.round(rec.raw)))
    data = [rec.time[:, None], rec.raw]
    fmts = ["%.17g"] + (["%d"] * 3 if integer else ["%.17g"] * 3)
    if rec.temperature is not None and not const_t:
        cols.append("temperature")
        data.append(rec.temperature[:, None])
        fmts.append("%.17g")
    if rec.pose is not None:
        cols.append("pose")
        data.append(rec.pose[:, None])
        fmts.append("%d")
    buf.write(",".join(cols) + "\n")
    np.savetxt(buf, np.hstack(data), fmt=fmts, delimiter=",")
    return buf.getvalue()
