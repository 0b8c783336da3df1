"""The posterior of the thermal stage 2, and the samples file that holds it.

The thermal fit samples, for each coefficient, the polynomial terms of its
temperature dependence with emcee (:mod:`calibfit.fit.mcmc`); one
coefficient's draws and diagnostics are a :class:`CoefficientPosterior`, all
of them (with the stage-1 values they were fitted to) a :class:`Posterior`.
:func:`write_samples` writes a :class:`Posterior` to HDF5, atomically, and
:func:`load_posterior` reads it back; the coefficient file names the samples
file in ``fit['samples_file']`` (relative to its folder, :func:`samples_path`).

Layout (the only one; ``format = 'calibfit.samples'``, ``format_version = 1``)::

    /                        attrs format, format_version, sensor_id, estimate,
                                   coefficient_names (COEFF_NAMES order)
    /groups/temperature_c    [G]      stage-1 group temperatures, °C
    /groups/values           [G, 12]  stage-1 coefficient values
    /groups/std              [G, 12]  their standard deviations
    /posterior/<NAME>/samples [n, k]  one group per sampled coefficient; columns
                                      NAME.0 … (then 'scatter' when sampled)
        attrs names, tau, acceptance, n_walkers, n_steps, burn_in, thin,
              converged, mean_wls, cov_wls

A file of any other layout (or a newer format version) is refused with a
:class:`~calibfit.core.errors.CalibfitError`; a missing file reads as None, so
that a report never fails for want of samples.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import TYPE_CHECKING, Any, Final

import numpy as np
from numpy.typing import NDArray

from calibfit.core import model
from calibfit.core.errors import CalibfitError
from calibfit.io.atomic import atomic_hdf5

if TYPE_CHECKING:  # pragma: no cover
    import h5py

__all__ = [
    "FORMAT",
    "FORMAT_VERSION",
    "CoefficientPosterior",
    "Posterior",
    "load_posterior",
    "mcmc_diagnostics",
    "samples_path",
    "write_samples",
]

#: ``format`` attribute of a samples file.
FORMAT: Final = "calibfit.samples"
#: Its layout version (a newer one is refused).
FORMAT_VERSION: Final = 1
_ATTRS: Final = ("acceptance", "n_walkers", "n_steps", "burn_in", "thin", "converged")


@dataclass(frozen=True)
class CoefficientPosterior:
    """Samples of one coefficient's polynomial terms and how they were obtained.

    Attributes
    ----------
    names : tuple of str
        Parameter names (the polynomial terms ``NAME.k``, then ``'scatter'`` if sampled).
    samples : ndarray, shape (n, k)
        Independent-ish draws after burn-in and thinning, in the model's own
        units (the scatter as ``s``, not ``log s``).
    mean_wls, cov_wls : ndarray
        The weighted least-squares solution and covariance of the terms
        (the exact posterior without scatter).
    tau : ndarray, shape (k,)
        Integrated autocorrelation time of each sampled parameter, steps.
    acceptance : float
        Mean acceptance fraction of the walkers.
    n_walkers, n_steps, burn_in, thin : int
    n_effective : float
        ``n_walkers · (n_steps − burn_in) / max τ``.
    converged : bool
        ``n_steps ≥ tau_factor · max τ``.
    warnings : tuple of str
        Raised while sampling (not stored in the samples file: the
        coefficient file's ``fit.warnings`` holds them).
    """

    names: tuple[str, ...]
    samples: NDArray[np.float64]
    mean_wls: NDArray[np.float64]
    cov_wls: NDArray[np.float64]
    tau: NDArray[np.float64]
    acceptance: float
    n_walkers: int
    n_steps: int
    burn_in: int
    thin: int
    n_effective: float
    converged: bool
    warnings: tuple[str, ...] = field(default=())

    @property
    def n_terms(self) -> int:
        """Number of polynomial terms (parameters other than the scatter)."""
        return self.mean_wls.shape[0]

    @property
    def median(self) -> NDArray[np.float64]:
        """Posterior median of each parameter."""
        return np.median(self.samples, axis=0)

    @property
    def std(self) -> NDArray[np.float64]:
        """Posterior standard deviation of each parameter."""
        return self.samples.std(axis=0, ddof=1)

    def quantiles(self, q: tuple[float, ...] = (0.025, 0.975)) -> NDArray[np.float64]:
        """Posterior quantiles, shape (len(q), k)."""
        return np.quantile(self.samples, q, axis=0)

    def terms(self) -> NDArray[np.float64]:
        """Draws of the 4 terms ``C0…C3``, shape (n, 4): terms above the order are 0."""
        out = np.zeros((self.samples.shape[0], model.N_TERMS))
        out[:, : self.n_terms] = self.samples[:, : self.n_terms]
        return out

    def diagnostics(self) -> dict[str, Any]:
        """JSON-ready convergence record."""
        lo, hi = self.quantiles()
        return {
            "parameters": list(self.names),
            "median": self.median.tolist(),
            "std": self.std.tolist(),
            "q025": lo.tolist(),
            "q975": hi.tolist(),
            "tau": self.tau.tolist(),
            "acceptance": self.acceptance,
            "n_walkers": self.n_walkers,
            "n_steps": self.n_steps,
            "burn_in": self.burn_in,
            "thin": self.thin,
            "n_samples": int(self.samples.shape[0]),
            "n_effective": self.n_effective,
            "converged": self.converged,
        }


@dataclass(frozen=True)
class Posterior:
    """The stage-2 posterior of a thermal fit: what a samples file holds.

    Attributes
    ----------
    coefficients : mapping of str to CoefficientPosterior
        By coefficient name (only the sampled ones).
    group_temperature_c : ndarray, shape (G,)
        Stage-1 group temperatures, °C.
    group_values, group_std : ndarray, shape (G, 12)
        Stage-1 coefficient values and standard deviations.
    sensor_id : str
    estimate : str
        The thermal fit's estimate ('two-stage').
    path : str
        The file it was read from ('' when built in memory).
    """

    coefficients: Mapping[str, CoefficientPosterior]
    group_temperature_c: NDArray[np.float64]
    group_values: NDArray[np.float64]
    group_std: NDArray[np.float64]
    sensor_id: str = ""
    estimate: str = "two-stage"
    path: str = ""

    @cached_property
    def flat(self) -> dict[str, NDArray[np.float64]]:
        """``name -> ndarray (n, 4)``: draws of each sampled coefficient's terms (no scatter)."""
        return {name: p.terms() for name, p in self.coefficients.items()}


def samples_path(fit: Mapping[str, Any], base: str | os.PathLike[str] | None) -> Path | None:
    """The samples file a ``fit`` names, resolved against ``base`` (a folder).

    Parameters
    ----------
    fit : mapping
    base : path or None
        Folder of the coefficient file.

    Returns
    -------
    Path or None
    """
    name = fit.get("samples_file")
    mc = fit.get("mcmc")
    if name is None and isinstance(mc, Mapping):
        name = mc.get("samples_file")
    if not isinstance(name, str) or not name:
        return None
    p = Path(name)
    if not p.is_absolute() and base is not None:
        p = Path(base) / p
    return p


def write_samples(path: str | os.PathLike[str], posterior: Posterior) -> None:
    """Write a posterior to an HDF5 samples file, atomically (layout in the module docstring).

    Parameters
    ----------
    path : path-like
    posterior : Posterior
    """

    with atomic_hdf5(path) as fh:
        fh.attrs["format"] = FORMAT
        fh.attrs["format_version"] = FORMAT_VERSION
        fh.attrs["sensor_id"] = posterior.sensor_id
        fh.attrs["estimate"] = posterior.estimate
        fh.attrs["coefficient_names"] = list(model.COEFF_NAMES)
        g = fh.create_group("groups")
        g.create_dataset("temperature_c", data=posterior.group_temperature_c)
        g.create_dataset("values", data=posterior.group_values)
        g.create_dataset("std", data=posterior.group_std)
        root = fh.create_group("posterior")
        for name, p in posterior.coefficients.items():
            pg = root.create_group(name)
            pg.create_dataset("samples", data=p.samples, compression="gzip")
            pg.attrs["names"] = list(p.names)
            for key in _ATTRS:
                pg.attrs[key] = getattr(p, key)
            pg.attrs["tau"] = p.tau
            pg.attrs["mean_wls"] = p.mean_wls
            pg.attrs["cov_wls"] = p.cov_wls


def _text(x: object) -> str:
    return x.decode("utf-8", errors="replace") if isinstance(x, bytes) else str(x)


def _check_header(fh: h5py.File, path: Path) -> None:
    fmt = _text(fh.attrs.get("format", ""))
    if fmt != FORMAT:
        raise CalibfitError(f"is not a calibfit samples file (format {fmt!r}, expected "
                            f"{FORMAT!r}: the file calibfit fit writes with MCMC)",
                            file=path, field="format")  # fmt: skip
    version = fh.attrs.get("format_version")
    if version != FORMAT_VERSION:
        raise CalibfitError(f"has format_version {_text(version)}; this calibfit reads version "
                            f"{FORMAT_VERSION}", file=path, field="format_version")  # fmt: skip
    for key in ("groups/temperature_c", "groups/values", "groups/std", "posterior"):
        if key not in fh:
            raise CalibfitError("is damaged: missing", file=path, field=key)


def _read_coefficient(g: h5py.Group, name: str, path: Path) -> CoefficientPosterior:
    where = f"posterior/{name}"
    try:
        samples = np.asarray(g["samples"][()], dtype=float)
        names = tuple(_text(n) for n in g.attrs["names"])
        a = {key: g.attrs[key] for key in (*_ATTRS, "tau", "mean_wls", "cov_wls")}
    except KeyError as exc:
        raise CalibfitError(f"is damaged: missing {exc.args[0]}", file=path, field=where) from None
    k = len(np.atleast_1d(a["mean_wls"]))
    expected = tuple(f"{name}.{i}" for i in range(k))
    if samples.ndim != 2 or names[:k] != expected or len(names) != samples.shape[1] or (
            names[k:] not in ((), ("scatter",))):
        raise CalibfitError(f"samples of shape {samples.shape} named {list(names)} do not match "
                            f"the terms {list(expected)} (then 'scatter')",
                            file=path, field=f"{where}/samples")  # fmt: skip
    if not np.all(np.isfinite(samples)):
        raise CalibfitError("has NaN or infinite samples", file=path, field=f"{where}/samples")
    tau = np.asarray(a["tau"], dtype=float)
    n_walkers, n_steps, burn = int(a["n_walkers"]), int(a["n_steps"]), int(a["burn_in"])
    return CoefficientPosterior(
        names=names, samples=samples, mean_wls=np.asarray(a["mean_wls"], dtype=float),
        cov_wls=np.asarray(a["cov_wls"], dtype=float), tau=tau,
        acceptance=float(a["acceptance"]), n_walkers=n_walkers, n_steps=n_steps,
        burn_in=burn, thin=int(a["thin"]), n_effective=float(n_walkers * (n_steps - burn)
                                                              / tau.max()),
        converged=bool(a["converged"]),
    )


def load_posterior(path: str | os.PathLike[str]) -> Posterior | None:
    """Read a samples file written by :func:`write_samples`.

    Parameters
    ----------
    path : path

    Returns
    -------
    Posterior or None
        None when the file does not exist.

    Raises
    ------
    CalibfitError
        Not a readable HDF5 file, not of the samples layout (or of a newer
        version), or damaged.
    """
    import h5py  # heavy (~0.2 s): only the samples file needs it

    p = Path(path)
    if not p.is_file():
        return None
    try:
        fh = h5py.File(p, "r")
    except (OSError, ValueError) as exc:
        reason = str(exc).split("(")[0].strip() or exc.__class__.__name__
        raise CalibfitError(f"is not a readable HDF5 samples file ({reason})", file=p) from None
    with fh:
        _check_header(fh, p)
        root = fh["posterior"]
        for name, g in root.items():
            if name not in model.COEFF_NAMES or not isinstance(g, h5py.Group):
                raise CalibfitError("is not a coefficient's posterior", file=p,
                                    field=f"posterior/{name}")  # fmt: skip
        coeffs = {name: _read_coefficient(root[name], name, p)
                  for name in model.COEFF_NAMES if name in root}  # in COEFF_NAMES order
        return Posterior(
            coefficients=coeffs,
            group_temperature_c=np.asarray(fh["groups/temperature_c"][()], dtype=float),
            group_values=np.asarray(fh["groups/values"][()], dtype=float),
            group_std=np.asarray(fh["groups/std"][()], dtype=float),
            sensor_id=_text(fh.attrs.get("sensor_id", "")),
            estimate=_text(fh.attrs.get("estimate", "")),
            path=str(p),
        )


def mcmc_diagnostics(fit: Mapping[str, Any]) -> dict[str, Any]:
    """The MCMC diagnostics a ``fit`` stores (τ, acceptance, steps), or an empty dict.

    Looks in ``fit['mcmc']`` (a mapping); also accepts the keys at the top
    level (``autocorr_time``/``tau``, ``acceptance_fraction``).

    Parameters
    ----------
    fit : mapping

    Returns
    -------
    dict
    """
    mc = fit.get("mcmc")
    src: Mapping[str, Any] = mc if isinstance(mc, Mapping) else fit
    keys = ("tau", "autocorr_time", "acceptance_fraction", "acceptance", "n_steps", "steps",
            "n_walkers", "walkers", "burn_in", "thin", "converged", "tau_ratio", "n_tau")
    out = {k: src[k] for k in keys if k in src}
    if isinstance(mc, Mapping):
        for k, v in mc.items():
            if k not in out and k != "samples_file":
                out[k] = v
    rules = fit.get("mcmc_rules")
    if out and isinstance(rules, Mapping):
        for k, v in rules.items():
            out.setdefault(k, v)
    return out
