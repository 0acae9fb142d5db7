"""fmukf.chi2 against scipy.stats.chi2 (the reference it replaces at start-up)."""

import numpy as np
from scipy.stats import chi2 as reference

from fmukf import chi2


def test_ppf_matches_scipy_stats_elementwise_and_broadcast():
    dof = np.array([1, 2, 2, 6, 6, 13, 0, np.nan, 2])
    for q in (0.025, 0.5, 0.975):
        np.testing.assert_allclose(chi2.ppf(q, dof), reference.ppf(q, dof), rtol=1e-14)
    np.testing.assert_allclose(chi2.ppf([0.025, 0.975], 6), reference.ppf([0.025, 0.975], 6),
                               rtol=1e-14)
    q = np.array([[0.025], [0.975]])
    np.testing.assert_allclose(chi2.ppf(q, dof), reference.ppf(q, dof), rtol=1e-14)
    assert chi2.ppf(0.975, 2) == reference.ppf(0.975, 2)
    assert isinstance(chi2.ppf(0.975, 2), float)
