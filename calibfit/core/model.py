"""The linear accelerometer model of the seed page, forward and inverse.

    A = M · diag(1/S) · (B_D + B − V)

``M`` is the misalignment matrix (unit diagonal, six free terms), ``S`` the
scale factors in raw units per m/s², ``B`` the biases in raw units, ``B_D`` a
fixed device offset and ``V`` the raw output. Each of the 12 fitted
coefficients is a cubic in ``ΔT = T − 25 °C``.

Coefficients travel as one array of shape ``(..., 12)`` in the order of
:data:`COEFF_NAMES`; their thermal polynomials as ``terms`` of shape
``(12, 4)`` (``C0, C1, C2, C3``).
"""

from __future__ import annotations

from typing import Final

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "COEFF_NAMES",
    "GAUGE_FIXED",
    "N_TERMS",
    "REFERENCE_TEMPERATURE_C",
    "TERM_NAMES",
    "coefficients_at",
    "eval_cubic",
    "forward",
    "identity_terms",
    "inverse",
    "k_from_ms",
    "ms_from_k",
    "pack",
    "unpack",
]

#: The 12 fitted coefficients, in the order every array of calibfit uses.
COEFF_NAMES: Final = (
    "M_XY", "M_XZ", "M_YX", "M_YZ", "M_ZX", "M_ZY",
    "S_X", "S_Y", "S_Z",
    "B_X", "B_Y", "B_Z",
)  # fmt: skip
#: Number of polynomial terms per coefficient (a cubic).
N_TERMS: Final = 4
#: The reference temperature of the thermal polynomials, °C.
REFERENCE_TEMPERATURE_C: Final = 25.0
#: Flattened term names ``NAME.k`` of the contract's covariance.
TERM_NAMES: Final = tuple(f"{n}.{k}" for n in COEFF_NAMES for k in range(N_TERMS))
#: Misalignment terms fixed to 0 in the ``sensor-x-xy`` gauge.
GAUGE_FIXED: Final = ("M_XY", "M_XZ", "M_YZ")

# (row, column) of each misalignment term in M
_M_INDEX: Final = ((0, 1), (0, 2), (1, 0), (1, 2), (2, 0), (2, 1))


def eval_cubic(terms: ArrayLike, temperature_c: ArrayLike) -> NDArray[np.float64]:
    """Evaluate ``C0 + C1·ΔT + C2·ΔT² + C3·ΔT³`` with ``ΔT = T − 25 °C``.

    Parameters
    ----------
    terms : array_like, shape (..., 4)
        Polynomial terms, constant first.
    temperature_c : array_like
        Temperatures in °C; broadcast against ``terms[..., 0]``.

    Returns
    -------
    ndarray
        The polynomial values (Horner's scheme).
    """
    t = np.asarray(terms, dtype=float)
    dt = np.asarray(temperature_c, dtype=float) - REFERENCE_TEMPERATURE_C
    return t[..., 0] + dt * (t[..., 1] + dt * (t[..., 2] + dt * t[..., 3]))


def coefficients_at(
    terms: ArrayLike, temperature_c: ArrayLike | None = None
) -> NDArray[np.float64]:
    """The 12 coefficient values at each temperature.

    Parameters
    ----------
    terms : array_like, shape (12, 4)
        Thermal polynomials in :data:`COEFF_NAMES` order.
    temperature_c : array_like or None
        Scalar or shape (N,). None means the reference temperature (25 °C).

    Returns
    -------
    ndarray, shape (12,) or (N, 12)
    """
    t = np.asarray(terms, dtype=float)
    if t.shape != (len(COEFF_NAMES), N_TERMS):
        raise ValueError(f"terms must have shape (12, 4), got {t.shape}")
    if temperature_c is None:
        return t[:, 0].copy()
    temp = np.asarray(temperature_c, dtype=float)
    return eval_cubic(t, temp[..., None])


def unpack(
    values: ArrayLike,
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Split coefficient values into ``M``, ``S`` and ``B``.

    Parameters
    ----------
    values : array_like, shape (..., 12)

    Returns
    -------
    M : ndarray, shape (..., 3, 3)
        Misalignment with unit diagonal.
    S : ndarray, shape (..., 3)
    B : ndarray, shape (..., 3)
    """
    v = np.asarray(values, dtype=float)
    if v.shape[-1] != len(COEFF_NAMES):
        raise ValueError(f"values must end in 12 coefficients, got shape {v.shape}")
    M = np.zeros((*v.shape[:-1], 3, 3))
    M[..., 0, 0] = M[..., 1, 1] = M[..., 2, 2] = 1.0
    for k, (i, j) in enumerate(_M_INDEX):
        M[..., i, j] = v[..., k]
    return M, v[..., 6:9].copy(), v[..., 9:12].copy()


def pack(M: ArrayLike, S: ArrayLike, B: ArrayLike) -> NDArray[np.float64]:
    """Join ``M`` (unit diagonal), ``S`` and ``B`` into coefficient values.

    Parameters
    ----------
    M : array_like, shape (..., 3, 3)
    S, B : array_like, shape (..., 3)

    Returns
    -------
    ndarray, shape (..., 12)
    """
    M = np.asarray(M, dtype=float)
    S = np.asarray(S, dtype=float)
    B = np.asarray(B, dtype=float)
    m = np.stack([M[..., i, j] for i, j in _M_INDEX], axis=-1)
    return np.concatenate([m, S, B], axis=-1)


def k_from_ms(M: ArrayLike, S: ArrayLike) -> NDArray[np.float64]:
    """``K = M · diag(1/S)``.

    Parameters
    ----------
    M : array_like, shape (..., 3, 3)
    S : array_like, shape (..., 3)

    Returns
    -------
    ndarray, shape (..., 3, 3)
    """
    return np.asarray(M, dtype=float) / np.asarray(S, dtype=float)[..., None, :]


def ms_from_k(K: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Exact inverse of :func:`k_from_ms`: ``S_j = 1/K_jj``, ``M[:, j] = K[:, j]·S_j``.

    Parameters
    ----------
    K : array_like, shape (..., 3, 3)

    Returns
    -------
    M : ndarray, shape (..., 3, 3)
    S : ndarray, shape (..., 3)
    """
    K = np.asarray(K, dtype=float)
    S = 1.0 / np.diagonal(K, axis1=-2, axis2=-1)
    M = K * S[..., None, :]
    idx = np.arange(3)
    M[..., idx, idx] = 1.0  # exactly, not 1 ± rounding
    return M, S


def _broadcast_bd(b_d: ArrayLike) -> NDArray[np.float64]:
    bd = np.asarray(b_d, dtype=float)
    if bd.ndim == 0:
        return np.full(3, float(bd))
    if bd.shape != (3,):
        raise ValueError(f"B_D must be a scalar or 3 values, got shape {bd.shape}")
    return bd


def forward(
    raw: ArrayLike,
    terms: ArrayLike,
    temperature_c: ArrayLike | None = None,
    b_d: ArrayLike = 0.0,
) -> NDArray[np.float64]:
    """Raw output to calibrated specific force: ``A = M·diag(1/S)·(B_D + B − V)``.

    Parameters
    ----------
    raw : array_like, shape (N, 3) or (3,)
        Raw output ``V``.
    terms : array_like, shape (12, 4)
        Thermal polynomials of the coefficients.
    temperature_c : array_like or None
        Scalar or one temperature per sample; None evaluates at 25 °C.
    b_d : float or array_like of 3
        Fixed device offset ``B_D``.

    Returns
    -------
    ndarray, same shape as ``raw``
        Specific force ``A`` in m/s².
    """
    V = np.asarray(raw, dtype=float)
    M, S, B = unpack(coefficients_at(terms, temperature_c))
    u = (_broadcast_bd(b_d) + B - V) / S
    return np.einsum("...ij,...j->...i", M, u)


def inverse(
    accel: ArrayLike,
    terms: ArrayLike,
    temperature_c: ArrayLike | None = None,
    b_d: ArrayLike = 0.0,
) -> NDArray[np.float64]:
    """Specific force to the raw output it produces: ``V = B_D + B − S·(M⁻¹·A)``.

    Parameters
    ----------
    accel : array_like, shape (N, 3) or (3,)
        Specific force ``A`` in m/s².
    terms, temperature_c, b_d
        As for :func:`forward`.

    Returns
    -------
    ndarray, same shape as ``accel``
        Raw output ``V``.
    """
    A = np.asarray(accel, dtype=float)
    M, S, B = unpack(coefficients_at(terms, temperature_c))
    u = np.linalg.solve(M, A[..., None])[..., 0]  # M broadcasts over samples
    return _broadcast_bd(b_d) + B - S * u


def identity_terms(scale: ArrayLike = 1.0, bias: ArrayLike = 0.0) -> NDArray[np.float64]:
    """Terms of an ideal sensor: no misalignment, given scale and bias, no tempco.

    Parameters
    ----------
    scale : float or array_like of 3
        Scale factors ``S``; note the contract's sign (a sensor whose raw
        output rises with specific force has ``S < 0``).
    bias : float or array_like of 3

    Returns
    -------
    ndarray, shape (12, 4)
    """
    terms = np.zeros((len(COEFF_NAMES), N_TERMS))
    terms[6:9, 0] = np.broadcast_to(np.asarray(scale, dtype=float), 3)
    terms[9:12, 0] = np.broadcast_to(np.asarray(bias, dtype=float), 3)
    return terms
