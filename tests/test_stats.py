"""calibfit.core.stats (scipy.special) agrees with scipy.stats, which it replaces for speed."""

from __future__ import annotations

import numpy as np
from scipy import stats

from calibfit.core import stats as _stats


def test_tails_agree_with_scipy_stats() -> None:
    x = np.array([0.01, 0.5, 3.0, 17.0, 120.0])
    for dof in (1, 3, 9, 66, 400):
        np.testing.assert_allclose(_stats.chi2_sf(x, dof), stats.chi2.sf(x, dof), rtol=1e-10)
        p = np.array([1e-9, 1e-3, 0.05, 0.5, 0.99])
        np.testing.assert_allclose(_stats.chi2_isf(p, dof), stats.chi2.isf(p, dof), rtol=1e-9)
        np.testing.assert_allclose(_stats.chi2_ppf(p, dof), stats.chi2.ppf(p, dof), rtol=1e-9)
        np.testing.assert_allclose(_stats.f_sf(x, 3, dof), stats.f.sf(x, 3, dof), rtol=1e-9)
