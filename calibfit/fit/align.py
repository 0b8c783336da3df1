"""A magnetometer referred to the accelerometer's frame by the dip-angle constraint.

The field-magnitude fit (the accelerometer's unknown-orientation fit with
``field_ut`` in place of ``g``) finds the magnetometer's ``K = M·diag(1/S)``
only up to a rotation: it returns ``K`` in its own ``sensor-x-xy`` frame.
Gravity fixes that rotation. At rest the angle between the specific force
``a`` (up) and the field ``m`` is the same in every static window (the
field's dip is a property of the site), so with ``â_i`` the accelerometer's
calibrated direction and ``m̂_i`` the magnetometer's in window ``i``, the
rotation ``R`` from the magnetometer's frame to the accelerometer's and the
constant ``c = cos(angle)`` satisfy

    â_iᵀ · R · m̂_i = c        for every window i.

:func:`fit_alignment` solves these for ``R`` (three angles) and ``c`` by
weighted Gauss–Newton, each residual weighted by its variance from the two
windows' noise; ``K' = R·K`` with the same ``B`` (:func:`aligned_values`,
:func:`aligned_terms` for thermal terms) is then the starting point of
:func:`refine_joint`, the maximum-likelihood fit of the magnetometer's terms
in the accelerometer's frame and the dip together, from two residuals per
window (the field's magnitude and the dip), whitened by their joint
covariance. Its uncertainty is the curvature of that fit (the accelerometer
directions held fixed); :mod:`calibfit.app.align` adds the accelerometer
calibration's own covariance through the solution's sensitivity to it. The
result is in frame ``accelerometer``, all six misalignments free.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from calibfit.core import model
from calibfit.core.errors import IdentifiabilityError

__all__ = [
    "Alignment",
    "JointData",
    "JointFit",
    "aligned_terms",
    "aligned_values",
    "fit_alignment",
    "joint_residuals",
    "model_magnitudes",
    "refine_joint",
    "unit_directions",
]

_MAX_ITER = 50
#: Gauss–Newton stops when every step is below this many of its parameter's standard deviations.
_STEP_SIGMAS = 1e-4


@dataclass(frozen=True)
class Alignment:
    """The rotation from the magnetometer's frame to the accelerometer's, and the dip.

    Attributes
    ----------
    rotvec : ndarray, shape (3,)
        ``R = exp([rotvec×])``, rad.
    cos_angle : float
        ``c``: the cosine of the angle between specific force and field.
    cov : ndarray, shape (4, 4)
        Covariance of ``(rotvec, c)`` from the window noise.
    residual_deg : ndarray, shape (W,)
        Per window, the angle between ``â`` and ``R·m̂`` minus the fitted angle, °.
    expected_deg : ndarray, shape (W,)
        The standard deviation of that residual the noise explains, °.
    """

    rotvec: NDArray[np.float64]
    cos_angle: float
    cov: NDArray[np.float64]
    residual_deg: NDArray[np.float64]
    expected_deg: NDArray[np.float64]

    @property
    def matrix(self) -> NDArray[np.float64]:
        """``R``, 3 × 3."""
        return Rotation.from_rotvec(self.rotvec).as_matrix()

    @property
    def dip_deg(self) -> float:
        """The field's inclination below the horizontal, ° (90° − the angle to 'down')."""
        return float(np.degrees(np.arcsin(np.clip(-self.cos_angle, -1.0, 1.0))))


def unit_directions(vectors: NDArray[np.float64], covs: NDArray[np.float64]
                    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Unit vectors of calibrated window means and their covariances (first order).

    Parameters
    ----------
    vectors : ndarray, shape (W, 3)
    covs : ndarray, shape (W, 3, 3)
        Covariance of each vector.

    Returns
    -------
    units, unit_covs : ndarray, shapes (W, 3), (W, 3, 3)
    """
    norms = np.linalg.norm(vectors, axis=1)
    u = vectors / norms[:, None]
    P = np.eye(3)[None] - np.einsum("wi,wj->wij", u, u)
    return u, np.einsum("wij,wjk,wlk->wil", P, covs, P) / norms[:, None, None] ** 2


def fit_alignment(a_hat: NDArray[np.float64], a_cov: NDArray[np.float64],
                  m_hat: NDArray[np.float64], m_cov: NDArray[np.float64], *,
                  where: Callable[[str], IdentifiabilityError] | None = None) -> Alignment:
    """Weighted Gauss–Newton for ``R`` and ``c`` in ``â_iᵀ·R·m̂_i = c``.

    Parameters
    ----------
    a_hat, m_hat : ndarray, shape (W, 3)
        Unit directions of specific force and field per window.
    a_cov, m_cov : ndarray, shape (W, 3, 3)
        Their covariances (:func:`unit_directions`).
    where : callable, optional
        ``where(message)`` builds the error for a design that cannot fix ``R``.

    Returns
    -------
    Alignment

    Raises
    ------
    IdentifiabilityError
        Fewer than 5 windows, or orientations that leave a rotation open.
    """
    fail = where or (lambda msg: IdentifiabilityError(msg))
    W = a_hat.shape[0]
    if W < 5:
        raise fail(f"aligning the magnetometer to the accelerometer needs at least 5 static "
                   f"windows seen by both (4 unknowns: 3 angles and the dip), got {W}")
    r = np.zeros(3)
    c = float(np.mean(np.einsum("wi,wi->w", a_hat, m_hat)))
    for _ in range(_MAX_ITER):
        R = Rotation.from_rotvec(r).as_matrix()
        rm = m_hat @ R.T
        res = np.einsum("wi,wi->w", a_hat, rm) - c
        # d(âᵀ·exp([δ×])·R·m̂)/dδ at δ = 0 is (R·m̂ × â)ᵀ: rotation applied on the left
        J = np.column_stack([np.cross(rm, a_hat), -np.ones(W)])
        var = (np.einsum("wi,wij,wj->w", rm, a_cov, rm)
               + np.einsum("wi,wij,wj->w", a_hat, R @ m_cov @ R.T, a_hat))
        w = 1.0 / np.maximum(var, 1e-300)
        A = J.T @ (J * w[:, None])
        if np.linalg.cond(A) > 1e12:
            raise fail("the static windows cannot fix the magnetometer's rotation to the "
                       "accelerometer: gravity and field directions do not vary enough "
                       "between them (tumble through more orientations)")
        step = np.linalg.solve(A, -J.T @ (w * res))
        r = (Rotation.from_rotvec(step[:3]) * Rotation.from_rotvec(r)).as_rotvec()
        c += step[3]
        if np.max(np.abs(step)) < 1e-12:
            break
    R = Rotation.from_rotvec(r).as_matrix()
    rm = m_hat @ R.T
    dots = np.clip(np.einsum("wi,wi->w", a_hat, rm), -1.0, 1.0)
    angle = np.degrees(np.arccos(dots)) - np.degrees(np.arccos(np.clip(c, -1, 1)))
    sin_angle = np.sqrt(np.maximum(1 - dots**2, 1e-300))
    return Alignment(rotvec=r, cos_angle=float(c), cov=np.linalg.inv(A), residual_deg=angle,
                     expected_deg=np.degrees(np.sqrt(var) / sin_angle))


def aligned_values(values: NDArray[np.float64], rotvec: NDArray[np.float64]
                   ) -> NDArray[np.float64]:
    """The 12 coefficient values of ``K' = R·K``, ``B' = B`` (frame of ``R``'s target).

    Parameters
    ----------
    values : ndarray, shape (12,)
        In the magnetometer's own frame.
    rotvec : ndarray, shape (3,)

    Returns
    -------
    ndarray, shape (12,)
    """
    M, S, B = model.unpack(values)
    K = Rotation.from_rotvec(rotvec).as_matrix() @ model.k_from_ms(M, S)
    M2, S2 = model.ms_from_k(K)
    return model.pack(M2, S2, B)


@dataclass(frozen=True)
class JointFit:
    """The magnetometer's terms and the dip, fitted jointly in the accelerometer's frame.

    Attributes
    ----------
    terms : ndarray, shape (12, 4)
        Thermal polynomial terms (constant fits: only column 0 non-zero).
    free : ndarray of bool, shape (12, 4)
        Which terms were fitted.
    cos_angle : float
        ``c``, the cosine of the angle between specific force and field.
    cov : ndarray, shape (F + 1, F + 1)
        Covariance of the ``F`` free terms (row-major over ``terms[free]``)
        and ``c``, from the window noise (accelerometer directions fixed).
    chi2 : float
        Sum of squared whitened residuals (2 per window).
    norm_residual : ndarray, shape (W,)
        ``|m_i| − F`` per window, in the field's units.
    dip_residual_deg : ndarray, shape (W,)
        Angle between ``â_i`` and ``m_i`` minus the fitted angle, °.
    jacobian : ndarray, shape (2W, F + 1)
        Of the whitened residuals with respect to the free terms and ``c``,
        at the solution (for the sensitivity to the accelerometer's terms).
    """

    terms: NDArray[np.float64]
    free: NDArray[np.bool_]
    cos_angle: float
    cov: NDArray[np.float64]
    chi2: float
    norm_residual: NDArray[np.float64]
    dip_residual_deg: NDArray[np.float64]
    jacobian: NDArray[np.float64]

    @property
    def values(self) -> NDArray[np.float64]:
        """The 12 constant terms (``C0``)."""
        return self.terms[:, 0].copy()

    @property
    def dip_deg(self) -> float:
        """The field's inclination below the horizontal, °."""
        return float(np.degrees(np.arcsin(np.clip(-self.cos_angle, -1.0, 1.0))))


@dataclass(frozen=True)
class JointData:
    """What the joint fit sees of each window: the raw magnetometer mean, the gravity direction.

    Attributes
    ----------
    means, covs : ndarray, shapes (W, 3), (W, 3, 3)
        Raw window means of the magnetometer and their covariances.
    temperatures : ndarray, shape (W,) or None
        Window temperatures, °C (None: 25 °C).
    b_d : ndarray, shape (3,)
    field : float
        The field's magnitude ``F``.
    a_hat, a_cov : ndarray
        Accelerometer directions and their covariances (:func:`unit_directions`).
    """

    means: NDArray[np.float64]
    covs: NDArray[np.float64]
    temperatures: NDArray[np.float64] | None
    b_d: NDArray[np.float64]
    field: float
    a_hat: NDArray[np.float64]
    a_cov: NDArray[np.float64]


def _joint_residuals(terms: NDArray[np.float64], c: float, d: JointData
                     ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Whitened (norm, dip) residuals per window, flattened; ``|m| − F``; ``â·m̂``."""
    M, S, B = model.unpack(model.coefficients_at(terms, d.temperatures))
    K = model.k_from_ms(M, S)
    K = np.broadcast_to(K, (d.means.shape[0], 3, 3))
    m = np.einsum("wij,wj->wi", K, d.b_d + B - d.means)
    norm = np.linalg.norm(m, axis=1)
    u = m / norm[:, None]
    dot = np.einsum("wi,wi->w", d.a_hat, u)
    r = np.column_stack([norm - d.field, dot - c])
    # per window: d|m| = uᵀ·δm, d(â·u) = (P·â)ᵀ·δm / |m| + uᵀ·δâ
    cov_m = np.einsum("wij,wjk,wlk->wil", K, d.covs, K)
    p_a = (d.a_hat - dot[:, None] * u) / norm[:, None]
    g = np.stack([u, p_a], axis=1)  # (W, 2, 3)
    cov_r = np.einsum("wai,wij,wbj->wab", g, cov_m, g)
    cov_r[:, 1, 1] += np.einsum("wi,wij,wj->w", u, d.a_cov, u)
    L = np.linalg.cholesky(cov_r)
    white = np.linalg.solve(L, r[..., None])[..., 0]
    return white.ravel(), r[:, 0], dot


def refine_joint(terms0: NDArray[np.float64], free: NDArray[np.bool_], cos0: float,
                 data: JointData) -> JointFit:
    """Maximum likelihood of the magnetometer's terms and the dip from magnitude and dip together.

    Each window ``i`` gives two residuals: the field's magnitude ``|m_i| − F``
    and the dip ``â_iᵀ·m_i/|m_i| − c``, with ``m_i = K(T_i)·(B_D + B(T_i) − V̄_i)``,
    whitened by their joint covariance from the magnetometer's window noise
    and the accelerometer direction's. The dip is one constant for every
    window (a property of the site). Gauss–Newton from ``terms0`` (the
    magnitude fit rotated by :func:`fit_alignment`).

    Parameters
    ----------
    terms0 : ndarray, shape (12, 4)
    free : ndarray of bool, shape (12, 4)
        The terms to fit (the others stay as in ``terms0``).
    cos0 : float
    data : JointData

    Returns
    -------
    JointFit
    """
    terms = np.array(terms0, dtype=float)
    mag = model_magnitudes(terms[:, 0])
    span = 1.0 if data.temperatures is None else max(
        float(np.max(np.abs(data.temperatures - model.REFERENCE_TEMPERATURE_C))), 1.0)
    scale_terms = mag[:, None] / span ** np.arange(4)[None, :]
    scale = np.append(scale_terms[free], 1e-3)

    def unpacked(theta: NDArray[np.float64]) -> tuple[NDArray[np.float64], float]:
        t = terms.copy()
        t[free] = theta[:-1]
        return t, float(theta[-1])

    def jac(theta: NDArray[np.float64], size: int) -> NDArray[np.float64]:
        J = np.empty((size, theta.size))
        for k in range(theta.size):
            h = 1e-6 * scale[k]
            up, dn = theta.copy(), theta.copy()
            up[k] += h
            dn[k] -= h
            J[:, k] = (_joint_residuals(*unpacked(up), data)[0]
                       - _joint_residuals(*unpacked(dn), data)[0]) / (2 * h)
        return J

    theta = np.append(terms[free], cos0)
    for _ in range(_MAX_ITER):
        r, _, _ = _joint_residuals(*unpacked(theta), data)
        J = jac(theta, r.size)
        Js = J * scale  # in units of scale: well conditioned
        step_s = np.linalg.lstsq(Js, -r, rcond=None)[0]
        theta = theta + step_s * scale
        sigma_s = np.sqrt(np.diag(np.linalg.pinv(Js.T @ Js)))
        if np.all(np.abs(step_s) < _STEP_SIGMAS * sigma_s):  # the step is noise-small
            break
    t, c = unpacked(theta)
    r, norm_res, dot = _joint_residuals(t, c, data)
    J = jac(theta, r.size)
    Js = J * scale
    cov = np.linalg.inv(Js.T @ Js) * np.outer(scale, scale)
    angle = np.degrees(np.arccos(np.clip(dot, -1, 1))) - np.degrees(np.arccos(c))
    return JointFit(terms=t, free=np.array(free), cos_angle=c, cov=cov, chi2=float(r @ r),
                    norm_residual=norm_res, dip_residual_deg=angle, jacobian=J)


def joint_residuals(fit: JointFit, data: JointData) -> NDArray[np.float64]:
    """The whitened residuals of ``fit`` on ``data`` (other accelerometer directions, say).

    Parameters
    ----------
    fit : JointFit
    data : JointData

    Returns
    -------
    ndarray, shape (2W,)
    """
    return _joint_residuals(fit.terms, fit.cos_angle, data)[0]


def model_magnitudes(values: NDArray[np.float64]) -> NDArray[np.float64]:
    """Typical sizes of the 12 coefficients (1e-2 for M, ``|S|``, ``|S|·10`` for B): step scales."""
    s = float(np.mean(np.abs(values[6:9])))
    return np.concatenate([np.full(6, 1e-2), np.full(3, s), np.full(3, 10.0 * s)])


def aligned_terms(terms: NDArray[np.float64], rotvec: NDArray[np.float64],
                  temperature_range: tuple[float, float] | None, order: int
                  ) -> NDArray[np.float64]:
    """Thermal terms of ``R·K(T)`` as cubics (least squares at Chebyshev nodes of the range).

    ``R·M(T)·diag(1/S(T))`` is not exactly a cubic in ``M'`` and ``S'``; at
    calibration sizes (misalignments of 10⁻², tempcos of 10⁻⁴/°C) the
    difference is ~10⁻¹² relative. It only seeds :func:`refine_joint`, which
    then fits the terms themselves.

    Parameters
    ----------
    terms : ndarray, shape (12, 4)
    rotvec : ndarray, shape (3,)
    temperature_range : (float, float) or None
    order : int
        Highest power kept (0 … 3).

    Returns
    -------
    ndarray, shape (12, 4)
    """
    out = np.zeros_like(terms)
    if order == 0 or temperature_range is None:
        out[:, 0] = aligned_values(model.coefficients_at(terms, None), rotvec)
        return out
    lo, hi = temperature_range
    k = np.arange(2 * order + 3)
    nodes = (lo + hi) / 2 + (hi - lo) / 2 * np.cos(np.pi * (k + 0.5) / k.size)
    vals = np.array([aligned_values(v, rotvec) for v in model.coefficients_at(terms, nodes)])
    dt = nodes - model.REFERENCE_TEMPERATURE_C
    X = dt[:, None] ** np.arange(order + 1)[None, :]
    coef = np.linalg.lstsq(X, vals, rcond=None)[0]  # (order + 1, 12)
    out[:, : order + 1] = coef.T
    return out
