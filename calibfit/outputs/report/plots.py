"""Figures of the report (matplotlib, Agg), apart from the numbers they show.

Every function returns a :class:`matplotlib.figure.Figure` built with the
object-oriented API on an Agg canvas: no pyplot, no global figure state, so
a report never changes the backend of a notebook or a script. matplotlib is
imported inside the functions (``calibfit --help`` stays fast).
"""

from __future__ import annotations

import base64
import contextlib
import io
from collections.abc import Iterator, Mapping, Sequence
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from calibfit.core import model
from calibfit.outputs.report.tables import (
    Z95,
    WindowResidual,
    band_from_covariance,
    band_from_samples,
)

if TYPE_CHECKING:  # pragma: no cover
    from matplotlib.figure import Figure

    from calibfit.core.calibration import Calibration
    from calibfit.core.recording import Recording
    from calibfit.windows.static import StaticWindow

__all__ = [
    "corner_figure",
    "figure_png_base64",
    "residual_figure",
    "text_page",
    "thermal_figure",
    "thermal_residual_figure",
    "timeline_figure",
    "trace_figure",
]

AXIS_COLORS = ("#1f6fb4", "#d1495b", "#2e9b5f")
INK = "#222831"
MUTED = "#8a8f98"
BAND = "#9ec5e8"
LINE = "#1f4e79"
_STYLE = {
    "font.size": 9,
    "axes.titlesize": 10,
    "axes.labelsize": 9,
    "axes.edgecolor": "#b8bcc4",
    "axes.labelcolor": INK,
    "axes.titleweight": "bold",
    "axes.spines.top": False,
    "axes.spines.right": False,
    "axes.grid": True,
    "grid.color": "#e6e8ec",
    "grid.linewidth": 0.7,
    "xtick.color": "#555b66",
    "ytick.color": "#555b66",
    "legend.frameon": False,
    "legend.fontsize": 8,
    "figure.dpi": 100,
    "savefig.dpi": 110,
    "axes.formatter.useoffset": False,
    "axes.formatter.limits": (-3, 5),
}
#: Most samples drawn per recording in the timeline.
MAX_POINTS = 4000


@contextlib.contextmanager
def _style() -> Iterator[None]:
    import matplotlib  # matplotlib (~0.3 s) loads only when a figure is drawn

    with matplotlib.rc_context(_STYLE):
        yield


def _figure(width: float, height: float) -> Figure:
    # matplotlib (~0.3 s) loads only when a figure is drawn
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure  # matplotlib (~0.3 s) loads only when a figure is drawn

    fig = Figure(figsize=(width, height), layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def figure_png_base64(fig: Figure, dpi: int = 110) -> str:
    """The figure as a base64 PNG (for a ``data:image/png;base64,`` URI).

    Parameters
    ----------
    fig : Figure
    dpi : int

    Returns
    -------
    str
    """
    buf = io.BytesIO()
    with _style():
        fig.savefig(buf, format="png", dpi=dpi, facecolor="white", metadata={"Software": None})
    return base64.b64encode(buf.getvalue()).decode("ascii")


def timeline_figure(
    recordings: Sequence[Recording], windows: Sequence[StaticWindow], max_recordings: int = 8
) -> Figure:
    """Raw axes against time, one panel per recording, static windows shaded.

    Parameters
    ----------
    recordings : sequence of Recording
    windows : sequence of StaticWindow
        As found by :func:`calibfit.app.pipeline.collect_windows`.
    max_recordings : int
        Panels drawn at most (the first recordings).

    Returns
    -------
    Figure
    """
    recs = list(recordings)[:max_recordings]
    with _style():
        fig = _figure(10, 1.9 * len(recs) + 0.4)
        axes = fig.subplots(len(recs), 1, squeeze=False)[:, 0]
        for ax, rec in zip(axes, recs, strict=True):
            step = max(1, rec.n_samples // MAX_POINTS)
            t = rec.time[::step]
            for w in windows:
                if w.recording == rec.name and w.source == rec.source:
                    ax.axvspan(w.t_start, w.t_stop, color="#f3c969", alpha=0.35, lw=0)
            for j in range(3):
                ax.plot(t, rec.raw[::step, j], color=AXIS_COLORS[j], lw=0.8,
                        label=f"raw {'xyz'[j]}")  # fmt: skip
            ax.set_ylabel(rec.raw_units)
            n_win = sum(1 for w in windows if w.recording == rec.name and w.source == rec.source)
            ax.set_title(f"{rec.name}: {n_win} static window(s)", loc="left")
            if rec.temperature is not None and np.ptp(rec.temperature) > 0.5:
                tw = ax.twinx()
                tw.plot(t, rec.temperature[::step], color=MUTED, lw=1.0, ls="--")
                tw.set_ylabel("T (°C)", color=MUTED)
                tw.grid(False)
                tw.spines["right"].set_visible(True)
        axes[0].legend(loc="upper right", ncols=3)
        axes[-1].set_xlabel("time (s)")
    return fig


def residual_figure(residuals: Sequence[WindowResidual], title: str = "") -> Figure:
    """Norm residual per window (±1σ of the window noise) and, with a rig, reference residual.

    Parameters
    ----------
    residuals : sequence of WindowResidual
    title : str

    Returns
    -------
    Figure
    """
    res = list(residuals)
    unit = res[0].unit if res else "mg"
    x = np.arange(len(res))
    norm = np.array([r.norm_mg for r in res])
    sig = np.array([r.norm_sigma_mg for r in res])
    ref = np.array([r.reference_mg for r in res])
    temp = np.array([r.temperature_c for r in res])
    has_ref = bool(np.any(np.isfinite(ref)))
    colour_by_t = bool(np.all(np.isfinite(temp)) and np.ptp(temp) > 1.0) if res else False
    with _style():
        fig = _figure(10, 4.6 if has_ref else 2.8)
        axes = fig.subplots(2 if has_ref else 1, 1, squeeze=False, sharex=True)[:, 0]
        ax = axes[0]
        ax.axhline(0.0, color=MUTED, lw=0.8)
        ax.errorbar(x, norm, yerr=sig, fmt="none", ecolor="#c5c9d0", elinewidth=1.2)
        if colour_by_t:
            sc = ax.scatter(x, norm, c=temp, cmap="coolwarm", s=16, zorder=3)
            fig.colorbar(sc, ax=axes.tolist(), label="T (°C)", shrink=0.8)
        else:
            ax.scatter(x, norm, color=LINE, s=16, zorder=3)
        ax.set_ylabel(f"|A| − g  ({unit})" if unit == "mg" else f"norm residual ({unit})")
        ax.set_title(title or "Norm residual per static window (bars: ±1σ window noise)",
                     loc="left")  # fmt: skip
        if has_ref:
            ax2 = axes[1]
            kw = {"c": temp, "cmap": "coolwarm"} if colour_by_t else {"color": LINE}
            ax2.scatter(x, ref, s=16, zorder=3, **kw)
            ax2.set_ylabel(f"|A − g·r|  ({unit})" if unit == "mg"
                           else f"reference residual ({unit})")
            ax2.set_ylim(bottom=0)
            ax2.set_title("Reference residual per static window", loc="left")
        for a in axes:
            prev = None
            for i, r in enumerate(res):
                if prev is not None and r.recording != prev:
                    a.axvline(i - 0.5, color="#d0d3d9", lw=0.8, ls=":")
                prev = r.recording
        axes[-1].set_xlabel("static window (in time order, dotted lines separate recordings)")
    return fig


def _display(name: str, s0: float) -> tuple[float, float, str]:
    """(offset, factor, unit) to plot coefficient ``name`` in readable units."""
    if name.startswith("M_"):
        return 0.0, 1e3, "mrad"
    if name.startswith("S_"):
        return s0, 1e6 / abs(s0), "ppm of S(25 °C)"
    return 0.0, 1.0, ""


def thermal_figure(
    cal: Calibration,
    stage1: Mapping[str, tuple[NDArray, NDArray, NDArray]],
    posterior: Mapping[str, NDArray[np.float64]] | None = None,
) -> Figure:
    """Each coefficient against temperature: stage-1 points, fitted cubic, 95 % band.

    Misalignment in mrad, scale factors as the change from ``S(25 °C)`` in
    ppm, biases in raw units. The band comes from the posterior draws when
    given, else from the term covariance. Outside the fitted temperature range
    the background is grey.

    Parameters
    ----------
    cal : Calibration
    stage1 : mapping
        ``name -> (temperature_c, value, std)`` (may be empty).
    posterior : mapping, optional
        ``name -> (n, 4)`` draws.

    Returns
    -------
    Figure
    """
    lo_hi = cal.valid_temperature_c
    temps = [t for v in stage1.values() for t in v[0]]
    t_lo = min([*(temps or [0.0]), *((lo_hi[0],) if lo_hi else ())])
    t_hi = max([*(temps or [50.0]), *((lo_hi[1],) if lo_hi else ())])
    pad = max(2.0, 0.06 * (t_hi - t_lo))
    grid = np.linspace(t_lo - pad, t_hi + pad, 200)
    with _style():
        fig = _figure(10, 10.5)
        axes = fig.subplots(4, 3, sharex=True)
        for i, name in enumerate(model.COEFF_NAMES):
            ax = axes.flat[i]
            ax.set_title(name, loc="left")
            if cal.frame == "sensor-x-xy" and name in model.GAUGE_FIXED:
                ax.text(0.5, 0.5, "0 (fixed by the sensor-x-xy gauge)", ha="center",
                        va="center", transform=ax.transAxes, color=MUTED)  # fmt: skip
                continue
            off, fac, unit = _display(name, float(cal.terms[i, 0]))
            if name.startswith("B_"):
                unit = cal.raw_units
            if posterior is not None and name in posterior:
                _, low, high = band_from_samples(posterior[name], grid)
                centre = model.eval_cubic(cal.terms[i], grid)
                src = "posterior"
            else:
                centre, low, high = band_from_covariance(cal, name, grid)
                src = "covariance"
            ax.fill_between(grid, (low - off) * fac, (high - off) * fac, color=BAND, alpha=0.6,
                            lw=0, label=f"95 % band ({src})")  # fmt: skip
            ax.plot(grid, (centre - off) * fac, color=LINE, lw=1.4, label="fitted cubic")
            if name in stage1:
                t, v, s = stage1[name]
                ax.errorbar(t, (v - off) * fac, yerr=Z95 * np.nan_to_num(s) * fac, fmt="o",
                            ms=3.5, color=INK, ecolor=INK, elinewidth=0.9, capsize=2,
                            label="stage-1 (±1.96σ)")  # fmt: skip
            if lo_hi is not None:
                for a, b in ((grid[0], lo_hi[0]), (lo_hi[1], grid[-1])):
                    if b > a:
                        ax.axvspan(a, b, color="#eceef1", lw=0, zorder=0)
            ax.set_ylabel(unit)
        for ax in axes[-1]:
            ax.set_xlabel("T (°C)")
        handles, labels = axes.flat[-1].get_legend_handles_labels()
        if handles:
            fig.legend(handles, labels, loc="outside lower center", ncols=3)
    return fig


def corner_figure(draws: NDArray[np.float64], name: str, units: Sequence[str] = ()) -> Figure:
    """A corner plot of the 4 terms of one coefficient: histograms and pair densities.

    Parameters
    ----------
    draws : ndarray, shape (n, 4)
    name : str
    units : sequence of str
        Unit of each term, for the axis labels.

    Returns
    -------
    Figure
    """
    d = np.asarray(draws, dtype=float)
    free = [k for k in range(d.shape[1]) if np.ptp(d[:, k]) > 0]
    n = len(free)
    with _style():
        fig = _figure(1.75 * max(n, 1) + 0.6, 1.75 * max(n, 1) + 0.4)
        if n == 0:
            ax = fig.subplots()
            ax.text(0.5, 0.5, f"{name}: no free term", ha="center", va="center")
            return fig
        axes = fig.subplots(n, n, squeeze=False)
        for r in range(n):
            for c in range(n):
                ax = axes[r, c]
                x, y = d[:, free[c]], d[:, free[r]]
                if c > r:
                    ax.set_visible(False)
                    continue
                if r == c:
                    ax.hist(x, bins=40, color=BAND, edgecolor=LINE, linewidth=0.4)
                    q = np.quantile(x, [0.025, 0.5, 0.975])
                    for v, ls in zip(q, (":", "-", ":"), strict=True):
                        ax.axvline(v, color=LINE, lw=0.9, ls=ls)
                    ax.set_yticks([])
                    ax.grid(False)
                else:
                    ax.hist2d(x, y, bins=36, cmap="Blues", cmin=1)
                if r == n - 1:
                    u = units[free[c]] if len(units) > free[c] else ""
                    ax.set_xlabel(f"{name}.{free[c]}" + (f"\n{u}" if u else ""))
                else:
                    ax.set_xticklabels([])
                if c == 0 and r > 0:
                    ax.set_ylabel(f"{name}.{free[r]}")
                elif c > 0:
                    ax.set_yticklabels([])
                ax.tick_params(labelsize=7)
                for lab in ax.get_xticklabels():
                    lab.set_rotation(40)
        fig.suptitle(f"Posterior of {name}'s terms (lines: median and 95 % interval)",
                     x=0.02, ha="left", fontsize=10, fontweight="bold")  # fmt: skip
    return fig


def trace_figure(chain: NDArray[np.float64], name: str, max_walkers: int = 32) -> Figure:
    """Walker traces of one coefficient's terms (or the stored draws in their order).

    Parameters
    ----------
    chain : ndarray, shape (steps, walkers, 4)
        A chain; with one "walker" it is taken as the stored (thinned,
        flattened) draws.
    name : str
    max_walkers : int

    Returns
    -------
    Figure
    """
    ch = np.asarray(chain, dtype=float)[:, :max_walkers]
    free = [k for k in range(ch.shape[2]) if np.ptp(ch[..., k]) > 0]
    flat = ch.shape[1] == 1
    if flat and ch.shape[0] > 800:  # every draw would only blacken the panel
        ch = ch[:: ch.shape[0] // 800]
    with _style():
        fig = _figure(10, 0.85 * max(len(free), 1) + 0.6)
        axes = fig.subplots(max(len(free), 1), 1, squeeze=False, sharex=True)[:, 0]
        for ax, k in zip(axes, free, strict=False):
            ax.plot(ch[..., k], color=LINE, alpha=0.6 if flat else 0.25, lw=0.4)
            ax.set_ylabel(f"{name}.{k}")
        what = "stored draws, in order" if flat else f"{ch.shape[1]} walkers"
        axes[0].set_title(f"MCMC trace of {name} ({what})", loc="left")
        axes[-1].set_xlabel("draw" if flat else "step")
    return fig


def thermal_residual_figure(
    cal: Calibration,
    stage1: Mapping[str, tuple[NDArray, NDArray, NDArray]],
    posterior: Mapping[str, NDArray[np.float64]] | None = None,
) -> Figure:
    """Stage-1 values minus the fitted cubic, with the band's half-width around 0.

    Shows what :func:`thermal_figure` cannot when the temperature trend
    dwarfs the uncertainty (scale factors, biases): whether the cubic passes
    through the per-temperature fits within their error bars.

    Parameters
    ----------
    cal : Calibration
    stage1 : mapping
        ``name -> (temperature_c, value, std)``.
    posterior : mapping, optional
        ``name -> (n, 4)`` draws (for the band).

    Returns
    -------
    Figure
    """
    with _style():
        fig = _figure(10, 9.0)
        axes = fig.subplots(4, 3, sharex=True)
        for i, name in enumerate(model.COEFF_NAMES):
            ax = axes.flat[i]
            ax.set_title(name, loc="left")
            if name not in stage1 or (cal.frame == "sensor-x-xy" and name in model.GAUGE_FIXED):
                ax.text(0.5, 0.5, "—", ha="center", va="center", transform=ax.transAxes,
                        color=MUTED)  # fmt: skip
                continue
            _off, fac, unit = _display(name, float(cal.terms[i, 0]))
            unit = cal.raw_units if name.startswith("B_") else unit.replace(" of S(25 °C)", "")
            t, v, s = stage1[name]
            grid = np.linspace(float(np.min(t)), float(np.max(t)), 100)
            fitted = model.eval_cubic(cal.terms[i], grid)
            if posterior is not None and name in posterior:
                _, low, high = band_from_samples(posterior[name], grid)
            else:
                _, low, high = band_from_covariance(cal, name, grid)
            ax.fill_between(grid, (low - fitted) * fac, (high - fitted) * fac, color=BAND,
                            alpha=0.6, lw=0)  # fmt: skip
            ax.axhline(0.0, color=LINE, lw=1.0)
            ax.errorbar(t, (v - model.eval_cubic(cal.terms[i], t)) * fac,
                        yerr=Z95 * np.nan_to_num(s) * fac, fmt="o", ms=3.5, color=INK,
                        elinewidth=0.9, capsize=2)  # fmt: skip
            ax.set_ylabel(unit)
        for ax in axes[-1]:
            ax.set_xlabel("T (°C)")
    return fig


def text_page(text: str) -> Figure:
    """An A4 portrait page of monospaced text (the PDF's text part).

    Parameters
    ----------
    text : str

    Returns
    -------
    Figure
    """
    with _style():
        # matplotlib (~0.3 s) loads only when a figure is drawn
        from matplotlib.backends.backend_agg import FigureCanvasAgg

        # matplotlib (~0.3 s) loads only when a figure is drawn
        from matplotlib.figure import Figure

        fig = Figure(figsize=(8.27, 11.69))
        FigureCanvasAgg(fig)
        fig.text(0.06, 0.96, text, family="DejaVu Sans Mono", fontsize=7.2, va="top",
                 ha="left", color=INK)  # fmt: skip
    return fig
