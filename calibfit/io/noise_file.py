"""The noise file ``calibfit noise -o NOISE.json`` writes, read for ``calibfit plan``.

Schema ``calibfit-noise/1`` (issue 17)::

    {"schema": "calibfit-noise/1",
     "recordings": {"<name>": {"sensor": "accelerometer",
                               "axes": {"x": {"white_raw_sqrt_s": N,
                                              "bias_instability_raw": B or null,
                                              "bias_instability_tau_s": tau or null,
                                              "random_walk_raw_per_sqrt_s": K or null, ...},
                                        "y": {...}, "z": {...}}}}}

Only the four figures a plan needs are read; other keys are the noise
command's own. A figure that is ``null`` was not resolved by the soak.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

from calibfit.core.errors import CalibfitError

__all__ = ["NOISE_SCHEMA", "NoiseFigures", "read_noise_file"]

#: The schema this reader knows.
NOISE_SCHEMA = "calibfit-noise/1"
_AXES = ("x", "y", "z")


@dataclass(frozen=True)
class NoiseFigures:
    """The noise terms of one recording's triad, per axis (x, y, z), raw units.

    Attributes
    ----------
    recording : str
    sensor : str
    white : tuple of 3 float
        ``N``, raw·√s.
    bias_instability : tuple of 3 (float or None)
        The flat part of the Allan deviation, raw units.
    bias_instability_tau_s : tuple of 3 (float or None)
        Averaging time of the Allan deviation's minimum, s.
    random_walk : tuple of 3 (float or None)
        ``K``, raw/√s.
    """

    recording: str
    sensor: str
    white: tuple[float, float, float]
    bias_instability: tuple[float | None, ...]
    bias_instability_tau_s: tuple[float | None, ...]
    random_walk: tuple[float | None, ...]


def _figure(value: object, where: str, path: str, *, required: bool) -> float | None:
    if value is None and not required:
        return None
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value) \
            or value < 0 or (required and value == 0):
        need = "a positive number" if required else "a number ≥ 0 or null"
        raise CalibfitError(f"{where} must be {need}, got {value!r}", file=path, field=where)
    return float(value)


def read_noise_file(path: str | Path, recording: str | None = None) -> NoiseFigures:
    """Read one recording's noise terms from a noise file.

    Parameters
    ----------
    path : str or Path
    recording : str, optional
        Which recording; needed when the file holds several.

    Returns
    -------
    NoiseFigures

    Raises
    ------
    CalibfitError
        Not a noise file, a newer schema, a missing or bad figure, or an
        unknown or ambiguous recording (the message names the file and field).
    """
    p = str(path)
    try:
        doc = json.loads(Path(path).read_text(encoding="utf-8"))
    except OSError as e:
        raise CalibfitError(f"cannot read noise file: {e.strerror or e}", file=p) from None
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise CalibfitError(f"not a JSON noise file ({e})", file=p) from None
    if not isinstance(doc, dict) or doc.get("schema") != NOISE_SCHEMA:
        got = doc.get("schema") if isinstance(doc, dict) else None
        raise CalibfitError(f"schema must be {NOISE_SCHEMA!r}, got {got!r}", file=p,
                            field="schema")
    recs = doc.get("recordings")
    if not isinstance(recs, dict) or not recs:
        raise CalibfitError("no recordings in the noise file", file=p, field="recordings")
    if recording is None:
        if len(recs) > 1:
            raise CalibfitError(f"the noise file holds {len(recs)} recordings "
                                f"({', '.join(sorted(recs))}); name one", file=p,
                                field="recordings")
        recording = next(iter(recs))
    if recording not in recs:
        raise CalibfitError(f"no recording {recording!r} (known: {', '.join(sorted(recs))})",
                            file=p, field="recordings")
    rec = recs[recording]
    base = f"recordings.{recording}"
    axes = rec.get("axes") if isinstance(rec, dict) else None
    if not isinstance(axes, dict) or any(not isinstance(axes.get(a), dict) for a in _AXES):
        raise CalibfitError("needs axes x, y and z", file=p, field=f"{base}.axes")

    def col(key: str, required: bool) -> tuple[float | None, ...]:
        return tuple(_figure(axes[a].get(key), f"{base}.axes.{a}.{key}", p, required=required)
                     for a in _AXES)

    white = col("white_raw_sqrt_s", True)
    return NoiseFigures(
        recording=recording, sensor=str(rec.get("sensor", "accelerometer")),
        white=(float(white[0]), float(white[1]), float(white[2])),  # type: ignore[arg-type]
        bias_instability=col("bias_instability_raw", False),
        bias_instability_tau_s=col("bias_instability_tau_s", False),
        random_walk=col("random_walk_raw_per_sqrt_s", False),
    )
