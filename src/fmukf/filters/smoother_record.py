"""The compiled core's smoothing record: arrays of each step's prior and smoother gain.

Where the core runs a dense UKF or EKF with a smoothing record
(:class:`~fmukf.filters.run.FilterPass` with ``keep_for_smoothing``), ``fe_run`` writes
for each sample ``k`` it predicts to one row of ``n + 2 n^2`` numbers, the *link* into
``k``: the prior mean ``m-_k``, its covariance ``P-_k`` and the gain of the step before,
``G_k-1 = C_k-1 (P-_k)^-1`` (:mod:`fmukf.filters.smoother`'s notation); NaN where no step
led to ``k`` (a pass's first sample). With the filter's posteriors ``m_k``, ``P_k`` that
is all the covariance-form backward pass reads, and the core runs it too
(``fe_rts_backward``, engine/smoother.c): :func:`smoothed_of`. :func:`record_of` makes a
:class:`~fmukf.filters.smoother.SmoothingRecord` of the rows for
:func:`~fmukf.filters.smoother.smooth` (fixed lag).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from fmukf.filters.estimates import GaussianEstimate, _owned
from fmukf.filters.linalg import chol_solve_right, cholesky_lower
from fmukf.filters.smoother import SmoothedEstimates, SmoothingLink, SmoothingRecord


def link_width(n: int) -> int:
    """Numbers in one row of the record of an ``n``-state filter."""
    return n + 2 * n * n


def link_row(post: GaussianEstimate, link: SmoothingLink, Wc, out: np.ndarray) -> None:
    """A Python-path step's link (``link``, from the posterior ``post`` before it) as the
    core's row: ``C = P F^T`` (EKF) or ``sum Wc_i dX_i dY_i^T`` (UKF), ``G = C (P-)^-1``."""
    n = post.mean.shape[0]
    prior = link.prior
    C = post.cov @ link.F.T if link.F is not None else \
        (link.dX * np.asarray(Wc, dtype=float)[:, None]).T @ link.dY
    Lp = cholesky_lower(prior.cov, f"smoother at t = {link.t0!r}: predicted covariance")
    out[:n] = prior.mean
    out[n:n + n * n] = prior.cov.reshape(-1)
    out[n + n * n:] = chol_solve_right(C, Lp).reshape(-1)


def gains_of(links: np.ndarray, n: int) -> np.ndarray:
    """``(K - 1, n, n)``: the gains ``G_k`` of the steps ``k -> k + 1`` in the rows."""
    return links[1:, n + n * n:].reshape(-1, n, n)


def smoothed_of(backward: Callable, times: np.ndarray, means: np.ndarray, covs: np.ndarray,
                links: np.ndarray) -> SmoothedEstimates:
    """The fixed-interval smoothed estimates of one run from its record, by ``backward``
    (the kernel's ``rts_backward``, ``fe_rts_backward``)."""
    K, n = means.shape
    sm, ssd, scov = np.empty((K, n)), np.empty((K, n)), np.empty((K, n, n))
    ms, Ps = np.empty(n), np.empty((n, n))
    c = [np.ascontiguousarray(a, dtype=float) for a in (means, covs, links)]
    if K:
        backward(*c, None, ms, Ps, sm, ssd, scov)
    return SmoothedEstimates(times, sm, scov, ssd, gains_of(c[2], n))


def record_of(algorithm: str, times: np.ndarray, means: np.ndarray, covs: np.ndarray,
              links: np.ndarray, Q: np.ndarray, Q_sqrt: np.ndarray) -> SmoothingRecord:
    """The rows as a :class:`~fmukf.filters.smoother.SmoothingRecord` whose links hold
    their gains (``SmoothingLink.G``)."""
    K, n = means.shape
    nn = n * n
    posts = tuple(_owned(GaussianEstimate, means[k].copy(), covs[k].copy()) for k in range(K))
    steps = tuple(
        SmoothingLink(float(times[k - 1]), float(times[k]),
                      _owned(GaussianEstimate, links[k, :n].copy(),
                             links[k, n:n + nn].reshape(n, n).copy()),
                      G=links[k, n + nn:].reshape(n, n).copy())
        for k in range(1, K))
    return SmoothingRecord(algorithm, np.asarray(times, dtype=float), posts, steps, Q, Q_sqrt)
