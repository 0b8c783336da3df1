"""Outlier windows of a tumble fit: studentized deleted residuals behind a χ² gate.

While the fit fails its χ² test (p below ``chi2_p_warn``), the window with the
largest studentized residual is refitted out (:func:`deleted_test`): it is
dropped when its deleted residual is significant both against its own noise
(χ²) and against the others' scatter (F), at ``outlier_alpha`` divided by the
number of windows (Bonferroni). When leaving out another significant window
would make the rest fit as well (:func:`rivals`), the design cannot tell which
window is wrong and none is dropped. At most ``max_outlier_fraction`` of the
windows are dropped.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from calibfit.core import stats
from calibfit.core.errors import IdentifiabilityError
from calibfit.core.options import TumbleOptions
from calibfit.fit.design import Design
from calibfit.fit.solve import Solution, solve
from calibfit.fit.window_model import evaluate, information, invertible, residuals
from calibfit.windows.static import StaticWindow

__all__ = ["Deletion", "Pruned", "deleted_test", "drop_outliers", "rivals", "studentized"]

_F = NDArray[np.float64]


@dataclass(frozen=True)
class Deletion:
    """The test of one window against the fit of the others.

    Attributes
    ----------
    rest : Solution
        The fit without the window.
    stat : float
        Its studentized deleted residual, ``dᵀ·P⁻¹·d`` (χ²(q) when it fits).
    q : int
        Equations per window.
    p_value : float
        The larger of the χ² and F p-values.
    drop : bool
        Both p-values below ``outlier_alpha / W``.
    """

    rest: Solution
    stat: float
    q: int
    p_value: float
    drop: bool


@dataclass(frozen=True)
class Pruned:
    """The fit after outlier windows were dropped.

    Attributes
    ----------
    solution : Solution
        The fit of the windows kept.
    dropped : tuple of StaticWindow
    notes : tuple of str
        Messages for the drops (and for a window that could not be blamed);
        the caller warns with them.
    """

    solution: Solution
    dropped: tuple[StaticWindow, ...]
    notes: tuple[str, ...]


def studentized(design: Design, values: _F, dvec: _F) -> tuple[_F, NDArray[np.int64]]:
    """Studentized residual of every window at the full fit (one-step deletion).

    With whitened residual ``e_w`` and leverage block ``H_w = J_w·F⁻¹·J_wᵀ``,
    ``t_w = e_wᵀ·(I − H_w)⁺·e_w`` equals the deleted residual's
    ``dᵀ·(Σ_w + J_w·Cov₍₋w₎·J_wᵀ)⁻¹·d`` of the linearised model: χ²(rank) for a
    window that fits. Returns (t, rank); rank 0: the window is not testable
    (the others cannot predict it).
    """
    e, J, _ = evaluate(design, values, dvec)
    free = design.free
    Jf = J[:, :, free]
    mag = design.scales(values)[free]
    Fs = np.einsum("wqp,wqr->pr", Jf * mag, Jf * mag)
    Finv = np.linalg.pinv(Fs, rcond=1e-13)
    n = len(design.windows)
    t = np.zeros(n)
    rank = np.zeros(n, dtype=int)
    for w in range(n):
        Jw = Jf[w] * mag
        R = np.eye(Jw.shape[0]) - Jw @ Finv @ Jw.T
        ev, V = np.linalg.eigh(0.5 * (R + R.T))
        ok = ev > 1e-8
        rank[w] = int(ok.sum())
        z = V[:, ok].T @ e[w]
        t[w] = float(np.sum(z**2 / ev[ok]))
    return t, rank


def _refit_without(sol: Solution, i: int) -> Solution | None:
    """The fit of every window but ``i``, started at ``sol``; None when it cannot be fitted."""
    rest = sol.design.without(i)
    if rest.dof < 1:
        return None
    try:
        rest.check()
    except IdentifiabilityError:
        return None
    d0 = np.zeros(rest.drift.n) if rest.drift.n else None
    return solve(rest, sol.values, d0)


def rivals(sol: Solution, opts: TumbleOptions, worst: int, z: _F,
           rank: NDArray[np.int64], t: _F) -> list[int]:
    """Other windows whose deletion also leaves a rest that passes the χ² test.

    A bump can be indistinguishable from one on another pose (six faces: the
    ±x faces alone share S_X and B_X); then no window can be blamed. Only
    windows that are themselves significant are tried (the ten largest).
    """
    W = len(sol.design.windows)
    lim = stats.chi2_isf(opts.outlier_alpha / W, np.maximum(rank, 1))
    order = [int(i) for i in np.argsort(-z) if i != worst and rank[i] > 0 and t[i] > lim[i]]
    out = []
    for i in order[:10]:
        rest = _refit_without(sol, i)
        if rest is None:
            continue
        _, _, chi = residuals(rest.design, rest.values, rest.drift)
        if stats.chi2_sf(float(chi.sum()), rest.design.dof) >= opts.chi2_p_warn:
            out.append(i)
    return out


def deleted_test(sol: Solution, opts: TumbleOptions, worst: int) -> Deletion | None:
    """Refit without ``windows[worst]`` and test it against the others' prediction.

    Returns None when the rest cannot be fitted (not identifiable, no degree
    of freedom, or a singular information).
    """
    rest = _refit_without(sol, worst)
    if rest is None:
        return None
    d2 = rest.design
    Fs, free, mag, _ = information(d2, rest.values, rest.drift)
    if not invertible(Fs):
        return None
    cov = np.linalg.inv(Fs) * np.outer(mag, mag)
    # the deleted window, predicted by the fit of the others (its drift term from them)
    one = Design((sol.design.windows[worst],), d2.known, d2.drift, d2.field)
    e, J, _ = evaluate(one, rest.values, rest.drift)
    q = d2.q
    Jw = J[0][:, free]
    Pw = np.eye(q) + Jw @ cov @ Jw.T  # Σ_w + J_w·Cov₍₋w₎·J_wᵀ, whitened
    stat = float(e[0] @ np.linalg.solve(Pw, e[0]))
    _, _, chi_rest = residuals(d2, rest.values, rest.drift)
    s2 = float(chi_rest.sum()) / d2.dof  # the others' own scatter (1 when they fit)
    W = len(sol.design.windows)
    p_chi = float(stats.chi2_sf(stat, q))
    p_f = float(stats.f_sf(stat / q / max(s2, 1e-300), q, d2.dof))
    drop = p_chi < opts.outlier_alpha / W and p_f < opts.outlier_alpha / W
    return Deletion(rest, stat, q, max(p_chi, p_f), drop)


def _fails_chi2(sol: Solution, chi: _F, opts: TumbleOptions) -> bool:
    dof = sol.design.dof
    return dof > 0 and stats.chi2_sf(float(chi.sum()), dof) < opts.chi2_p_warn


def _worst(sol: Solution) -> tuple[int, _F, NDArray[np.int64], _F]:
    """The window with the largest studentized residual, as a normal deviate (and the rest)."""
    t, rank = studentized(sol.design, sol.values, sol.drift)
    k = np.maximum(rank, 1)  # Wilson–Hilferty: χ²(k) as a normal deviate, no underflow
    z = ((t / k) ** (1 / 3) - (1 - 2 / (9 * k))) / np.sqrt(2 / (9 * k))
    worst = int(np.argmax(np.where(rank > 0, z, -np.inf)))
    return worst, z, rank, t


def _where(w: StaticWindow) -> str:
    return f"{w.source + ': ' if w.source else ''}recording '{w.recording}'"


def _undecided(first: StaticWindow, windows: tuple[StaticWindow, ...], blamed: list[int]) -> str:
    names = ", ".join(f"label {windows[i].label} (samples {windows[i].start}–{windows[i].stop})"
                      for i in blamed)
    return (f"{_where(first)}: one static window does not fit, but the design cannot tell "
            f"which: leaving out any of {names} makes the rest fit; none dropped "
            "(a pose's own axis is shared with its opposite face: add poses)")


#: What a dropped window most likely met, by the sensor's reference field.
_CAUSES = {"magnetic field": "the field disturbed near this hold: steel, a magnet or a current "
                             "nearby?", "angular rate": "the table's rate not what "
                             "rate_reference says, or not yet constant?"}


def _dropped(w: StaticWindow, test: Deletion, field: str = "gravity") -> str:
    cause = _CAUSES.get(field, "bumped or moved during the hold?")
    return (
        f"{_where(w)}: window "
        f"samples {w.start}–{w.stop} (label {w.label}) dropped as an outlier: its studentized "
        f"deleted residual is {np.sqrt(test.stat):.0f}σ (χ²({test.q}) = {test.stat:.3g} against "
        f"the fit of the other windows, p = {test.p_value:.1e}; {cause})"
    )


def drop_outliers(sol: Solution, opts: TumbleOptions) -> Pruned:
    """Drop clear outlier windows while the fit fails its χ² test.

    Parameters
    ----------
    sol : Solution
        The fit of every window.
    opts : TumbleOptions
        ``drop_outliers``, ``max_outlier_fraction``, ``outlier_alpha``, ``chi2_p_warn``.

    Returns
    -------
    Pruned
    """
    notes: list[str] = []
    dropped: list[StaticWindow] = []
    first = sol.design.windows[0]  # messages name the fit's first recording
    max_drop = max(1, int(np.floor(opts.max_outlier_fraction * len(sol.design.windows))))
    _, _, chi = residuals(sol.design, sol.values, sol.drift)
    while opts.drop_outliers and len(dropped) < max_drop and _fails_chi2(sol, chi, opts):
        worst, z, rank, t = _worst(sol)
        if rank[worst] == 0:
            break
        test = deleted_test(sol, opts, worst)
        if test is None or not test.drop:
            break
        blamed = rivals(sol, opts, worst, z, rank, t)
        if blamed:
            notes.append(_undecided(first, sol.design.windows, [worst, *blamed]))
            break
        w = sol.design.windows[worst]
        notes.append(_dropped(w, test, sol.design.field.name))
        dropped.append(w)
        sol = test.rest
        _, _, chi = residuals(sol.design, sol.values, sol.drift)
    return Pruned(sol, tuple(dropped), tuple(notes))
