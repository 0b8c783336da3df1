"""CSV: one row per coefficient and polynomial term, with a 95 % interval.

Columns: ``name, term, value, std, lower_95, upper_95, interval, units``.
``term`` is the power ``k`` of ``ΔT = T − 25 °C``. The interval is the
posterior's 2.5 % and 97.5 % quantiles when the file's ``fit`` carries them
(``interval = mcmc-quantiles``), else the normal approximation
``value ± 1.96·std`` (``interval = normal``). Quantiles are read from
``fit["mcmc"]["quantiles"]`` or ``fit["quantiles"]`` in any of the forms
``{"NAME.k": [q2.5, q97.5]}``, ``{"NAME": [[q2.5, q97.5] × 4]}`` or
``{"2.5": {"NAME": [4 values]}, "97.5": {...}}``.

Cells go through :func:`calibfit.io.safe_text.csv_cell`: a ``units`` cell
built from a hostile ``raw_units`` such as ``=HYPERLINK(...)`` is written
``'=HYPERLINK(...)``, never as a formula.
"""

from __future__ import annotations

import csv
import io
from collections.abc import Mapping
from typing import Any

import numpy as np

from calibfit.core import model
from calibfit.core.calibration import Calibration
from calibfit.io.safe_text import csv_row
from calibfit.outputs.export import _common as c

NAME = "csv"
SUFFIX = ".csv"
SUMMARY = "CSV table: every term with std and 95 % interval (normal or MCMC quantiles), units"
OPTIONS: frozenset[str] = frozenset()
LOSSY = False
DRIVER_UNITS = False

COLUMNS = ("name", "term", "value", "std", "lower_95", "upper_95", "interval", "units")
Z95 = 1.959963984540054


def units(name: str, k: int, raw_units: str, units_out: str = "m/s^2") -> str:
    """Units of term ``k`` of coefficient ``name`` (``S`` per output unit: m/s², rad/s, uT)."""
    base = {"M": "1", "S": f"{raw_units}/({units_out})", "B": raw_units}[name[0]]
    if k == 0:
        return base
    return f"{base}/degC" if k == 1 else f"{base}/degC^{k}"


def _pair(v: Any) -> tuple[float, float] | None:
    if isinstance(v, list | tuple) and len(v) == 2 and all(isinstance(x, int | float) for x in v):
        return float(v[0]), float(v[1])
    return None


def quantiles(fit: Mapping[str, Any]) -> np.ndarray | None:
    """(12, 4, 2) posterior 2.5 %/97.5 % quantiles from ``fit``, or None."""
    q = None
    if isinstance(fit.get("mcmc"), Mapping):
        q = fit["mcmc"].get("quantiles")
    if q is None:
        q = fit.get("quantiles")
    if not isinstance(q, Mapping):
        return None
    out = np.full((12, 4, 2), np.nan)
    lo_key = next((k for k in q if str(k).strip("q%") in ("2.5", "0.025")), None)
    hi_key = next((k for k in q if str(k).strip("q%") in ("97.5", "0.975")), None)
    for i, name in enumerate(model.COEFF_NAMES):
        for k in range(4):
            if lo_key is not None and hi_key is not None:
                try:
                    out[i, k] = (float(q[lo_key][name][k]), float(q[hi_key][name][k]))
                except (KeyError, IndexError, TypeError, ValueError):
                    return None
                continue
            p = _pair(q.get(f"{name}.{k}"))
            if p is None and isinstance(q.get(name), list) and len(q[name]) == 4:
                p = _pair(q[name][k])
            if p is None:
                return None
            out[i, k] = p
    return out if np.all(np.isfinite(out)) else None


def render(cal: Calibration, opts: c.ExportOptions) -> tuple[str, list[str], tuple[str, ...]]:
    """The CSV text."""
    q = quantiles(cal.fit)
    method = "normal" if q is None else "mcmc-quantiles"
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(COLUMNS)
    for i, name in enumerate(model.COEFF_NAMES):
        for k in range(model.N_TERMS):
            v, s = float(cal.terms[i, k]), float(cal.std[i, k])
            lo, hi = (v - Z95 * s, v + Z95 * s) if q is None else (q[i, k, 0], q[i, k, 1])
            w.writerow(csv_row([name, k, v, s, float(lo), float(hi), method,
                                units(name, k, cal.raw_units, cal.units_out)]))
    return buf.getvalue(), [], ()


def parse(text: str) -> list[dict[str, str]]:
    """The rows of a CSV export."""
    rows = list(csv.DictReader(io.StringIO(text)))
    if not rows or tuple(rows[0]) != COLUMNS:
        raise ValueError("not a calibfit CSV export")
    return rows
