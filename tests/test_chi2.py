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


def test_table_holds_scipys_numbers_and_is_used_only_where_it_applies():
    from scipy.special import gammaincinv

    table = np.load(chi2.TABLE_PATH)
    assert table.shape == (len(chi2.TABLE_Q), chi2.TABLE_DOF)
    # SciPy's numbers (bit for bit with the SciPy that wrote them; another release may
    # differ in the last bits, hence the tolerance; regenerate the table where this fails)
    np.testing.assert_allclose(table, chi2.tabulate(), rtol=1e-13, atol=0)
    k = np.arange(1, chi2.TABLE_DOF + 1)
    for q in chi2.TABLE_Q:
        np.testing.assert_allclose(chi2.ppf(q, k), 2.0 * gammaincinv(k / 2.0, q), rtol=1e-13)
        np.testing.assert_array_equal(chi2.ppf(q, k), table[chi2.TABLE_Q.index(q)])
    # beyond the table (larger dof, another q, a fraction, 0): SciPy, the same formula
    for q, dof in ((0.975, chi2.TABLE_DOF + 1), (0.5, 6), (0.975, 2.5), (0.025, 0)):
        expected = 2.0 * gammaincinv(dof / 2.0, q)
        np.testing.assert_array_equal(chi2.ppf(q, dof), expected)
    mixed = chi2.ppf([0.025, 0.975], [6, 3 * chi2.TABLE_DOF])
    np.testing.assert_array_equal(mixed, 2.0 * gammaincinv(np.array([6, 3 * chi2.TABLE_DOF]) / 2.0,
                                                            [0.025, 0.975]))
