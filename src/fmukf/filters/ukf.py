"""Unscented Kalman filters: dense and square-root, additive noise.

Sigma points ``X_i`` of the current estimate go through the model in ONE batched
call each (``model.propagate`` / ``model.output``). With weights ``Wm``, ``Wc``
(Wan & van der Merwe 2000, Algorithm 3.1; additive-noise form)::

    predict:  Y_i = f(X_i, u, t0, t1)     x- = sum Wm_i Y_i
              P- = sum Wc_i (Y_i - x-)(Y_i - x-)^T + Q
    update:   sigma points X_i redrawn from (x-, P-),  Z_i = h(X_i, u, t)
              z = sum Wm_i Z_i            S = sum Wc_i (Z_i - z)(Z_i - z)^T + R
              Pxz = sum Wc_i (X_i - x-)(Z_i - z)^T,    K = Pxz S^-1
              x+ = x- + K (y - z)         P+ = P- - K S K^T

With state bounds, the sigma points are clipped into them before each model call
(and the clipped points are used in the moments above).

The moments are formed centered on the first point (the mean),
``x- = Y_0 + sum Wm_i (Y_i - Y_0)`` and ``Y_i - x- = (Y_i - Y_0) - (x- - Y_0)``,
so a state far from zero (1e8 with a standard deviation of 1) does not lose its
digits in a weighted sum of large numbers. The default ``alpha = 1`` (with
``beta = 2``, ``kappa = 0``: ``Wm_0 = 0``, ``Wc_0 = 2``, every weight ``1 / 2n``
otherwise) keeps all weights positive and of order ``1 / n``; ``alpha = 1e-3``,
Wan & van der Merwe's suggestion for strongly nonlinear high-dimensional models,
has weights of order ``1 / (n alpha^2) = 1e6 / n`` whose cancellation turns the
round-off of every model call into covariance error.
"""

from __future__ import annotations

from typing import ClassVar

import numpy as np

from fmukf.errors import CovarianceError
from fmukf.filters.base import Correction, Filter
from fmukf.filters.estimates import GaussianEstimate, SqrtGaussianEstimate
from fmukf.filters.linalg import (
    chol_rank_one,
    chol_solve_right,
    symmetrize,
    tria,
)
from fmukf.filters.sigma_points import MerweScaledSigmaPoints


class UKF(Filter):
    """Unscented Kalman filter holding the dense covariance ``P``.

    Options (besides ``bounds``, ``repair``, ``t0`` of :class:`~fmukf.filters.base.Filter`):

    alpha, beta, kappa : float
        Van der Merwe scaled sigma points (defaults 1, 2, 0, see the module docstring;
        :class:`~fmukf.filters.sigma_points.MerweScaledSigmaPoints`).
    points : MerweScaledSigmaPoints, optional
        a ready sigma-point scheme instead of ``alpha``, ``beta``, ``kappa``.
    """

    name: ClassVar[str] = "ukf"
    compiled_core: ClassVar[bool] = True
    options: ClassVar[tuple[str, ...]] = ("alpha", "beta", "kappa", "points")

    def __init__(self, model, x0, P0, Q, R, *, alpha: float = 1.0, beta: float = 2.0,
                 kappa: float = 0.0, points: MerweScaledSigmaPoints | None = None, **common):
        if points is None:
            points = MerweScaledSigmaPoints(model.nx, alpha, beta, kappa)
        elif points.n != model.nx:
            raise ValueError(f"points: sigma-point scheme is for n = {points.n} states, "
                             f"the model has {model.nx}")
        self.points = points
        super().__init__(model, x0, P0, Q, R, **common)

    def _initial_estimate(self, x0, P0):
        return GaussianEstimate(x0, P0)

    def _sigma_points(self, est, where: str) -> np.ndarray:
        return self._clip_points(self.points.sigma_points(est.mean, self._chol(est, where)))

    def _predict(self, est, u, t0, t1):
        fast = self._compiled()
        if fast is not None and (prior := fast.predict(est, u, t0, t1)) is not None:
            return prior
        where = self._where("predict", t0, t1)
        X = self._sigma_points(est, where)
        Y = self._check_propagated(self.model.propagate(X, u, t0, t1), X, t1)
        x1, D = self.points.centered_moments(Y)
        if self._smoothing_links is not None:       # kept for the unscented RTS smoother
            self._smoothing_step = {"dX": X - est.mean, "dY": D}
        return self._moments_to_estimate(x1, D, self.Q_sqrt, self.Q,
                                         f"{where}: predicted covariance")

    def _correct(self, est, y, mask, R_m, u, t):
        fast = self._compiled()
        if fast is not None and (corr := fast.correct(est, y, mask, R_m, u, t)) is not None:
            return corr
        where = self._where("update", t)
        X = self._sigma_points(est, where)
        Z = np.asarray(self.model.output(X, u, t), dtype=float)
        z, DZ = self.points.centered_moments(Z)
        Dz = DZ[:, mask]
        Dx = X - est.mean
        Pxz = self.points.cov_of(Dx, Dz)
        Ls = self._innovation_chol(Dz, mask, R_m, f"{where}: innovation covariance")
        K = chol_solve_right(Pxz, Ls)
        x = est.mean + K @ (y[mask] - z[mask])
        post = self._posterior(est, x, K, Ls, Dx, Dz, self._R_sqrt(mask, R_m),
                               f"{where}: posterior covariance")
        return Correction(post, z, Ls)

    # ---- the hooks the square-root variant replaces -----------------------------------
    def _chol(self, est: GaussianEstimate, where: str) -> np.ndarray:
        return self._factor(est.cov, f"{where}: covariance of the sigma points")[1]

    def _moments_to_estimate(self, mean, D, noise_sqrt, noise, what) -> GaussianEstimate:
        """``N(mean, sum Wc_i D_i D_i^T + noise)``."""
        P = symmetrize(self.points.cov_of(D) + noise)
        P, _ = self._factor(P, what)
        return GaussianEstimate(mean, P)

    def _innovation_chol(self, Dz, mask, R_m, what) -> np.ndarray:
        S = symmetrize(self.points.cov_of(Dz) + R_m)
        return self._factor(S, what)[1]

    def _posterior(self, est: GaussianEstimate, x, K, Ls, Dx, Dz, R_sqrt, what) -> GaussianEstimate:
        """``P+ = P- - K S K^T`` (``K S K^T = U U^T`` with ``U = K S^(1/2)``)."""
        U = K @ Ls
        P, _ = self._factor(symmetrize(est.cov - U @ U.T), what)
        return GaussianEstimate(x, P)


class SquareRootUKF(UKF):
    """UKF propagating the Cholesky factor ``L`` (``P = L L^T``), after van der Merwe &
    Wan, "The square-root unscented Kalman filter for state and parameter
    estimation", ICASSP 2001::

        L- = tria([sqrt(Wc_1) D_1 ... sqrt(Wc_2n) D_2n, Q^(1/2)]), then a rank-one
             update (Wc_0 > 0) or downdate (Wc_0 < 0) by sqrt(|Wc_0|) D_0
        S^(1/2) likewise from the output deviations and R^(1/2)
        L+ = tria([sqrt(Wc_i) (Dx_i - K Dz_i) (i >= 1), K R^(1/2)]), then the i = 0
             term as a rank-one update / downdate

    The posterior factor uses the Joseph-like identity
    ``P- - K S K^T = sum Wc_i (Dx_i - K Dz_i)(Dx_i - K Dz_i)^T + K R K^T`` (valid for
    the optimal gain when the points reproduce ``P-``) instead of the paper's ``m``
    downdates by the columns of ``K S^(1/2)``: a sum of squares stays accurate where
    the downdates lose definiteness with very precise measurements. A rank-one
    downdate that would lose definiteness raises
    :class:`~fmukf.errors.CovarianceError` (or, with ``repair="clip"``, falls back
    to a logged dense repair).
    """

    name: ClassVar[str] = "ukf-sr"
    compiled_core: ClassVar[bool] = True

    def _initial_estimate(self, x0, P0):
        _, L = self._factor(P0, "P0")
        return SqrtGaussianEstimate(x0, L)

    def _chol(self, est: SqrtGaussianEstimate, where: str) -> np.ndarray:
        return est.chol

    def _sqrt_from_deviations(self, D, noise_sqrt, what) -> np.ndarray:
        Wc = self.points.Wc
        A = np.hstack([(np.sqrt(Wc[1:])[:, None] * D[1:]).T, noise_sqrt])
        L = tria(A)
        w0 = float(Wc[0])
        if w0 != 0.0:
            L = self._rank_one(L, np.sqrt(abs(w0)) * D[0], np.sign(w0), what)
        return self._check_chol(L, what)

    def _moments_to_estimate(self, mean, D, noise_sqrt, noise, what) -> SqrtGaussianEstimate:
        return SqrtGaussianEstimate(mean, self._sqrt_from_deviations(D, noise_sqrt, what))

    def _innovation_chol(self, Dz, mask, R_m, what) -> np.ndarray:
        return self._sqrt_from_deviations(Dz, self._R_sqrt(mask, R_m), what)

    def _posterior(self, est: SqrtGaussianEstimate, x, K, Ls, Dx, Dz, R_sqrt, what):
        """``L+`` from the Joseph-like sum ``sum Wc_i (Dx_i - K Dz_i)(...)^T + K R K^T``.

        It equals ``P- - K S K^T`` when ``sum Wc_i Dx_i Dx_i^T = P-`` (unclipped points)
        and is a sum of squares but for the ``i = 0`` term, so one QR and at most one
        rank-one downdate replace ``m`` downdates by the columns of ``K S^(1/2)``.
        """
        E = Dx - Dz @ K.T
        Wc = self.points.Wc
        A = np.hstack([(np.sqrt(Wc[1:])[:, None] * E[1:]).T, K @ R_sqrt])
        L = tria(A)
        w0 = float(Wc[0])
        if w0 != 0.0:
            L = self._rank_one(L, np.sqrt(abs(w0)) * E[0], np.sign(w0), what)
        return SqrtGaussianEstimate(x, self._check_chol(L, what))

    def _rank_one(self, L, v, sign, what):
        try:
            return chol_rank_one(L, v, sign, what)
        except CovarianceError:
            if self.repair != "clip":
                raise
            return self._factor(L @ L.T + sign * np.outer(v, v), what)[1]
