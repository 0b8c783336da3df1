"""The Allan-deviation figure of ``calibfit noise --plot``: log-log, per axis, with the fit.

One panel per recording: each axis's overlapping ADEV with its 68 % interval
(error bars), the fitted model (solid), and each resolved term's own line
(dashed: slope −1 quantisation, −1/2 white, 0 bias instability, +1/2 random
walk, +1 ramp), with the optimal averaging time marked. Drawn on an Agg
canvas with the object-oriented API (no pyplot, no display), matplotlib
imported only here.
"""

from __future__ import annotations

import os
from collections.abc import Sequence

import numpy as np

from calibfit.core.noise_model import TERMS, avar_basis
from calibfit.io.atomic import atomic_path
from calibfit.windows.soak import RecordingNoise

__all__ = ["noise_figure", "write_noise_plot"]

AXIS_COLORS = ("#1f6fb4", "#d1495b", "#2e9b5f")
_LABEL_AT = {"quantization": 5, "white": 25, "bias_instability": 100, "random_walk": 175,
             "ramp": 190}
SYMBOL = {"quantization": "Q", "white": "N", "bias_instability": "B", "random_walk": "K",
          "ramp": "R"}


def noise_figure(results: Sequence[RecordingNoise]):  # -> matplotlib.figure.Figure
    """The figure (one panel per recording)."""
    # matplotlib (~0.3 s) loads only when a figure is drawn
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure  # matplotlib loads only when a figure is drawn

    n = max(1, len(results))
    fig = Figure(figsize=(7.0, 4.2 * n), layout="constrained")
    FigureCanvasAgg(fig)
    for k, r in enumerate(results):
        ax = fig.add_subplot(n, 1, k + 1)
        for j, (name, a) in enumerate(zip("xyz", r.axes, strict=True)):
            col = AXIS_COLORS[j]
            c = a.curve
            ax.errorbar(c.tau, c.adev, yerr=[c.adev - c.lo, c.hi - c.adev], fmt="o", ms=3,
                        color=col, lw=0.8, capsize=2, label=f"{name}: ADEV")
            grid = np.geomspace(c.tau[0], c.tau[-1], 200)
            ax.plot(grid, a.fitted_adev(grid), color=col, lw=1.2)
            basis = avar_basis(grid)
            values = a.terms.as_array()
            for i, term in enumerate(TERMS):
                if a.resolved[i]:
                    ax.plot(grid, np.sqrt(basis[:, i]) * values[i], color=col, lw=0.8, ls="--",
                            alpha=0.6)
                    mid = grid[_LABEL_AT[term]]
                    ax.annotate(SYMBOL[term], (mid, np.sqrt(avar_basis([mid])[0, i]) * values[i]),
                                color=col, fontsize=7)
            if a.optimal_tau_s is not None:
                ax.axvline(a.optimal_tau_s, color=col, lw=0.7, ls=":")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("averaging time τ [s]")
        ax.set_ylabel(f"Allan deviation [{r.units}]")
        ax.set_title(f"{r.name} ({r.sensor}, {r.window.duration_s:.0f} s, {r.stretch})")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=7, loc="lower left")
    return fig


def write_noise_plot(results: Sequence[RecordingNoise], path: str | os.PathLike[str]) -> None:
    """Write :func:`noise_figure` as a PNG, atomically."""
    fig = noise_figure(results)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=110, facecolor="white", metadata={"Software": None})
