"""Chi-square quantiles without importing :mod:`scipy.stats` (about 1 s at start-up).

The chi-square distribution with ``k`` degrees of freedom is the gamma distribution
with shape ``k / 2`` and scale 2, so its quantile is
``ppf(q, k) = 2 P^-1(k / 2, q)`` with ``P^-1`` the inverse of the regularized lower
incomplete gamma function (Abramowitz & Stegun 26.4.19), ``scipy.special.gammaincinv``:
the same formula as ``scipy.stats.chi2.ppf``, so the numbers are identical.

The two quantiles every run's summary needs (the 95 % bounds: ``q`` = 0.025 and
0.975) for ``k = 1 ..`` :data:`TABLE_DOF` are read from a table of those same
numbers (``chi2_quantiles.npy`` beside this module, :func:`tabulate`), so that a
run's summary does not import :mod:`scipy.special` (about 0.3 s); other
quantiles, and larger ``k``, call SciPy.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike

__all__ = ["ppf"]

TABLE_Q = (0.025, 0.975)
"""the probabilities of the table's rows"""
TABLE_DOF = 8192
"""the table's columns: ``k = 1 .. TABLE_DOF`` degrees of freedom"""
TABLE_PATH = Path(__file__).with_name("chi2_quantiles.npy")
_table: np.ndarray | None = None


def tabulate(k_max: int = TABLE_DOF) -> np.ndarray:
    """``T[i, k - 1] = ppf(TABLE_Q[i], k)`` for ``k = 1 .. k_max``, computed by SciPy
    (regenerate the table with ``np.save(TABLE_PATH, tabulate())``)."""
    from scipy.special import gammaincinv

    k = np.arange(1, k_max + 1, dtype=float)
    return np.stack([2.0 * gammaincinv(k / 2.0, q) for q in TABLE_Q])


def _tabulated(q: np.ndarray, dof: np.ndarray) -> np.ndarray | None:
    """``ppf(q, dof)`` from the table where every element is in it, else None."""
    global _table
    rows = np.full(q.shape, -1, dtype=np.int64)
    for i, p in enumerate(TABLE_Q):
        rows[q == p] = i
    whole = (dof >= 1) & (dof <= TABLE_DOF) & (dof == np.floor(dof))
    if not np.all(whole & (rows >= 0)):
        return None
    if _table is None:
        table = np.load(TABLE_PATH, allow_pickle=False)
        table.flags.writeable = False
        _table = table
    return _table[rows, dof.astype(np.int64) - 1]


def ppf(q: ArrayLike, dof: ArrayLike) -> np.ndarray | float:
    """Quantile ``x`` with ``P(chi2(dof) <= x) = q``, elementwise (broadcasting)."""
    q, dof = np.broadcast_arrays(np.asarray(q, dtype=float), np.asarray(dof, dtype=float))
    if q.size and (found := _tabulated(q, dof)) is not None:
        return float(found) if q.ndim == 0 else found
    from scipy.special import gammaincinv

    if q.ndim == 0:
        return float(2.0 * gammaincinv(dof / 2.0, q))
    # a series holds few distinct (q, dof): invert each once (about 50 us apiece)
    whole = dof.astype(np.int64) if q.size and np.all(np.isfinite(dof)) else None
    if whole is not None and np.all(q == q.flat[0]) and np.array_equal(whole, dof) \
            and 0 <= whole.min() and whole.max() < 1 << 16:   # one q, whole dof: a table
        table = np.full(int(whole.max()) + 1, np.nan)
        seen = np.flatnonzero(np.bincount(whole.ravel()))
        table[seen] = 2.0 * gammaincinv(seen / 2.0, q.flat[0])
        return table[whole]
    pairs, where = np.unique(np.stack([q.ravel(), dof.ravel()], axis=1), axis=0,
                             return_inverse=True)
    return (2.0 * gammaincinv(pairs[:, 1] / 2.0, pairs[:, 0]))[where.ravel()].reshape(q.shape)
