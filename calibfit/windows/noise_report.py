"""A noise characterisation as the noise file's object and as a text table.

:func:`noise_document` builds the object ``calibfit noise --json`` prints and
``-o NOISE.json`` writes (schema ``calibfit-noise/1``, documented field by
field in ``docs/noise.md``; read back by :func:`calibfit.io.noise_file.read_noise_file`).
:func:`format_noise` is the table printed without ``--json``.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from calibfit import __version__
from calibfit.core.noise_model import TERMS
from calibfit.io.noise_file import MODEL_TEXT, SCHEMA
from calibfit.windows.noise_terms import AxisNoise
from calibfit.windows.soak import RecordingNoise

__all__ = ["axis_dict", "format_noise", "noise_document", "recording_dict"]

AXES = ("x", "y", "z")
#: The headline key of each term (unresolved: null).
HEADLINE = {"quantization": "quantization_raw", "white": "white_raw_sqrt_s",
            "bias_instability": "bias_instability_raw",
            "random_walk": "random_walk_raw_per_sqrt_s", "ramp": "ramp_raw_per_s"}


def _num(v: float | None) -> float | None:
    return None if v is None or not np.isfinite(v) else float(v)


def axis_dict(a: AxisNoise, j: int, rec: RecordingNoise, terms: Sequence[str]) -> dict:
    """One axis of the noise file (``docs/noise.md``)."""
    c = rec.check
    values = a.terms.as_array()
    tb = a.value("bias_instability")
    d: dict[str, object] = {HEADLINE[n]: _num(a.value(n)) for n in TERMS}
    d["bias_instability_tau_s"] = a.min_tau_s if tb is not None else None
    d.update({
        "sample_rate_hz": rec.rate_hz,
        "units": rec.units,
        "optimal_tau_s": _num(a.optimal_tau_s),
        "adev_at_optimal_raw": (None if a.optimal_tau_s is None
                                else float(a.fitted_adev(np.array([a.optimal_tau_s]))[0])),
        "terms": {n: {"value": float(values[i]), "std": _num(float(a.std[i])),
                      "resolved": bool(a.resolved[i]), "fitted": n in terms}
                  for i, n in enumerate(TERMS)},
        "fit": {"tau_range_s": [float(a.curve.tau[0]), float(a.curve.tau[-1])],
                "points": int(a.curve.tau.size), "terms": list(terms),
                "uncertainty": "parametric bootstrap"},
        "adev": {"tau_s": a.curve.tau.tolist(), "adev": a.curve.adev.tolist(),
                 "lo": a.curve.lo.tolist(), "hi": a.curve.hi.tolist(),
                 "edf": a.curve.edf.tolist(), "confidence": 0.683},
        "window_check": {
            "white_from_window_raw_sqrt_s": float(c.white_from_window[j]),
            "ratio": _num(float(c.ratio[j])), "ratio_sd": _num(float(c.ratio_sd[j])),
            "own_ratio": _num(float(c.own_ratio[j])),
            "own_ratio_sd": _num(float(c.own_ratio_sd[j])),
            "model_at_batch": _num(float(c.model_at_batch[j])),
            "inflation": c.inflation, "batch_s": c.batch_s},
    })
    return d


def recording_dict(rec: RecordingNoise, terms: Sequence[str]) -> dict:
    """One recording of the noise file."""
    w = rec.window
    return {
        "sensor": rec.sensor,
        "source": rec.source,
        "units": rec.units,
        "sample_rate_hz": rec.rate_hz,
        "stretch": {"how": rec.stretch, "start": w.start, "stop": w.stop, "n_samples": w.n,
                    "t_start_s": w.t_start, "t_stop_s": w.t_stop, "duration_s": w.duration_s},
        "axes": {ax: axis_dict(a, j, rec, terms) for j, (ax, a) in enumerate(zip(AXES, rec.axes,
                                                                               strict=True))},
    }


def noise_document(results: Sequence[RecordingNoise], terms: Sequence[str],
                   options: dict | None = None) -> dict:
    """The noise file's object: ``{"schema": ..., "recordings": {name: ...}}``.

    Two recordings of one name (from different files) are keyed ``file:name``.
    """
    recs: dict[str, dict] = {}
    for r in results:
        key = r.name if r.name not in recs else f"{r.source}:{r.name}"
        recs[key] = recording_dict(r, terms)
    return {"schema": SCHEMA, "calibfit_version": __version__, "model": MODEL_TEXT,
            "options": options or {}, "recordings": recs}


def _fmt(v: float | None, std: float, resolved: bool) -> str:
    if not resolved:
        return "—"
    return f"{v:.4g} ± {std:.2g}"


def format_noise(results: Sequence[RecordingNoise]) -> str:
    """The per-axis table printed by ``calibfit noise``."""
    lines = []
    for r in results:
        w = r.window
        lines.append(f"{r.source or '(memory)'}:{r.name}  {r.sensor}, {r.units}, "
                     f"{r.rate_hz:g} Hz; stretch: {r.stretch}, {w.duration_s:.1f} s "
                     f"(samples {w.start}:{w.stop})")
        lines.append(f"  {'axis':4} {'N [raw·√s]':>18} {'B [raw]':>18} {'τ_B [s]':>8} "
                     f"{'K [raw/√s]':>18} {'Q [raw·s]':>16} {'τ_opt [s]':>9}  "
                     f"{'N_window/N':>12} {'own':>11}")
        c = r.check
        for j, (ax, a) in enumerate(zip(AXES, r.axes, strict=True)):
            v, s, ok = a.terms.as_array(), a.std, a.resolved
            tb = f"{a.min_tau_s:.3g}" if ok[2] else "—"
            topt = f"{a.optimal_tau_s:.3g}" if a.optimal_tau_s is not None else "—"
            lines.append(
                f"  {ax:4} {_fmt(v[1], s[1], ok[1]):>18} {_fmt(v[2], s[2], ok[2]):>18} "
                f"{tb:>8} {_fmt(v[3], s[3], ok[3]):>18} {_fmt(v[0], s[0], ok[0]):>16} "
                f"{topt:>9}  {c.ratio[j]:6.3f}±{c.ratio_sd[j]:.3f} "
                f"{c.own_ratio[j]:5.2f}±{c.own_ratio_sd[j]:.2f}")
        lines.append(f"  window check: batch-means inflation {c.inflation:.3g} (pooled over the "
                     f"recording's windows), batch {c.batch_s:.3g} s; 'own': this window's "
                     "batch means alone")
    lines.append("  — : not resolved (below 2 standard deviations); ± : bootstrap standard "
                 "deviation (docs/noise.md)")
    return "\n".join(lines)
