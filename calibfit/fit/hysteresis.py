"""Heating against cooling: the branch test of a thermal fit, per estimate.

:func:`branch_check` labels every window used by a thermal fit heating or
cooling (:func:`calibfit.fit.thermal_check.branches`) and tests whether a
bias offset between the branches explains the residuals
(:func:`calibfit.fit.thermal_check.hysteresis_test`), on the model the fit
chose:

- joint fit: every window against the 48-term model;
- two-stage fit: each stage-1 temperature group against its own tumble fit
  (a group that pools a heating and a cooling visit of one temperature);
- bias-only and soak-only fits: the soak windows against a polynomial per axis.

Each is an F test (the χ² the branch offset explains against the χ² left,
:func:`~calibfit.fit.thermal_check.hysteresis_test`), so a model error that
is not tied to the branches does not make it fire. A group or
fit is flagged when its p-value is below ``chi2_p_warn`` divided by the
number of tests (Bonferroni).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from calibfit.core import model
from calibfit.core.gravity import MG
from calibfit.core.options import TumbleOptions
from calibfit.fit.design import Design
from calibfit.fit.joint import linearised as joint_linearised
from calibfit.fit.polynomial import powers
from calibfit.fit.thermal_check import Hysteresis, branches, hysteresis_test
from calibfit.fit.thermal_result import ThermalFit
from calibfit.fit.tumble import TumbleFit
from calibfit.fit.tumble_scatter import linearised
from calibfit.windows.static import StaticWindow

__all__ = ["BranchCheck", "branch_check"]

_F = NDArray[np.float64]


@dataclass(frozen=True)
class BranchCheck:
    """The outcome of the heating/cooling test of one thermal fit.

    Attributes
    ----------
    tests : list of dict
        One row per test: where, ``h_mg`` (the branch difference in specific
        force), the F statistic, p-value, windows per branch.
    notes : tuple of str
        Warnings for the flagged tests.
    found : tuple of Hysteresis
        The tests themselves (their offsets ``h`` and covariances), in the
        order of ``tests``.
    finding : str
        What the flagged tests found, without the advice ("" when none is):
        the head of the warning, for :mod:`calibfit.fit.hysteresis_model`.
    """

    tests: list[dict[str, Any]]
    notes: tuple[str, ...]
    found: tuple[Hysteresis, ...] = ()
    finding: str = ""

    @property
    def flagged(self) -> bool:
        """Whether a test rejected equal branches."""
        return bool(self.notes)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready ``fit.thermal_check.branches``."""
        return {"tests": self.tests, "flagged": len(self.notes)}


def _mg(h: _F, values: _F) -> float:
    """``|K·h|`` in mg: a raw bias offset as specific force."""
    M, S, _ = model.unpack(values)
    return float(np.linalg.norm(model.k_from_ms(M, S) @ h) / MG)


def _tumble(fit: TumbleFit, b: _F) -> Hysteresis | None:
    known = fit.frame == "reference"
    design = Design.of(fit.windows, known, fit.bias_drift, fit.sensor.field)
    drift = np.zeros(design.drift.n) if fit.drift is None else np.ravel(fit.drift)
    e, J, V, _, _ = linearised(design, fit.values, drift)
    cols = [design.free.index(9 + j) for j in range(3)]
    # a norm residual |A| − g grows where the raw output falls: its bias columns are the
    # negative of the raw prediction's, so that h is the raw output's offset either way
    return hysteresis_test(e, V, J, J[:, :, cols] if known else -J[:, :, cols], b)


def _soak(ws: Sequence[StaticWindow], fit: ThermalFit, b: _F) -> Hysteresis | None:
    """Soak windows (raw, three axes) against a polynomial per axis of the fit's orders."""
    dt = np.array([w.temperature_c for w in ws]) - model.REFERENCE_TEMPERATURE_C
    orders = [max(fit.orders[9 + j], 0) for j in range(3)]
    blocks = [powers(dt, k) for k in orders]
    W, P = len(ws), sum(x.shape[1] for x in blocks)
    J = np.zeros((W, 3, P))
    col = 0
    for j, X in enumerate(blocks):
        J[:, j, col : col + X.shape[1]] = X
        col += X.shape[1]
    V = np.array([w.cov_mean for w in ws])
    y = np.array([w.mean for w in ws])
    Vi = np.linalg.inv(V)
    A = np.einsum("wip,wij,wjq->pq", J, Vi, J)
    beta = np.linalg.solve(A, np.einsum("wip,wij,wj->p", J, Vi, y))
    e = y - np.einsum("wip,p->wi", J, beta)
    return hysteresis_test(e, V, J, np.broadcast_to(np.eye(3), (W, 3, 3)), b)


def _row(where: str, hy: Hysteresis, h_mg: float) -> dict[str, Any]:
    return {"where": where, "h_mg": h_mg, "F": hy.chi2, "p_value": hy.p_value,
            "n_heating": hy.n_heating, "n_cooling": hy.n_cooling}


def branch_check(fit: ThermalFit, tumble: TumbleOptions, *, where: str = "") -> BranchCheck:
    """Test a thermal fit's windows for a difference between heating and cooling.

    Parameters
    ----------
    fit : ThermalFit
    tumble : TumbleOptions
        ``chi2_p_warn`` (the level, Bonferroni over the tests) and ``extra_scatter``.
    where : str
        Prefix of the messages (file and recording).

    Returns
    -------
    BranchCheck
    """
    used = fit.windows_used
    b_all = branches(used)
    pos = {id(w): i for i, w in enumerate(used)}
    found: list[tuple[str, Hysteresis, float]] = []
    if fit.joint is not None:
        e, V, J, dB = joint_linearised(fit.joint, noise=True)
        b = np.array([b_all[pos[id(w)]] for w in used])
        # the joint's Jacobians are of its residuals (the observation less the prediction,
        # or |A| − g): −dB is the prediction's, so that h is the raw output's offset
        hy = hysteresis_test(e, V, J, -dB, b)
        mid = model.coefficients_at(fit.terms, model.REFERENCE_TEMPERATURE_C)
        if hy is not None:
            found.append(("the joint thermal fit", hy, _mg(hy.h, mid)))
    elif "bias_only" in fit.extra or "soak" in fit.extra:  # a soak, with or without a base
        base = set(map(id, fit.stage1[0].windows)) if fit.stage1 else set()
        soak = [w for w in used if id(w) not in base]
        b = np.array([b_all[pos[id(w)]] for w in soak])
        hy = _soak(soak, fit, b) if soak else None
        if hy is not None:
            mid = model.coefficients_at(fit.terms, model.REFERENCE_TEMPERATURE_C)
            found.append(("the soak", hy, _mg(hy.h, mid)))
    else:
        for f in fit.stage1:
            b = np.array([b_all[pos[id(w)]] for w in f.windows])
            hy = _tumble(f, b)
            if hy is not None:
                found.append((f"the group at {f.temperature_c:.1f} °C", hy, _mg(hy.h, f.values)))
    level = tumble.chi2_p_warn / max(len(found), 1)
    flagged = [(n, hy, h) for n, hy, h in found if hy.p_value < level]
    notes: tuple[str, ...] = ()
    finding = ""
    if flagged:
        inflated = ("the extra scatter carries it into the uncertainty (fit.extra_scatter)"
                    if tumble.extra_scatter != "off" else
                    "with --extra-scatter off the uncertainty does not include it")
        hs = [h for _n, _hy, h in flagged]
        size = f"{hs[0]:.3g}" if len(hs) == 1 else f"{min(hs):.3g}–{max(hs):.3g}"
        names = (flagged[0][0] if len(flagged) == 1 else
                 f"{len(flagged)} of {len(found)} tested groups ("
                 + ", ".join(n.removeprefix("the group at ") for n, _hy, _h in flagged) + ")")
        p = max(hy.p_value for _n, hy, _h in flagged)
        finding = (f"{where}thermal-model check: in {names} the heating and cooling branches "
                   f"differ by {size} mg (p ≤ {p:.1e}): thermal hysteresis, or a temperature "
                   "reading that lags the sensor")
        notes = (f"{finding}; one model cannot follow both branches, {inflated}",)
    return BranchCheck([_row(n, hy, h) for n, hy, h in found], notes,
                       tuple(hy for _n, hy, _h in found), finding)
