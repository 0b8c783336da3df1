"""HDF5: coefficients, uncertainty, diagnostics, provenance and the posterior samples.

Layout (``format = "calibfit.coefficients.hdf5"``, ``format_version = 1``)::

    /                      attrs: format, format_version, sensor_id, sensor_type,
                                  raw_units, units_out, model, frame,
                                  reference_temperature_c, valid_temperature_c
                                  ([low, high], absent when unknown),
                                  uncertainty_method, fit (JSON text),
                                  provenance (JSON text), coefficients_json
                                  (the whole contract JSON file, text)
    /coefficients/names    [12] str    COEFF_NAMES order
    /coefficients/terms    [12, 4]     C0..C3 of ΔT = T − 25 °C
    /coefficients/std      [12, 4]
    /coefficients/B_D      [3]
    /covariance            [48, 48]    attrs names = NAME.k (only when the file has one)
    /posterior/samples     [n, m]      attrs names (m NAME.k), source_file,
                                       source_dataset, source_shape
                                       (only with a samples file)

The samples file is ``--samples FILE.h5`` or the one the coefficient file names
(``fit["mcmc"]["samples_file"]``, ``fit["samples_file"]`` or
``provenance["samples_file"]``; relative to the coefficient file's folder). Its
dataset is the first of ``samples``, ``flatchain``, ``chain``,
``posterior/samples`` whose last axis has the names of its ``names`` attribute
(or 48 entries, then TERM_NAMES order); leading axes (steps, walkers) are
flattened. The thermal fit's own samples file (one chain per coefficient,
``/posterior/<NAME>/samples`` [n, 4], read by :mod:`calibfit.io.samples`) is
joined into one [n, 48] array: stage 2 samples each coefficient
independently, so row i of every chain is a joint draw; the shortest chain
sets n, and gauge-fixed coefficients are 0.
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from calibfit.core import model
from calibfit.core.calibration import Calibration
from calibfit.core.errors import CalibfitError
from calibfit.io.atomic import atomic_hdf5
from calibfit.io.coefficients import calibration_to_dict
from calibfit.io.samples import load_posterior
from calibfit.outputs.export._common import ExportOptions

NAME = "hdf5"
SUFFIX = ".h5"
SUMMARY = "HDF5: coefficients, std, covariance, diagnostics, provenance, posterior samples"
OPTIONS = frozenset({"samples"})
LOSSY = False
DRIVER_UNITS = False

FORMAT = "calibfit.coefficients.hdf5"
FORMAT_VERSION = 1
_CANDIDATES = ("samples", "flatchain", "chain", "posterior/samples")


def samples_source(cal: Calibration, opts: ExportOptions, coeffs_dir: Path | None) -> Path | None:
    """The samples file to copy, or None."""
    if opts.samples:
        return Path(opts.samples)
    mcmc = cal.fit.get("mcmc")
    for name in (
        mcmc.get("samples_file") if isinstance(mcmc, Mapping) else None,
        cal.fit.get("samples_file"),
        cal.provenance.get("samples_file"),
    ):
        if isinstance(name, str) and name:
            p = Path(name)
            return p if p.is_absolute() or coeffs_dir is None else coeffs_dir / p
    return None


def read_samples(path: Path) -> tuple[np.ndarray, list[str], str, tuple[int, ...]]:
    """Samples (n, m), their names, the dataset used and its shape."""
    import h5py  # h5py (~0.2 s) loads only when an HDF5 file is used

    try:
        fh = h5py.File(path, "r")
    except (OSError, ValueError) as exc:
        raise CalibfitError(f"samples file cannot be opened ({exc})", file=path) from None
    with fh:
        for key in _CANDIDATES:
            obj = fh.get(key)
            if not isinstance(obj, h5py.Dataset) or obj.ndim < 1 or obj.dtype.kind not in "fiu":
                continue
            names = obj.attrs.get("names")
            names = (
                [n.decode() if isinstance(n, bytes) else str(n) for n in names]
                if names is not None
                else list(model.TERM_NAMES)
            )
            if obj.shape[-1] != len(names):
                continue
            unknown = sorted(set(names) - set(model.TERM_NAMES))
            if unknown:
                raise CalibfitError(
                    f"unknown term names {unknown[:3]}", file=path, field=f"{key}.names"
                )
            data = np.asarray(obj[()], dtype=np.float64).reshape(-1, len(names))
            if not np.all(np.isfinite(data)):
                raise CalibfitError("has NaN or infinite samples", file=path, field=key)
            return data, names, key, tuple(obj.shape)
    # the thermal fit's layout: one chain per coefficient, /posterior/<NAME>/samples
    post = load_posterior(path)
    if post is not None and post.flat:
        # stage 2 samples each coefficient independently, so row i of every
        # coefficient's draws is a joint draw; chains differ in length: the
        # shortest sets n
        n = min(len(v) for v in post.flat.values())
        data = np.zeros((n, len(model.TERM_NAMES)))
        for i, name in enumerate(model.COEFF_NAMES):
            if name in post.flat:
                data[:, i * model.N_TERMS : (i + 1) * model.N_TERMS] = post.flat[name][:n]
        return data, list(model.TERM_NAMES), "posterior/<NAME>/samples", (n, data.shape[1])
    raise CalibfitError(
        f"no samples dataset ({', '.join(_CANDIDATES)}, or posterior/<NAME>/samples per "
        "coefficient) whose last axis matches its names or the 48 NAME.k terms",
        file=path,
    )


def write(
    cal: Calibration,
    path: str | os.PathLike[str],
    opts: ExportOptions,
    coeffs_path: str | os.PathLike[str] | None = None,
) -> list[str]:
    """Write the HDF5 export atomically; return notes."""
    import h5py  # h5py (~0.2 s) loads only when an HDF5 file is used

    notes: list[str] = []
    src = samples_source(cal, opts, Path(coeffs_path).parent if coeffs_path else None)
    samples = read_samples(src) if src is not None else None
    doc = calibration_to_dict(cal)
    with atomic_hdf5(path) as fh:
        a = fh.attrs
        a["format"], a["format_version"] = FORMAT, FORMAT_VERSION
        for key in (
            "sensor_id",
            "sensor_type",
            "raw_units",
            "units_out",
            "model",
            "frame",
            "reference_temperature_c",
        ):
            a[key] = doc[key]
        if cal.valid_temperature_c is not None:
            a["valid_temperature_c"] = np.array(cal.valid_temperature_c)
        a["uncertainty_method"] = cal.uncertainty_method
        a["fit"] = json.dumps(doc["fit"], sort_keys=True)
        a["provenance"] = json.dumps(doc["provenance"], sort_keys=True)
        a["coefficients_json"] = json.dumps(doc, allow_nan=False)
        g = fh.create_group("coefficients")
        g.create_dataset("names", data=np.array(model.COEFF_NAMES, dtype=h5py.string_dtype()))
        g.create_dataset("terms", data=cal.terms)
        g.create_dataset("std", data=cal.std)
        g.create_dataset("B_D", data=cal.b_d)
        if cal.covariance is not None:
            d = fh.create_dataset("covariance", data=cal.covariance)
            d.attrs["names"] = np.array(model.TERM_NAMES, dtype=h5py.string_dtype())
        if samples is not None:
            data, names, key, shape = samples
            d = fh.create_group("posterior").create_dataset(
                "samples", data=data, compression="gzip" if data.size > 10000 else None
            )
            d.attrs["names"] = np.array(names, dtype=h5py.string_dtype())
            d.attrs["source_file"] = str(src)
            d.attrs["source_dataset"] = key
            d.attrs["source_shape"] = np.array(shape, dtype=np.int64)
    return notes


def read(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Read an HDF5 export back (for tests and users): a dict of its content."""
    import h5py  # h5py (~0.2 s) loads only when an HDF5 file is used

    with h5py.File(path, "r") as fh:
        if fh.attrs.get("format") != FORMAT:
            raise CalibfitError(
                f"format is {fh.attrs.get('format')!r}, expected {FORMAT!r}", file=path
            )
        out: dict[str, Any] = {
            k: (v.decode() if isinstance(v, bytes) else v) for k, v in fh.attrs.items()
        }
        out["fit"] = json.loads(out["fit"])
        out["provenance"] = json.loads(out["provenance"])
        out["terms"] = fh["coefficients/terms"][()]
        out["std"] = fh["coefficients/std"][()]
        out["B_D"] = fh["coefficients/B_D"][()]
        out["names"] = [
            n.decode() if isinstance(n, bytes) else n for n in fh["coefficients/names"][()]
        ]
        if "covariance" in fh:
            out["covariance"] = fh["covariance"][()]
        if "posterior/samples" in fh:
            d = fh["posterior/samples"]
            out["samples"] = d[()]
            out["sample_names"] = [
                n.decode() if isinstance(n, bytes) else n for n in d.attrs["names"]
            ]
    return out
