"""The Allan-deviation figure of a noise file (``calibfit noise --plot``, the report's section).

One panel per recording: each axis's overlapping ADEV with its 68 % interval
(error bars), the fitted model (solid), and each resolved term's own line
(dashed: slope −1 quantisation, −1/2 white, 0 bias instability, +1/2 random
walk, +1 ramp), with the optimal averaging time marked (dotted). Drawn from
the noise object alone (schema ``calibfit-noise/1``), so the figure of a
file read back is the figure its run drew. Agg canvas, object-oriented API
(no pyplot, no display); matplotlib is imported only here.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from typing import Any

import numpy as np

from calibfit.core.noise_model import TERMS, avar_basis
from calibfit.io.atomic import atomic_path

__all__ = ["noise_figure", "write_noise_plot"]

AXIS_COLORS = ("#1f6fb4", "#d1495b", "#2e9b5f")
SYMBOL = {"quantization": "Q", "white": "N", "bias_instability": "B", "random_walk": "K",
          "ramp": "R"}
#: Where along the τ grid (of 200 points) each term's label sits.
_LABEL_AT = {"quantization": 5, "white": 25, "bias_instability": 100, "random_walk": 175,
             "ramp": 190}


def _panel(ax: Any, name: str, rec: Mapping[str, Any]) -> None:
    for j, (axis, a) in enumerate(rec["axes"].items()):
        col = AXIS_COLORS[j % 3]
        c = a["adev"]
        tau, dev = np.asarray(c["tau_s"]), np.asarray(c["adev"])
        lo, hi = np.asarray(c["lo"]), np.asarray(c["hi"])
        ax.errorbar(tau, dev, yerr=[dev - lo, hi - dev], fmt="o", ms=3, color=col, lw=0.8,
                    capsize=2, label=f"{axis}: ADEV")
        grid = np.geomspace(tau[0], tau[-1], 200)
        values = np.array([a["terms"][t]["value"] for t in TERMS])
        basis = avar_basis(grid)
        ax.plot(grid, np.sqrt(basis @ values**2), color=col, lw=1.2)
        for i, term in enumerate(TERMS):
            if a["terms"][term]["resolved"]:
                line = np.sqrt(basis[:, i]) * values[i]
                ax.plot(grid, line, color=col, lw=0.8, ls="--", alpha=0.6)
                k = _LABEL_AT[term]
                ax.annotate(SYMBOL[term], (grid[k], line[k]), color=col, fontsize=7)
        if a.get("optimal_tau_s") is not None:
            ax.axvline(a["optimal_tau_s"], color=col, lw=0.7, ls=":")
    st = rec.get("stretch", {})
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("averaging time τ [s]")
    ax.set_ylabel(f"Allan deviation [{rec.get('units', 'raw')}]")
    ax.set_title(f"{name} ({rec.get('sensor', '')}, {st.get('duration_s', float('nan')):.0f} s, "
                 f"{st.get('how', '')})")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7, loc="lower left")


def noise_figure(doc: Mapping[str, Any]):  # -> matplotlib.figure.Figure
    """The figure of a noise object (one panel per recording)."""
    # matplotlib (~0.3 s) loads only when a figure is drawn
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure  # matplotlib loads only when a figure is drawn

    recs = doc["recordings"]
    n = max(1, len(recs))
    fig = Figure(figsize=(7.0, 4.2 * n), layout="constrained")
    FigureCanvasAgg(fig)
    for k, (name, rec) in enumerate(recs.items()):
        _panel(fig.add_subplot(n, 1, k + 1), name, rec)
    return fig


def write_noise_plot(doc: Mapping[str, Any], path: str | os.PathLike[str]) -> None:
    """Write :func:`noise_figure` as a PNG, atomically."""
    fig = noise_figure(doc)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=110, facecolor="white", metadata={"Software": None})
