"""The compiled core's smoothing record: arrays of each step's prior and smoother gain.

Where the core runs a filter with a smoothing record (:class:`~fmukf.filters.run.FilterPass`
with ``keep_for_smoothing``), ``fe_run`` writes for each sample ``k`` it predicts to one row
of ``2 n + 2 n^2`` numbers, the *link* into ``k`` (``fe_model.smooth_rec`` in
engine/engine.h): the prior mean ``m-_k``; ``X``, the prior covariance ``P-_k`` (dense
filters) or the factor ``M`` of the square-root smoother's sum of squares without its last
term (square-root filters; :mod:`fmukf.filters.smoother`'s ``A``, ``B``, ``w``)::

    M M^T = sum_(w_i > 0) w_i E_i E_i^T + G Q G^T,    E = A - B G^T

the gain of the step before, ``G_k-1 = C_k-1 (P-_k)^-1``; and ``v = sqrt(-w_0) E_0`` where
``w_0 < 0`` (else NaN). NaN throughout where no step led to ``k`` (a pass's first sample).
With the filter's posteriors ``m_k``, ``P_k`` that is all the backward pass reads, and the
core runs it too (``fe_rts_backward``, engine/smoother.c; :func:`smoothed_of`), the
square-root form as ``Ls_k = tria([M_k, G_k Ls_k+1])`` and the downdate by ``v_k``.
:class:`CoreRecord` holds the rows of a run for :func:`~fmukf.filters.smoother.smooth`
(a fixed lag, in Python); :func:`record_of` makes a dense filter's rows a
:class:`~fmukf.filters.smoother.SmoothingRecord`.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from fmukf.errors import CovarianceError
from fmukf.filters.estimates import GaussianEstimate, SqrtGaussianEstimate, _owned
from fmukf.filters.linalg import (
    chol_rank_one,
    chol_solve_right,
    cholesky_lower,
    symmetrize,
    tria,
)
from fmukf.filters.smoother import (
    SmoothedEstimates,
    SmoothingLink,
    SmoothingRecord,
    check_lag,
    deviations,
)


def link_width(n: int) -> int:
    """Numbers in one row of the record of an ``n``-state filter."""
    return 2 * n + 2 * n * n


def link_row(post, link: SmoothingLink, Wc, Q_sqrt: np.ndarray, out: np.ndarray) -> None:
    """A Python-path step's link (``link``, from the posterior ``post`` before it) as the
    core's row: ``C = P F^T`` (EKF) or ``sum Wc_i dX_i dY_i^T`` (UKF), ``G = C (P-)^-1``;
    for a square-root filter (``post`` a factor) ``M`` and ``v`` (module docstring)."""
    n = post.mean.shape[0]
    nn = n * n
    prior = link.prior
    sqrt_form = isinstance(post, SqrtGaussianEstimate)
    where = f"smoother at t = {link.t0!r}"
    out[:n] = prior.mean
    out[n + 2 * nn:] = np.nan
    if not sqrt_form:
        C = post.cov @ link.F.T if link.F is not None else \
            (link.dX * np.asarray(Wc, dtype=float)[:, None]).T @ link.dY
        G = chol_solve_right(C, cholesky_lower(prior.cov, f"{where}: predicted covariance"))
        out[n:n + nn] = prior.cov.reshape(-1)
        out[n + nn:n + 2 * nn] = G.reshape(-1)
        return
    A, B, w = deviations(post, link, None if Wc is None else np.asarray(Wc, dtype=float), True)
    G = chol_solve_right((A * w[:, None]).T @ B, prior.chol)
    E = A - B @ G.T
    pos = w > 0
    out[n:n + nn] = tria(np.hstack([(np.sqrt(w[pos])[:, None] * E[pos]).T,
                                    G @ Q_sqrt])).reshape(-1)
    out[n + nn:n + 2 * nn] = G.reshape(-1)
    for i in np.flatnonzero(w < 0):
        out[n + 2 * nn:] = np.sqrt(-w[i]) * E[i]


def backward_pass(kernel, sqrt_form: bool, algorithm: str) -> Callable:
    """The kernel's ``rts_backward`` (``fe_rts_backward``) for one filter's record, raising
    :class:`~fmukf.errors.CovarianceError` where a square-root step loses definiteness."""

    def backward(*args) -> None:
        if not kernel.rts_backward(sqrt_form, *args):
            raise CovarianceError(f"{algorithm} smoother: the smoothed covariance factor is "
                                  f"singular or not finite")

    return backward


def gains_of(links: np.ndarray, n: int) -> np.ndarray:
    """``(K - 1, n, n)``: the gains ``G_k`` of the steps ``k -> k + 1`` in the rows."""
    return links[1:, n + n * n:n + 2 * n * n].reshape(-1, n, n)


def smoothed_of(backward: Callable, times: np.ndarray, means: np.ndarray, covs: np.ndarray,
                links: np.ndarray) -> SmoothedEstimates:
    """The fixed-interval smoothed estimates of one run from its record, by ``backward``
    (:func:`backward_pass`)."""
    K, n = means.shape
    sm, ssd, scov = np.empty((K, n)), np.empty((K, n)), np.empty((K, n, n))
    ms, Ps = np.empty(n), np.empty((n, n))
    c = [np.ascontiguousarray(a, dtype=float) for a in (means, covs, links)]
    if K:
        backward(*c, None, ms, Ps, sm, ssd, scov)
    return SmoothedEstimates(times, sm, scov, ssd, gains_of(c[2], n))


def record_of(algorithm: str, times: np.ndarray, means: np.ndarray, covs: np.ndarray,
              links: np.ndarray, Q: np.ndarray, Q_sqrt: np.ndarray) -> SmoothingRecord:
    """A dense filter's rows as a :class:`~fmukf.filters.smoother.SmoothingRecord` whose
    links hold their gains (``SmoothingLink.G``)."""
    K, n = means.shape
    nn = n * n
    posts = tuple(_owned(GaussianEstimate, means[k].copy(), covs[k].copy()) for k in range(K))
    steps = tuple(
        SmoothingLink(float(times[k - 1]), float(times[k]),
                      _owned(GaussianEstimate, links[k, :n].copy(),
                             links[k, n:n + nn].reshape(n, n).copy()),
                      G=links[k, n + nn:n + 2 * nn].reshape(n, n).copy())
        for k in range(1, K))
    return SmoothingRecord(algorithm, np.asarray(times, dtype=float), posts, steps, Q, Q_sqrt)


@dataclass(frozen=True, eq=False)
class CoreRecord:
    """A run's record as the core wrote it (:attr:`FilterRun.smoothing_record
    <fmukf.filters.run.FilterRun.smoothing_record>` of a ``smooth`` run on the core):
    ``times`` ``(K,)``, the posteriors ``means`` ``(K, n)`` and ``covs`` ``(K, n, n)``, the
    ``links`` ``(K, 2 n + 2 n^2)`` (module docstring). :meth:`smooth_over` is
    :func:`~fmukf.filters.smoother.smooth` over it."""

    algorithm: str
    sqrt_form: bool
    times: np.ndarray
    means: np.ndarray
    covs: np.ndarray
    links: np.ndarray

    def smooth_over(self, lag: int | None = None) -> SmoothedEstimates:
        """The smoothed estimates (fixed interval, or with a ``lag`` of ``N`` samples the
        backward pass started afresh at ``min(k + N, K - 1)`` for each ``k``), by the
        recursion of :class:`~fmukf.filters.smoother.SmoothingRecord`'s smoother in Python
        (the same operations, in the same order)."""
        check_lag(lag)
        K, n = self.means.shape
        if K == 0:
            raise ValueError("smooth: the record is empty")
        means, covs = np.empty((K, n)), np.empty((K, n, n))
        if lag is None:
            ms, Ps, Ls = self._start(K - 1)
            means[K - 1], covs[K - 1] = ms, Ps
            for j in range(K - 2, -1, -1):
                ms, Ps, Ls = self._step(j, ms, Ps, Ls)
                means[j], covs[j] = ms, Ps
        else:
            for k in range(K):
                last = min(k + lag, K - 1)
                ms, Ps, Ls = self._start(last)
                for j in range(last - 1, k - 1, -1):
                    ms, Ps, Ls = self._step(j, ms, Ps, Ls)
                means[k], covs[k] = ms, Ps
        gains = gains_of(self.links, n).copy()
        if lag == 0:
            gains[:] = np.nan
        stds = np.sqrt(np.maximum(np.einsum("kii->ki", covs), 0.0))
        return SmoothedEstimates(self.times, means, covs, stds, gains,
                                 None if lag is None else int(lag))

    def _start(self, k: int):
        """The filter's posterior at sample ``k``: ``(mean, cov, factor or None)``."""
        P = self.covs[k]
        L = cholesky_lower(P, f"{self.algorithm} smoother: posterior covariance") \
            if self.sqrt_form else None
        return self.means[k], P, L

    def _step(self, j: int, ms, Ps, Ls):
        """One step back from sample ``j + 1`` to ``j``."""
        n = self.means.shape[1]
        nn = n * n
        link = self.links[j + 1]
        X, G = link[n:n + nn].reshape(n, n), link[n + nn:n + 2 * nn].reshape(n, n)
        ms = self.means[j] + G @ (ms - link[:n])
        if not self.sqrt_form:
            return ms, symmetrize(self.covs[j] + G @ (Ps - X) @ G.T), None
        where = f"{self.algorithm} smoother at t = {float(self.times[j])!r}"
        L = tria(np.hstack([X, G @ Ls]))
        v = link[n + 2 * nn:]
        if not np.isnan(v[0]):
            L = chol_rank_one(L, v, -1.0, f"{where}: smoothed covariance")
        d = np.diag(L)
        if not (np.all(np.isfinite(L)) and np.all(d > 0)):
            raise CovarianceError(f"{where}: smoothed covariance factor is singular or not "
                                  f"finite")
        return ms, L @ L.T, L
