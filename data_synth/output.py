"""Writing scenarios: the contract HDF5 and ``<stem>.truth.json`` beside it.

:func:`write_long_ramp` streams a very long thermal-ramp recording to HDF5
chunk by chunk (for the streaming benchmark), never holding it in memory.
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path
from typing import Any

import numpy as np

from calibfit.core.calibration import Calibration
from calibfit.io.atomic import atomic_hdf5
from calibfit.io.coefficients import write_coefficients
from calibfit.io.hdf5 import write_hdf5
from calibfit.io.signals import check_signals
from data_synth.scenarios import Scenario, _rig_true, finish_truth, setup
from data_synth.thermal import ChamberProfile

__all__ = ["truth_path", "write_long_ramp", "write_scenario"]

#: Extra datasets written by default (the rest only with ``truth_datasets=True``).
_ALWAYS = ("chamber_temperature", "true_position", "true_velocity")


def truth_path(path: str | os.PathLike[str]) -> Path:
    """``OUT.truth.json`` for ``OUT.h5`` (the suffix replaced)."""
    p = Path(path)
    return p.with_name(p.stem + ".truth.json")


def _file_attrs(truth: Calibration) -> dict[str, Any]:
    prov = truth.provenance
    return {"generator": "data_synth", "scenario": str(prov.get("scenario", "")),
            "seed": int(prov.get("seed", 0)), "unit_seed": int(prov.get("unit_seed", 0)),
            "calibfit_version": str(prov.get("calibfit_version", ""))}


def write_scenario(
    scenario: Scenario, path: str | os.PathLike[str], *, truth_datasets: bool = False
) -> Path:
    """Write the recordings (HDF5) and the truth (``<stem>.truth.json``), each atomically.

    A recording at one constant temperature gets the ``temperature_c``
    attribute instead of a ``temperature`` dataset.

    Parameters
    ----------
    scenario : Scenario
    path
        The HDF5 file; its folder must exist.
    truth_datasets : bool
        Also write ``specific_force`` and ``true_temperature`` (large).
        ``chamber_temperature``, ``true_position`` and ``true_velocity``
        are always written when the scenario has them.

    Returns
    -------
    Path
        The truth file.
    """
    recs, extra = [], {}
    for rec in scenario.recordings:
        if "temperature_c" in rec.attrs:
            rec = dataclasses.replace(rec, temperature=None)
        recs.append(rec)
        ex = scenario.extra.get(rec.name, {})
        extra[rec.name] = {k: np.asarray(v) for k, v in ex.items()
                           if truth_datasets or k in _ALWAYS}
    write_hdf5(path, recs, datasets=extra, file_attrs=_file_attrs(scenario.truth))
    tp = truth_path(path)
    write_coefficients(scenario.truth, tp)
    return tp


def write_long_ramp(
    path: str | os.PathLike[str],
    *,
    n_samples: int = 20_000_000,
    seed: int = 0,
    unit_seed: int | None = None,
    chunk: int = 200_000,
    compression: str | None = "gzip",
    **overrides: Any,
) -> Calibration:
    """Stream one very long thermal-ramp tumble recording to HDF5, chunk by chunk.

    The chamber ramps linearly over the whole recording between ``ramp_c``
    while 26-pose rig tumbles repeat; the sensor lags by ``tau_s``. Defaults
    differ from the ``thermal-ramp`` scenario: 800 Hz, 5 s holds, τ = 300 s.
    Memory use is a few times ``chunk`` samples. The truth is written as
    ``<stem>.truth.json``.

    Parameters
    ----------
    path
        The HDF5 file (written through a temporary file, renamed when whole).
    n_samples : int
        Number of samples (20 million at 800 Hz is about 6.9 hours).
    seed, unit_seed : int
        As for :func:`data_synth.make_scenario`.
    chunk : int
        Samples per chunk.
    compression : str or None
        h5py filter of the datasets (with shuffle); None for none.
    **overrides
        Scenario options (``rate_hz``, ``hold_s``, ``tau_s``, ``ramp_c``,
        noise options, …).

    Returns
    -------
    Calibration
        The truth.
    """
    n_samples, chunk = int(n_samples), int(chunk)
    if n_samples < 1 or chunk < 1:
        raise ValueError("n_samples and chunk must be positive")
    defaults = {"rate_hz": 800.0, "hold_s": 5.0, "tau_s": 300.0, "schedule": "faces26"}
    ctx = setup("long-ramp", seed, unit_seed, "reference", defaults, overrides)
    rate, tau = ctx.rate, float(ctx.opts["tau_s"])
    nominal = ctx.directions()
    b = ctx.builder()
    while b.n_samples < n_samples:
        ctx.tumble(b, nominal, _rig_true(ctx, nominal))
    tl = b.build()
    t0c, t1c = (float(x) for x in ctx.opts["ramp_c"])
    profile = ChamberProfile(np.array([0.0, (n_samples - 1) / rate]), np.array([t0c, t1c]))
    renderer = ctx.renderer()
    sd = float(ctx.opts["temperature_noise_c"])
    integer = ctx.lsb is not None and float(ctx.lsb).is_integer()
    kw: dict[str, Any] = {"chunks": True}
    if compression:
        kw.update(compression=compression, shuffle=True)
    tmin, tmax = np.inf, -np.inf
    name = "long_ramp"
    with atomic_hdf5(path, in_memory=False) as fh:
        for k, v in {**_file_attrs(ctx.truth), "scenario": "long-ramp", "seed": ctx.seed,
                     "unit_seed": ctx.unit_seed}.items():
            fh.attrs[k] = v
        g = fh.create_group("recordings").create_group(name)
        truth = ctx.truth
        g.attrs["sensor_id"] = truth.sensor_id
        g.attrs["sample_rate_hz"] = rate
        g.attrs["raw_units"] = truth.raw_units
        g.attrs["B_D"] = float(truth.b_d[0]) if not np.ptp(truth.b_d) else truth.b_d
        g.attrs["g_local"] = ctx.g
        sign = np.sign(truth.terms[6:9, 0])
        g.attrs["scale_sign"] = float(sign[0]) if not np.ptp(sign) else sign
        if ctx.full_scale is not None:
            g.attrs["full_scale"] = ctx.full_scale
        for k, v in {"scenario": "long-ramp", "seed": ctx.seed, "unit_seed": ctx.unit_seed,
                     "generator": "data_synth"}.items():
            g.attrs[k] = v
        d_time = g.create_dataset("time", (n_samples,), np.float64, **kw)
        d_raw = g.create_dataset("raw", (n_samples, 3), np.int32 if integer else np.float64, **kw)
        d_temp = g.create_dataset("temperature", (n_samples,), np.float64, **kw)
        d_pose = g.create_dataset("pose", (n_samples,), np.int32, **kw)
        d_ch = g.create_dataset("chamber_temperature", (n_samples,), np.float64, **kw)
        g.create_dataset("reference", data=nominal)
        for k0 in range(0, n_samples, chunk):
            check_signals()  # Ctrl-C noted while libhdf5 wrote the last chunk: stop here
            k1 = min(k0 + chunk, n_samples)
            t = np.arange(k0, k1) / rate
            f, lab = tl.specific_force(k0, k1)
            temp = profile.sensor(t, tau)
            tmin, tmax = min(tmin, float(temp.min())), max(tmax, float(temp.max()))
            raw, _ = renderer.render(f, temp)
            d_time[k0:k1] = t
            d_raw[k0:k1] = raw.astype(np.int32) if integer else raw
            d_temp[k0:k1] = temp + (ctx.temp_noise.normal(0, sd, k1 - k0) if sd > 0 else 0.0)
            d_pose[k0:k1] = lab
            d_ch[k0:k1] = profile.chamber(t)
    ctx.recs.clear()
    truth = finish_truth(ctx, (tmin, tmax))
    truth = dataclasses.replace(truth, fit={**truth.fit, "recordings": [name],
                                            "n_samples": n_samples})
    write_coefficients(truth, truth_path(path))
    return truth
