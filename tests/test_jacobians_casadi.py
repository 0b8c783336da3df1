"""calibfit's hand-written Jacobians against casadi's automatic differentiation.

The fits use exact analytic derivatives of the window model (calibfit.fit.fisher
for the 12 coefficient values, calibfit.fit.joint for the 48 thermal terms), in
numpy because that is what measured fastest. casadi (the project's chosen
tool for exact derivatives) builds the same model symbolically from the
seed's equations, independently of that code, and differentiates it: the two
must agree to rounding.
"""

from __future__ import annotations

import numpy as np
import pytest

from calibfit.core import model
from calibfit.fit.fisher import jacobian_known, jacobian_norm
from calibfit.fit.joint import WindowArrays, _powers, _residuals_known, _residuals_norm

ca = pytest.importorskip("casadi")


def _symbolic_window(known: bool):
    """casadi function (θ48, v, ΔT, B_D, g·r or g) → window residual, its Jacobian in θ."""
    th = ca.SX.sym("theta", 48)
    v, dt, bd = ca.SX.sym("v", 3), ca.SX.sym("dt"), ca.SX.sym("bd", 3)
    c = [th[4 * i] + dt * (th[4 * i + 1] + dt * (th[4 * i + 2] + dt * th[4 * i + 3]))
         for i in range(12)]  # the seed's cubic, Horner
    M = ca.vertcat(ca.horzcat(1, c[0], c[1]), ca.horzcat(c[2], 1, c[3]),
                   ca.horzcat(c[4], c[5], 1))
    S, B = ca.vertcat(c[6], c[7], c[8]), ca.vertcat(c[9], c[10], c[11])
    if known:
        gr = ca.SX.sym("gr", 3)
        res = v - (bd + B - S * ca.solve(M, gr))  # inverse model: V = B_D + B − S·M⁻¹·A
        extra = gr
    else:
        g = ca.SX.sym("g")
        res = ca.norm_2(ca.mtimes(M, (bd + B - v) / S)) - g  # A = M·diag(1/S)·(B_D+B−V)
        extra = g
    return ca.Function("w", [th, v, dt, bd, extra], [res, ca.jacobian(res, th)])


def _unit(rng: np.random.Generator) -> np.ndarray:
    terms = np.zeros((12, 4))
    terms[:6] = rng.normal(0, [5e-3, 2e-5, 1e-7, 1e-9], (6, 4))
    terms[6:9] = np.column_stack([rng.normal(-208.8, 3, 3), rng.normal(0, 0.03, 3),
                                  rng.normal(0, 1e-4, 3), rng.normal(0, 1e-6, 3)])
    terms[9:12] = rng.normal(0, [40, 0.2, 1e-3, 1e-5], (3, 4))
    return terms


@pytest.mark.parametrize("known", [True, False], ids=["known", "unknown"])
def test_joint_jacobian_matches_casadi(known: bool) -> None:
    rng = np.random.default_rng(11)
    terms = _unit(rng)
    W = 9
    dirs = rng.normal(size=(W, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    temps = rng.uniform(-40, 85, W)
    bd = np.full((W, 3), 32768.0)
    g = np.full(W, 9.80665)
    v = np.array([model.inverse(g[i] * dirs[i], terms, temps[i], bd[i]) for i in range(W)])
    v += rng.normal(0, 0.5, v.shape)
    d = WindowArrays(v=v, cov=np.tile(np.eye(3), (W, 1, 1)), dt=temps - 25.0, g=g, bd=bd)
    P = _powers(d.dt)
    f = _symbolic_window(known)
    theta = terms.reshape(-1)
    if known:
        gr = g[:, None] * dirs
        res, J = _residuals_known(theta, d, P, gr, np.tile(np.eye(3), (W, 1, 1)))
        res, J = res.reshape(W, 3), J.reshape(W, 3, 48)
    else:
        res, J = _residuals_norm(theta, d, P, np.ones(W))
    for i in range(W):
        extra = gr[i] if known else g[i]
        r_ca, j_ca = (np.array(x) for x in f(theta, v[i], d.dt[i], bd[i], extra))
        np.testing.assert_allclose(res[i], r_ca.reshape(res[i].shape), rtol=1e-9, atol=1e-9)
        scale = np.abs(j_ca).max()
        np.testing.assert_allclose(J[i], j_ca.reshape(J[i].shape), rtol=1e-8,
                                   atol=1e-11 * scale)


def test_fisher_jacobians_match_casadi() -> None:
    """calibfit.fit.fisher's 12-value Jacobians (the CRLB's) against casadi at ΔT = 0."""
    rng = np.random.default_rng(12)
    terms = _unit(rng)
    terms[:, 1:] = 0.0
    values = terms[:, 0]
    dirs = rng.normal(size=(6, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    gr = 9.80665 * dirs
    v = np.array([model.inverse(a, terms) for a in gr]) + rng.normal(0, 0.5, (6, 3))
    _, jk = jacobian_known(values, gr)
    _, jn, _ = jacobian_norm(values, v, np.zeros(3))
    fk, fn = _symbolic_window(True), _symbolic_window(False)
    c0 = np.arange(12) * 4  # the C0 columns
    for i in range(6):
        _, j_ca = fk(terms.reshape(-1), v[i], 0.0, np.zeros(3), gr[i])
        # the residual is v − pred, so its Jacobian is −d pred
        np.testing.assert_allclose(jk[i], -np.array(j_ca)[:, c0], rtol=1e-9, atol=1e-12)
        _, j_ca = fn(terms.reshape(-1), v[i], 0.0, np.zeros(3), 9.80665)
        np.testing.assert_allclose(jn[i], np.array(j_ca)[0, c0], rtol=1e-9, atol=1e-12)
