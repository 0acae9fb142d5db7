"""Chi-square quantiles without importing :mod:`scipy.stats` (about 1 s at start-up).

The chi-square distribution with ``k`` degrees of freedom is the gamma distribution
with shape ``k / 2`` and scale 2, so its quantile is
``ppf(q, k) = 2 P^-1(k / 2, q)`` with ``P^-1`` the inverse of the regularized lower
incomplete gamma function (Abramowitz & Stegun 26.4.19), ``scipy.special.gammaincinv``:
the same formula as ``scipy.stats.chi2.ppf``, so the numbers are identical.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

__all__ = ["ppf"]


def ppf(q: ArrayLike, dof: ArrayLike) -> np.ndarray | float:
    """Quantile ``x`` with ``P(chi2(dof) <= x) = q``, elementwise (broadcasting)."""
    from scipy.special import gammaincinv

    q, dof = np.broadcast_arrays(np.asarray(q, dtype=float), np.asarray(dof, dtype=float))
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
