"""The χ² and F tail probabilities the fits need, from :mod:`scipy.special`.

``scipy.stats`` takes about a second to import; these are the regularised
incomplete gamma and beta functions its χ² and F distributions use, which
import in a third of that.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, TypeAlias

if TYPE_CHECKING:  # pragma: no cover
    import numpy as np
    from numpy.typing import NDArray

#: A number or an array of them (the functions broadcast like numpy ufuncs).
Real: TypeAlias = "float | NDArray[np.float64]"

__all__ = ["chi2_isf", "chi2_ppf", "chi2_sf", "f_ppf", "f_sf", "t_dof", "t_ppf"]


def chi2_sf(x: Real, dof: Real) -> Real:
    """``P(χ²(dof) > x)`` (``scipy.stats.chi2.sf``)."""
    from scipy import special  # heavy (~0.3 s): on the first test, not on import

    return special.gammaincc(0.5 * dof, 0.5 * x)


def chi2_isf(p: Real, dof: Real) -> Real:
    """``x`` with ``P(χ²(dof) > x) = p`` (``scipy.stats.chi2.isf``)."""
    from scipy import special  # heavy (~0.3 s): on the first test, not on import

    return 2.0 * special.gammainccinv(0.5 * dof, p)


def chi2_ppf(q: Real, dof: Real) -> Real:
    """``x`` with ``P(χ²(dof) ≤ x) = q`` (``scipy.stats.chi2.ppf``)."""
    from scipy import special  # heavy (~0.3 s): on the first test, not on import

    return 2.0 * special.gammaincinv(0.5 * dof, q)  # exact in the lower tail too


def f_sf(x: Real, dfn: Real, dfd: Real) -> Real:
    """``P(F(dfn, dfd) > x)`` (``scipy.stats.f.sf``)."""
    from scipy import special  # heavy (~0.3 s): on the first test, not on import

    return special.fdtrc(dfn, dfd, x)


def f_ppf(q: Real, dfn: Real, dfd: Real) -> Real:
    """``x`` with ``P(F(dfn, dfd) ≤ x) = q`` (``scipy.stats.f.ppf``)."""
    from scipy import special  # heavy (~0.3 s): on the first test, not on import

    return special.fdtri(dfn, dfd, q)


def t_dof(q: Real, x: Real) -> Real:
    """The degrees of freedom ``ν`` with ``P(t(ν) ≤ x) = q`` (the inverse of :func:`t_ppf` in ν)."""
    from scipy import special  # heavy (~0.3 s): on the first test, not on import

    return special.stdtridf(q, x)


def t_ppf(q: Real, dof: Real) -> Real:
    """``x`` with ``P(t(dof) ≤ x) = q`` (``scipy.stats.t.ppf``)."""
    from scipy import special  # heavy (~0.3 s): on the first test, not on import

    return special.stdtrit(dof, q)
