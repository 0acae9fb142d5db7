"""Sigma-point schemes for unscented filters.

A scheme is a small immutable object: weights ``Wm``, ``Wc`` and a rule placing
``2n + 1`` points around a mean given a Cholesky factor of the covariance. It
checks at construction that its points reproduce the mean and covariance of a
Gaussian exactly (the defining property of the unscented transform).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class MerweScaledSigmaPoints:
    """Van der Merwe's scaled sigma points (scaled unscented transform).

    With ``lambda = alpha^2 (n + kappa) - n`` and ``gamma = sqrt(n + lambda)``::

        X_0 = x,  X_i = x + gamma L[:, i-1],  X_{n+i} = x - gamma L[:, i-1]   (i = 1..n)
        Wm_0 = lambda / (n + lambda),  Wc_0 = Wm_0 + 1 - alpha^2 + beta
        Wm_i = Wc_i = 1 / (2 (n + lambda))

    where ``P = L L^T``. Defaults ``alpha = 1``, ``beta = 2`` (optimal for a
    Gaussian prior), ``kappa = 0`` (Wan & van der Merwe, "The unscented Kalman
    filter for nonlinear estimation" (2000), sec. 3, and van der Merwe, PhD thesis
    (2004), sec. 3.2.2, who suggest a small alpha such as 1e-3 for strongly
    nonlinear high-dimensional models; alpha = 1 keeps every weight positive and of
    order 1 / n, so round-off is not amplified). ``alpha`` sets the spread
    (0 < alpha <= 1); a larger alpha samples the nonlinearity farther from the mean.
    """

    n: int
    alpha: float = 1.0
    beta: float = 2.0
    kappa: float = 0.0
    Wm: np.ndarray = field(init=False, repr=False)
    Wc: np.ndarray = field(init=False, repr=False)

    def __post_init__(self):
        if not (isinstance(self.n, (int, np.integer)) and self.n >= 1):
            raise ValueError(f"sigma points: state dimension n must be a positive integer, "
                             f"got {self.n!r}")
        for name in ("alpha", "beta", "kappa"):
            if not np.isfinite(getattr(self, name)):
                raise ValueError(f"sigma points: {name} must be finite, "
                                 f"got {getattr(self, name)!r}")
        if not self.alpha > 0:
            raise ValueError(f"sigma points: alpha must be > 0 (typically 1e-3 .. 1), "
                             f"got {self.alpha!r}")
        if not self.n + self.kappa > 0:
            raise ValueError(f"sigma points: n + kappa must be > 0, got n = {self.n}, "
                             f"kappa = {self.kappa}")
        try:
            spread = self.alpha ** 2 * (self.n + self.kappa)   # n + lambda
        except OverflowError:
            spread = np.inf
        if not (np.isfinite(spread) and spread > 0 and np.isfinite(0.5 / spread)
                and np.isfinite(self.n / spread)):
            raise ValueError(f"sigma points: alpha = {self.alpha!r} puts alpha^2 (n + kappa) "
                             f"= {spread!r} out of floating-point range; use alpha in 1e-4 .. 1")
        n, lam = self.n, self.lambda_
        Wm = np.full(2 * n + 1, 0.5 / (n + lam))
        Wc = Wm.copy()
        Wm[0] = lam / (n + lam)
        Wc[0] = Wm[0] + 1.0 - self.alpha ** 2 + self.beta
        Wm.flags.writeable = False
        Wc.flags.writeable = False
        object.__setattr__(self, "Wm", Wm)
        object.__setattr__(self, "Wc", Wc)
        self._check_moments()

    @property
    def lambda_(self) -> float:
        return self.alpha ** 2 * (self.n + self.kappa) - self.n

    @property
    def gamma(self) -> float:
        """Spread factor ``sqrt(n + lambda)``."""
        return float(np.sqrt(self.n + self.lambda_))

    @property
    def num_sigmas(self) -> int:
        return 2 * self.n + 1

    def centered_moments(self, Y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(mean, D)`` of transformed points ``Y`` (``(2n + 1, m)``), centered on ``Y_0``::

            dm = sum_(i >= 1) Wm_i (Y_i - Y_0),   mean = Y_0 + dm,   D_i = (Y_i - Y_0) - dm

        (equal to ``sum Wm_i Y_i`` and ``Y_i - mean`` since the weights sum to one): a
        state far from zero keeps its digits, and a small ``alpha`` (``|Wm_0|`` about
        ``1 / alpha^2``) loses none to cancellation. The sum runs over the points in
        order (a reduction over rows), so the compiled core (:mod:`fmukf.engine`)
        rounds it alike.
        """
        Y = np.asarray(Y, dtype=float)
        dY = Y - Y[0]
        dm = (self.Wm[1:, None] * dY[1:]).sum(axis=0)
        return Y[0] + dm, dY - dm

    def cov_of(self, D: np.ndarray, E: np.ndarray | None = None) -> np.ndarray:
        """Weighted cross-moment ``sum Wc_i D_i E_i^T`` of deviations ``D``, ``E`` (``E = D``).

        The sum runs over the points in order, like :meth:`centered_moments`: ``Wc_0`` of
        about ``-1/alpha^2`` makes the result sensitive to the order of rounding,
        and the compiled core (:mod:`fmukf.engine`) sums alike.
        """
        D = np.asarray(D, dtype=float)
        E = D if E is None else np.asarray(E, dtype=float)
        Wc = self.Wc
        P = Wc[0] * np.outer(D[0], E[0])
        for i in range(1, Wc.shape[0]):
            P += Wc[i] * np.outer(D[i], E[i])
        return P

    def sigma_points(self, mean: np.ndarray, chol: np.ndarray) -> np.ndarray:
        """``(2n + 1, n)`` points around ``mean`` for covariance ``chol @ chol.T``."""
        D = self.gamma * np.asarray(chol, dtype=float).T
        mean = np.asarray(mean, dtype=float)
        return np.vstack([mean, mean + D, mean - D])

    def _check_moments(self) -> None:
        """Points of a test Gaussian must give back its mean and covariance.

        The products are einsum's own loops, not BLAS: a threaded BLAS keeps its threads
        spinning for a while after a large product, on the cores a threaded run of the
        filter is about to use (``threads = N``)."""
        n = self.n
        rng = np.random.default_rng(0)
        A = rng.standard_normal((n, n))
        L = np.linalg.cholesky(np.einsum("ik,jk->ij", A, A) + n * np.eye(n))
        m = rng.standard_normal(n)
        X = self.sigma_points(m, L)
        mean = np.einsum("k,kj->j", self.Wm, X)
        D = X - m
        cov = np.einsum("ki,kj->ij", self.Wc[:, None] * D, D)
        P = np.einsum("ik,jk->ij", L, L)
        scale = max(1.0, float(np.max(np.abs(m))))
        tol = 1e-8 * max(1.0, abs(self.Wm[0]))
        if not np.allclose(mean, m, rtol=0, atol=tol * scale):
            raise ValueError(f"sigma points (alpha={self.alpha}, kappa={self.kappa}) do not "
                             f"reproduce the mean; choose a larger alpha")
        if not np.allclose(cov, P, rtol=tol, atol=tol * float(np.max(np.abs(P)))):
            raise ValueError(f"sigma points (alpha={self.alpha}, kappa={self.kappa}) do not "
                             f"reproduce the covariance; choose a larger alpha")
