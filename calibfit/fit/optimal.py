"""Optimal designs with casadi/IPOPT: pose directions, hold shares and plateau temperatures.

The tumble's information at the nominal coefficients (see
:mod:`calibfit.fit.experiment`) is written as a casadi expression of the
pose angles and hold shares, so IPOPT gets exact first and second
derivatives. The hold shares ``w`` sum to one: with white noise the
information of a total averaging time ``T`` is ``T`` times that of the
shares, so the shape of the design and its length separate.

Criteria (the parameters scaled to unit magnitudes, as the fit scales them):

- ``"d"``: maximise ``log det F`` (D-optimal);
- ``"targets"``: minimise the largest ``var_i / target_i²`` over the
  targeted coefficients (the total time needed to meet every target), with a
  small ``log det`` term that keeps the untargeted ones determined.

Both are solved from several random starts; the best local optimum wins.
Discrete rigs (a list of allowed poses such as the 26 faces, edges and
corners) take the continuous optimum, snap it to the nearest allowed poses,
then exchange poses one at a time while the criterion improves (Fedorov's
exchange), and re-optimise the shares. The plateaus of a thermal plan
maximise ``log det`` of the cubic's moment matrix over the range.

casadi is imported at module level: the command line imports this module
only inside ``calibfit plan``'s ``run``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import casadi as ca
import numpy as np
from numpy.typing import NDArray

from calibfit.core import model

__all__ = ["Criterion", "Shape", "design_poses", "exchange", "optimal_plateaus", "score"]

_F = NDArray[np.float64]
_M_INDEX = ((0, 1), (0, 2), (1, 0), (1, 2), (2, 0), (2, 1))
_IPOPT = {"ipopt.print_level": 0, "print_time": 0, "ipopt.sb": "yes",
          "ipopt.max_iter": 400, "ipopt.tol": 1e-10,
          "show_eval_warnings": False}  # a trial step outside the domain: IPOPT backtracks


@dataclass(frozen=True)
class Criterion:
    """What "best" means for a tumble design.

    Attributes
    ----------
    kind : {'d', 'targets'}
    known : bool
        Known orientation (12 coefficients) or unknown (9).
    white : ndarray, shape (3,)
        White noise per axis, raw·√s.
    scale : float
        Nominal ``|S|``, raw units per m/s².
    g : float
        Gravity, m/s².
    targets : ndarray, shape (12,)
        Target std of each coefficient in scaled units (M as is, S relative,
        B over ``scale·g``); ``inf`` for an untargeted one. Used by ``'targets'``.
    """

    kind: str
    known: bool
    white: _F
    scale: float
    g: float
    targets: _F

    @property
    def free(self) -> list[int]:
        """Indices of the fitted coefficients."""
        return [i for i, n in enumerate(model.COEFF_NAMES)
                if self.known or n not in model.GAUGE_FIXED]


@dataclass(frozen=True)
class Shape:
    """A design's shape: directions and hold shares (summing to one).

    Attributes
    ----------
    directions : ndarray, shape (P, 3)
    shares : ndarray, shape (P,)
    value : float
        The criterion (lower is better): ``−log det`` or the largest
        ``var·T/target²``, i.e. the total averaging time in seconds that
        meets every target.
    starts : int
        Local optima tried.
    """

    directions: _F
    shares: _F
    value: float
    starts: int


def _info(c: Criterion, u: ca.SX | _F, w: ca.SX | _F, lib=ca) -> ca.SX:
    """Scaled information of unit-time hold shares ``w`` at directions ``u`` (P, 3)."""
    free = c.free
    n = len(free)
    s, g = c.scale, c.g
    F = lib.SX.zeros(n, n) if lib is ca else np.zeros((n, n))
    P = len(w)
    for p in range(P):
        up = [u[p, 0], u[p, 1], u[p, 2]]
        rows = []
        if c.known:
            for j in range(3):  # axis j's mean: B_j − S_j·(M⁻¹·g·u)_j, scaled parameters
                r = [0.0] * 12
                for k, (a, b) in enumerate(_M_INDEX):
                    if a == j:
                        r[k] = -g * up[b] * s  # ∂/∂M_jb at M = I, S = −s (raw rises)
                r[6 + j] = -g * up[j] * s  # ∂/∂S_j = −g·u_j, times the magnitude |S|
                r[9 + j] = s * g
                rows.append(([r[i] for i in free], 1.0 / c.white[j] ** 2))
        else:  # the norm |K·(B − v)|: one equation, variance uᵀK·Σ·Kᵀu
            r = [0.0] * 12
            for k, (a, b) in enumerate(_M_INDEX):
                if a > b:
                    r[k] = g * up[a] * up[b]
            for j in range(3):
                r[6 + j] = g * up[j] ** 2  # (∂/∂S_j = g·u_j²/|S|)·|S|
                r[9 + j] = -g * up[j]  # (∂/∂B_j = −u_j/|S|)·|S|·g
            var = sum(up[j] ** 2 * c.white[j] ** 2 for j in range(3)) / s**2
            rows.append(([r[i] for i in free], 1.0 / var))
        for r, wt in rows:
            for i in range(n):
                if isinstance(r[i], float) and r[i] == 0.0:
                    continue
                for k in range(n):
                    if isinstance(r[k], float) and r[k] == 0.0:
                        continue
                    F[i, k] += w[p] * wt * r[i] * r[k]
    return F


def _chol_terms(F: ca.SX, n: int) -> tuple[ca.SX, list[list[ca.SX]]]:
    """``log det F`` and the inverse Cholesky factor (rows), symbolically."""
    L = [[ca.SX(0) for _ in range(n)] for _ in range(n)]
    logdet = ca.SX(0)
    for j in range(n):
        d = F[j, j] - sum((L[j][k] ** 2 for k in range(j)), ca.SX(0))
        L[j][j] = ca.sqrt(d)
        logdet += 2 * ca.log(L[j][j])
        for i in range(j + 1, n):
            L[i][j] = (F[i, j] - sum((L[i][k] * L[j][k] for k in range(j)), ca.SX(0))) / L[j][j]
    Linv = [[ca.SX(0) for _ in range(n)] for _ in range(n)]
    for i in range(n):
        Linv[i][i] = 1 / L[i][i]
        for j in range(i):
            Linv[i][j] = -sum((L[i][k] * Linv[k][j] for k in range(j, i)), ca.SX(0)) / L[i][i]
    return logdet, Linv


def _objective(c: Criterion, F: ca.SX, t: ca.SX | None) -> tuple[ca.SX, list[ca.SX]]:
    n = len(c.free)
    logdet, Linv = _chol_terms(F, n)
    if c.kind == "d":
        return -logdet, []
    cons = []
    tg = c.targets[c.free]
    for i in range(n):
        if np.isfinite(tg[i]):
            var_i = sum((Linv[k][i] ** 2 for k in range(i, n)), ca.SX(0))  # (F⁻¹)_ii
            cons.append(var_i / tg[i] ** 2 - t)
    return ca.log(t) - 1e-3 * logdet / n, cons


def score(c: Criterion, directions: _F, shares: _F) -> float:
    """The criterion of a design (lower is better), evaluated in numpy."""
    F = _info(c, np.asarray(directions, float), np.asarray(shares, float), lib=np)
    ev = np.linalg.eigvalsh(F)
    if ev[0] <= 1e-12 * ev[-1]:
        return np.inf
    if c.kind == "d":
        return -float(np.sum(np.log(ev)))
    var = np.diag(np.linalg.inv(F))
    tg = c.targets[c.free]
    on = np.isfinite(tg)
    return float(np.max(var[on] / tg[on] ** 2))


def _unit(az: ca.SX, el: ca.SX) -> ca.SX:
    return ca.horzcat(ca.cos(el) * ca.cos(az), ca.cos(el) * ca.sin(az), ca.sin(el))


def _angles(d: _F) -> tuple[_F, _F]:
    d = d / np.linalg.norm(d, axis=1, keepdims=True)
    return np.arctan2(d[:, 1], d[:, 0]), np.arcsin(np.clip(d[:, 2], -1, 1))


def _solve(c: Criterion, P: int, *, x0_dirs: _F | None, fixed: _F | None,
           bounds: tuple[float, float, float, float], min_share: float,
           w0: _F | None = None) -> tuple[_F, _F, float]:
    """One IPOPT run: free directions (angles) unless ``fixed``, shares always free."""
    w = ca.SX.sym("w", P)
    xs, lbx, ubx, x0 = [w], [min_share] * P, [1.0] * P, list(np.full(P, 1.0 / P) if w0 is None
                                                            else w0)
    if fixed is None:
        az, el = ca.SX.sym("az", P), ca.SX.sym("el", P)
        u = ca.vertcat(*[_unit(az[p], el[p]) for p in range(P)])
        a0, e0 = _angles(x0_dirs)
        xs += [az, el]
        lbx += [bounds[0]] * P + [bounds[2]] * P
        ubx += [bounds[1]] * P + [bounds[3]] * P
        x0 += list(np.clip(a0, bounds[0], bounds[1])) + list(np.clip(e0, bounds[2], bounds[3]))
    else:
        u = ca.DM(fixed)
    t = None
    if c.kind == "targets":
        t = ca.SX.sym("t")
        xs.append(t)
        lbx.append(1e-12)
        ubx.append(np.inf)
        start = score(c, np.asarray(x0_dirs if fixed is None else fixed, float),
                      np.full(P, 1.0 / P) if w0 is None else np.asarray(w0, float))
        x0.append(start * 1.01 if np.isfinite(start) else 1e6)
    F = _info(c, u, [w[p] for p in range(P)])
    f, cons = _objective(c, F, t)
    g = ca.vertcat(ca.sum1(w), *cons)
    lbg = [1.0] + [-np.inf] * len(cons)
    ubg = [1.0] + [0.0] * len(cons)
    solver = ca.nlpsol("plan", "ipopt", {"x": ca.vertcat(*xs), "f": f, "g": g}, _IPOPT)
    try:
        sol = solver(x0=x0, lbx=lbx, ubx=ubx, lbg=lbg, ubg=ubg)
    except RuntimeError:
        return np.zeros((P, 3)), np.full(P, 1.0 / P), np.inf
    x = np.asarray(sol["x"]).ravel()
    shares = np.clip(x[:P], 0, None)
    shares /= shares.sum()
    if fixed is None:
        dirs = np.asarray(ca.DM(ca.Function("u", [az, el], [u])(x[P:2 * P], x[2 * P:3 * P])))
    else:
        dirs = np.asarray(fixed, float)
    return dirs, shares, score(c, dirs, shares)


def _random_dirs(rng: np.random.Generator, P: int, bounds: tuple[float, float, float, float]):
    az = rng.uniform(bounds[0], bounds[1], P)
    el = np.arcsin(rng.uniform(np.sin(bounds[2]), np.sin(bounds[3]), P))
    return np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], axis=1)


def design_poses(c: Criterion, P: int, rng: np.random.Generator, *, starts: int = 6,
                 bounds: tuple[float, float, float, float] = (-np.pi, np.pi, -np.pi / 2,
                                                              np.pi / 2),
                 allowed: _F | None = None, min_share: float | None = None) -> Shape:
    """The best design of ``P`` poses from several starts.

    Parameters
    ----------
    c : Criterion
    P : int
        Number of poses.
    rng : numpy.random.Generator
        Draws the starts.
    starts : int
        Random starts for IPOPT.
    bounds : tuple of 4 floats
        Azimuth and elevation ranges of the up-direction, radians
        (``u = [cos el·cos az, cos el·sin az, sin el]``).
    allowed : ndarray, shape (A, 3), optional
        A discrete rig: the poses it can take (continuous optimum, then
        :func:`exchange`).
    min_share : float, optional
        Smallest hold share of a pose (default a quarter of an equal share).

    Returns
    -------
    Shape
    """
    lo = 0.25 / P if min_share is None else min_share
    best: tuple[_F, _F, float] | None = None
    d_opt = Criterion("d", c.known, c.white, c.scale, c.g, c.targets)
    for _ in range(starts):
        x0 = _random_dirs(rng, P, bounds)
        if c.kind == "targets":  # from a D-optimal design: the target problem has poorer starts
            x0 = _solve(d_opt, P, x0_dirs=x0, fixed=None, bounds=bounds, min_share=lo)[0]
        got = _solve(c, P, x0_dirs=x0, fixed=None, bounds=bounds, min_share=lo)
        if best is None or got[2] < best[2]:
            best = got
    assert best is not None
    dirs, shares, value = best
    if allowed is not None:
        dirs = exchange(c, dirs, shares, np.asarray(allowed, float))
        dirs, shares, value = _solve(c, P, x0_dirs=None, fixed=dirs, bounds=bounds,
                                     min_share=lo, w0=shares)
    return Shape(dirs, shares, value, starts)


def exchange(c: Criterion, dirs: _F, shares: _F, allowed: _F, max_rounds: int = 50) -> _F:
    """Snap directions to the nearest allowed poses, then exchange while the criterion improves.

    Returns
    -------
    ndarray, shape (P, 3)
        Rows of ``allowed`` (a pose may recur: a revisit).
    """
    a = allowed / np.linalg.norm(allowed, axis=1, keepdims=True)
    pick = np.argmax(dirs @ a.T, axis=1)
    current = score(c, a[pick], shares)
    for _ in range(max_rounds):
        improved = False
        for p in range(len(pick)):
            for k in range(len(a)):
                if k == pick[p]:
                    continue
                trial = pick.copy()
                trial[p] = k
                s = score(c, a[trial], shares)
                if s < current and (np.isinf(current) or current - s > 1e-12 * abs(current)):
                    pick, current, improved = trial, s, True
        if not improved:
            break
    return a[pick]


def optimal_plateaus(n: int, low_c: float, high_c: float, rng: np.random.Generator,
                     starts: int = 6) -> tuple[float, ...]:
    """``n`` plateau temperatures maximising ``log det`` of the cubic's moment matrix.

    Equal tumbles at every plateau. For ``n = 4`` this is the Lobatto set
    (the ends and ``±1/√5`` of the half range), which also minimises the
    largest variance of ``C(T)`` over the range (Kiefer–Wolfowitz).

    Returns
    -------
    tuple of float
        Sorted, °C, the two ends of the range included.
    """
    if n < 4:
        raise ValueError(f"a cubic in ΔT needs at least 4 plateaus, got {n}")
    x = ca.SX.sym("x", n)
    t = ca.horzcat(ca.DM.ones(n), x, x**2, x**3)
    M = t.T @ t
    logdet, _ = _chol_terms(M, 4)
    solver = ca.nlpsol("plateaus", "ipopt", {"x": x, "f": -logdet}, _IPOPT)
    best, best_f = None, np.inf
    for _ in range(starts):
        x0 = np.sort(rng.uniform(-1, 1, n))
        x0[0], x0[-1] = -1.0, 1.0
        try:
            sol = solver(x0=x0, lbx=-1.0, ubx=1.0)
        except RuntimeError:
            continue
        f = float(sol["f"])
        if np.isfinite(f) and f < best_f:
            best, best_f = np.sort(np.asarray(sol["x"]).ravel()), f
    if best is None:
        raise ValueError("plateau optimisation failed from every start")
    mid, half = (high_c + low_c) / 2, (high_c - low_c) / 2
    return tuple(float(np.round(mid + half * v, 2)) for v in best)


def uniform_plateaus(n: int, low_c: float, high_c: float) -> tuple[float, ...]:
    """``n`` equally spaced plateaus over the range (the usual procedure)."""
    return tuple(float(v) for v in np.round(np.linspace(low_c, high_c, n), 2))


def chebyshev_plateaus(n: int, low_c: float, high_c: float) -> tuple[float, ...]:
    """``n`` Chebyshev–Lobatto plateaus ``cos(kπ/(n−1))`` over the range."""
    mid, half = (high_c + low_c) / 2, (high_c - low_c) / 2
    v = -np.cos(np.pi * np.arange(n) / (n - 1))
    return tuple(float(x) for x in np.round(mid + half * v, 2))


def faces26() -> _F:
    """The 26 rig poses: 6 faces, 12 edges, 8 corners (unit vectors)."""
    out = [np.array(v, float) for v in np.ndindex(3, 3, 3)]
    vecs = np.array([v - 1 for v in out if np.any(v != 1)], float)
    return vecs / np.linalg.norm(vecs, axis=1, keepdims=True)


def families_targets(targets: dict[str, float], scale: float, g: float) -> _F:
    """Scaled target std of each of the 12 coefficients from family targets.

    ``targets``: family → value in its unit (S ppm, B mg, M mrad); a missing
    family is untargeted (``inf``).
    """
    out = np.full(12, np.inf)
    for i, name in enumerate(model.COEFF_NAMES):
        v = targets.get(name[0])
        if v is None:
            continue
        out[i] = {"S": v * 1e-6, "B": v * 1e-3 * 9.80665 / g, "M": v * 1e-3}[name[0]]
    return out


def equal_shape(c: Criterion, directions: Sequence[Sequence[float]]) -> Shape:
    """A standard procedure as a shape: the given poses, equal holds."""
    d = np.asarray(directions, float)
    shares = np.full(d.shape[0], 1.0 / d.shape[0])
    return Shape(d, shares, score(c, d, shares), 0)
