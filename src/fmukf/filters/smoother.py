"""Fixed-interval smoothers: Rauch-Tung-Striebel for the EKFs, unscented RTS for the UKFs.

A filter run forward gives the posteriors ``N(m_k, P_k)`` and the priors
``N(m-_k+1, P-_k+1)``; one backward pass over ``k = K-2 .. 0`` then gives the
estimates given ALL the data (Särkkä, Bayesian Filtering and Smoothing, 2013,
Theorem 8.2 for the RTS smoother, Algorithm 9.3 for the EKF's and Theorem 9.6 /
Särkkä 2008, "Unscented Rauch-Tung-Striebel smoother", IEEE TAC 53(3), for the
unscented one)::

    C_k   = cov(x_k, x_k+1 | y_1..k)      EKF: P_k F_k^T    UKF: sum Wc_i dX_i dY_i^T
    G_k   = C_k (P-_k+1)^-1
    ms_k  = m_k + G_k (ms_k+1 - m-_k+1)
    Ps_k  = P_k + G_k (Ps_k+1 - P-_k+1) G_k^T

with ``F_k`` the one-step Jacobian at ``m_k`` and ``dX_i = X_i - m_k``,
``dY_i = f(X_i) - m-_k+1`` the sigma-point deviations of the predict step.

The square-root filters are smoothed in square-root form. Writing the predict
step's deviations as rows ``A`` (of ``x_k``) and ``B`` (of ``x_k+1``) with weights
``w`` (EKF: ``A = L_k^T``, ``B = (F_k L_k)^T``, ``w = 1``; UKF: ``A = dX``,
``B = dY``, ``w = Wc``), so that ``P_k = A^T W A``, ``C_k = A^T W B`` and
``P-_k+1 = B^T W B + Q``, the identity
``P_k - G P- G^T = (A - B G^T)^T W (A - B G^T) + G Q G^T`` gives::

    Ls_k = tria([ sqrt(w) (A - B G^T) ]^T, G Q^(1/2), G Ls_k+1)

(then a rank-one downdate for a negative ``Wc_0``): a sum of squares, never a
difference (the form of Park & Kailath, "New square-root smoothing algorithms",
IEEE TAC 41(5), 1996). The identity holds when the sigma points reproduce
``P_k``; points clipped into state bounds break it slightly, as they do the
filter's own moments.

What the backward pass needs is recorded by the filter's ``predict`` while
``Filter._start_smoothing_record`` is on (``run_filter(..., smooth=True)``); that
record is :class:`SmoothingRecord`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fmukf.errors import CovarianceError
from fmukf.filters.estimates import GaussianEstimate, SqrtGaussianEstimate
from fmukf.filters.linalg import chol_rank_one, chol_solve_right, cholesky_lower, symmetrize, tria

Estimate = GaussianEstimate | SqrtGaussianEstimate


@dataclass(frozen=True, eq=False)
class SmoothingLink:
    """One predict step ``t0 -> t1``: the prior at ``t1`` and how it came from ``t0``.

    ``F`` ``(nx, nx)``: the one-step Jacobian at the posterior mean (EKFs); or
    ``dX``, ``dY`` ``(2nx+1, nx)``: the sigma points' deviations before and after the
    step, ``X_i - m`` and ``f(X_i) - m-`` (UKFs, weights ``Wc`` of the record); or
    ``G`` ``(nx, nx)``: the step's smoother gain itself (the compiled core's record,
    :mod:`fmukf.filters.smoother_record`; covariance form).
    """

    t0: float
    t1: float
    prior: Estimate
    F: np.ndarray | None = None
    dX: np.ndarray | None = None
    dY: np.ndarray | None = None
    G: np.ndarray | None = None


@dataclass(frozen=True, eq=False)
class SmoothingRecord:
    """A forward run as the smoother needs it: ``posteriors[k]`` at each sample,
    ``links[k]`` from sample ``k`` to ``k + 1`` (``K - 1`` of them), the ``K`` sample
    ``times``, the process noise
    ``Q`` and its square root, and the sigma-point weights ``Wc`` (None for EKFs)."""

    algorithm: str
    times: np.ndarray
    posteriors: tuple[Estimate, ...]
    links: tuple[SmoothingLink, ...]
    Q: np.ndarray
    Q_sqrt: np.ndarray
    Wc: np.ndarray | None = None

    def __post_init__(self):
        if len(self.links) != max(len(self.posteriors) - 1, 0):
            raise ValueError(f"a smoothing record needs one link between consecutive samples: "
                             f"{len(self.posteriors)} posteriors, {len(self.links)} links")


@dataclass(frozen=True, eq=False)
class SmoothedEstimates:
    """Smoothed (fixed-interval) estimates over the ``K`` samples of a run.

    ``means``, ``stds`` ``(K, nx)``; ``covs`` ``(K, nx, nx)``; ``gains`` ``(K-1, nx, nx)``
    the smoother gains ``G_k`` of the steps ``k -> k + 1``, NaN for a step no backward
    pass took (every one with ``lag = 0``; the step across a gap where ``Estimator.run(...,
    allow_gaps=True)`` restarted the filter and its smoother). The last sample equals the
    filter's posterior. ``lag``: the fixed lag in samples the estimates were made with
    (None: fixed interval, every sample given all the data).
    """

    times: np.ndarray
    means: np.ndarray
    covs: np.ndarray
    stds: np.ndarray
    gains: np.ndarray
    lag: int | None = None

    def __post_init__(self):
        for f in ("times", "means", "covs", "stds", "gains"):
            a = np.array(getattr(self, f), dtype=float, copy=True)
            a.flags.writeable = False
            object.__setattr__(self, f, a)


def check_lag(lag) -> None:
    """Raise ``ValueError`` unless ``lag`` is None or a whole number of samples ``>= 0``."""
    if lag is not None and (isinstance(lag, bool) or not isinstance(lag, (int, np.integer))
                            or lag < 0):
        raise ValueError(f"smooth: lag must be a whole number of samples >= 0, got {lag!r}")


def smooth(run_or_record, lag: int | None = None) -> SmoothedEstimates:
    """The RTS / unscented RTS smoother over a recorded run (see the module docstring).

    ``run_or_record``: a :class:`~fmukf.filters.run.FilterRun` made with
    ``run_filter(..., keep_for_smoothing=True)`` (or ``smooth=True``), or its
    :class:`SmoothingRecord` (or the compiled core's
    :class:`~fmukf.filters.smoother_record.CoreRecord`). Square-root filters' records are
    smoothed in square-root form, the others in covariance form.

    ``lag`` ``N``: the fixed-lag estimate of each sample ``k`` given the data up to
    ``k + N`` only (the backward pass started afresh at ``min(k + N, K - 1)``; cost
    ``K N`` backward steps); ``lag = 0`` is the filter, None (default) the whole run.
    """
    record = run_or_record
    if not isinstance(record, SmoothingRecord) and not hasattr(record, "smooth_over"):
        record = getattr(run_or_record, "smoothing_record", None)
        if record is None:
            raise ValueError("smooth: this run holds no smoothing record; run the filter with "
                             "run_filter(..., keep_for_smoothing=True) or smooth=True")
    check_lag(lag)
    if not isinstance(record, SmoothingRecord):   # the core's arrays (smoother_record.CoreRecord)
        return record.smooth_over(lag)
    K = len(record.posteriors)
    if K == 0:
        raise ValueError("smooth: the record is empty")
    check_lag(lag)
    backward = _Backward(record)
    if lag is None or lag >= K - 1:
        means, covs, gains = backward.run(K - 1, 0)
    else:
        nx = record.posteriors[0].mean.shape[0]
        means, covs = np.empty((K, nx)), np.empty((K, nx, nx))
        for k in range(K):
            m, P, _ = backward.run(min(k + lag, K - 1), k)
            means[k], covs[k] = m[0], P[0]
        gains = backward.gains
    stds = np.sqrt(np.maximum(np.einsum("kii->ki", covs), 0.0))
    return SmoothedEstimates(record.times, means, covs, stds, gains,
                             None if lag is None else int(lag))


class _Backward:
    """The backward recursion over a record, with each step's gain computed once."""

    def __init__(self, record: SmoothingRecord):
        self.record = record
        posts = record.posteriors
        self.sqrt_form = isinstance(posts[-1], SqrtGaussianEstimate)
        nx = posts[0].mean.shape[0]
        self.gains = np.full((max(len(posts) - 1, 0), nx, nx), np.nan)
        self._steps: dict[int, tuple] = {}

    def _step(self, k: int) -> tuple:
        """``(G, A, B, w, where)`` of step ``k -> k + 1``."""
        if k not in self._steps:
            record = self.record
            post, link = record.posteriors[k], record.links[k]
            where = f"{record.algorithm} smoother at t = {link.t0!r}"
            if link.G is not None:   # the core's record: the gain itself
                self.gains[k] = link.G
                self._steps[k] = (link.G, None, None, None, where)
                return self._steps[k]
            A, B, w = deviations(post, link, record.Wc, self.sqrt_form)
            prior = link.prior
            Lp = prior.chol if isinstance(prior, SqrtGaussianEstimate) else cholesky_lower(
                prior.cov, f"{where}: predicted covariance")
            C = post.cov @ link.F.T if link.F is not None and not self.sqrt_form \
                else (A * w[:, None]).T @ B
            G = chol_solve_right(C, Lp)
            self.gains[k] = G
            self._steps[k] = (G, A, B, w, where)
        return self._steps[k]

    def run(self, last: int, first: int):
        """Means, covariances and gains from sample ``last`` back to ``first``."""
        posts, links = self.record.posteriors, self.record.links
        n = last - first + 1
        nx = posts[0].mean.shape[0]
        means, covs = np.empty((n, nx)), np.empty((n, nx, nx))
        ms, Ps = posts[last].mean, posts[last].cov
        Ls = posts[last].chol if self.sqrt_form else None
        means[-1], covs[-1] = ms, Ps
        for k in range(last - 1, first - 1, -1):
            G, A, B, w, where = self._step(k)
            post, prior = posts[k], links[k].prior
            ms = post.mean + G @ (ms - prior.mean)
            if self.sqrt_form:
                Ls = _sqrt_smoothed(A, B, w, G, self.record.Q_sqrt, Ls, where)
                Ps = Ls @ Ls.T
            else:
                Ps = symmetrize(post.cov + G @ (Ps - prior.cov) @ G.T)
            means[k - first], covs[k - first] = ms, Ps
        return means, covs, self.gains[first:last]


def deviations(post: Estimate, link: SmoothingLink, Wc, sqrt_form: bool):
    """Rows ``A``, ``B`` and weights ``w`` of the predict step (module docstring)."""
    if link.F is not None:
        if not sqrt_form:
            return None, None, None
        L = post.chol
        return L.T, (link.F @ L).T, np.ones(L.shape[0])
    return link.dX, link.dY, np.asarray(Wc, dtype=float)


def _sqrt_smoothed(A, B, w, G, Q_sqrt, Ls_next, where: str) -> np.ndarray:
    """``Ls_k`` from the sum of squares in the module docstring."""
    E = A - B @ G.T
    pos = w > 0
    L = tria(np.hstack([(np.sqrt(w[pos])[:, None] * E[pos]).T, G @ Q_sqrt, G @ Ls_next]))
    for i in np.flatnonzero(w < 0):
        L = chol_rank_one(L, np.sqrt(-w[i]) * E[i], -1.0, f"{where}: smoothed covariance")
    d = np.diag(L)
    if not (np.all(np.isfinite(L)) and np.all(d > 0)):
        raise CovarianceError(f"{where}: smoothed covariance factor is singular or not finite")
    return L
