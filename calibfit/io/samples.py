"""Posterior samples and MCMC diagnostics named by a coefficient file's ``fit``.

The thermal fit may write its emcee chains to a file and name it in ``fit``
(``fit['samples_file']`` or ``fit['mcmc']['samples_file']``, a path relative
to the coefficient file). This module reads it when it is there, and returns
None, with a note, when it is not: a report never fails for want of samples.

Accepted layouts (HDF5 or ``.npz``):

- the thermal fit's ``calibfit.io.samples`` file
  (:func:`calibfit.fit.thermal.write_samples`): a group ``posterior/<NAME>`` per
  sampled coefficient with dataset ``samples`` [n, k] whose columns the
  attribute ``names`` calls ``NAME.0 … NAME.k`` (then ``scatter``, ignored);
  terms above the fitted order are 0;
- one dataset per coefficient, ``<NAME>`` or ``samples/<NAME>`` or
  ``chains/<NAME>``, of shape ``(steps, walkers, 4)`` (an emcee chain) or
  ``(n, 4)`` (flat draws);
- one dataset ``chain`` or ``samples`` of shape ``(steps, walkers, 48)`` or
  ``(n, 48)`` over :data:`calibfit.core.model.TERM_NAMES`.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from calibfit.core import model

__all__ = ["Posterior", "load_posterior", "mcmc_diagnostics", "samples_path"]


@dataclass(frozen=True)
class Posterior:
    """Posterior draws of each coefficient's 4 terms.

    Attributes
    ----------
    flat : dict
        ``name -> ndarray (n, 4)`` of draws (burn-in already removed by the
        writer, or the whole chain).
    chains : dict
        ``name -> ndarray (steps, walkers, 4)`` when the file kept the chain.
    path : str
        The file read.
    """

    flat: Mapping[str, NDArray[np.float64]]
    chains: Mapping[str, NDArray[np.float64]] = field(default_factory=dict)
    path: str = ""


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


def _split(arr: NDArray[np.float64], out_flat: dict, out_chain: dict, names: tuple) -> None:
    if arr.ndim == 3:
        for i, n in enumerate(names):
            c = arr[..., i * model.N_TERMS : (i + 1) * model.N_TERMS]
            out_chain[n] = c
            out_flat[n] = c.reshape(-1, model.N_TERMS)
    elif arr.ndim == 2:
        for i, n in enumerate(names):
            out_flat[n] = arr[:, i * model.N_TERMS : (i + 1) * model.N_TERMS]


def _terms_of(arr: NDArray[np.float64], names: Any, coeff: str) -> NDArray[np.float64] | None:
    """Columns ``coeff.k`` of ``arr`` as an (n, 4) array (absent terms 0)."""
    if arr.ndim != 2:
        return None
    out = np.zeros((arr.shape[0], model.N_TERMS))
    labels = [n.decode() if isinstance(n, bytes) else str(n) for n in names]
    found = False
    for col, lab in enumerate(labels):
        head, _, k = lab.rpartition(".")
        if head == coeff and k.isdigit() and int(k) < model.N_TERMS and col < arr.shape[1]:
            out[:, int(k)] = arr[:, col]
            found = True
    return out if found else None


def _from_mapping(get: Any, keys: set[str], attrs: Any = None) -> tuple[dict, dict]:
    flat: dict = {}
    chains: dict = {}
    if attrs is not None:
        for n in model.COEFF_NAMES:
            key = f"posterior/{n}/samples"
            if key in keys:
                names = attrs(f"posterior/{n}").get("names")
                arr = np.asarray(get(key), dtype=float)
                t = _terms_of(arr, names if names is not None else [], n)
                if t is not None:
                    flat[n] = t
        if flat:
            return flat, chains
    for prefix in ("", "samples/", "chains/", "posterior/"):
        for n in model.COEFF_NAMES:
            key = prefix + n
            if key in keys and n not in flat:
                arr = np.asarray(get(key), dtype=float)
                if arr.shape[-1] == model.N_TERMS and arr.ndim in (2, 3):
                    _split(arr, flat, chains, (n,))
    if not flat:
        for key in ("chain", "samples", "posterior/chain", "posterior/samples"):
            if key in keys:
                arr = np.asarray(get(key), dtype=float)
                if arr.shape[-1] == len(model.TERM_NAMES) and arr.ndim in (2, 3):
                    _split(arr, flat, chains, model.COEFF_NAMES)
                    break
    return flat, chains


def load_posterior(path: str | os.PathLike[str]) -> Posterior | None:
    """Read posterior draws; None when the file is absent or of no known layout.

    Parameters
    ----------
    path : path
        HDF5 or ``.npz``.

    Returns
    -------
    Posterior or None
    """
    p = Path(path)
    if not p.is_file():
        return None
    if p.suffix == ".npz":
        with np.load(p) as z:
            flat, chains = _from_mapping(lambda k: z[k], set(z.files))
    else:
        import h5py

        try:
            with h5py.File(p, "r") as fh:
                keys: set[str] = set()
                fh.visititems(lambda name, obj: keys.add(name) if hasattr(obj, "shape") else None)
                flat, chains = _from_mapping(lambda k: fh[k][()], keys,
                                             lambda k: dict(fh[k].attrs))  # fmt: skip
        except OSError:
            return None
    if not flat:
        return None
    return Posterior(flat=flat, chains=chains, path=str(p))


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
