"""Extended Kalman filters: dense (Joseph form) and square-root (QR array form).

Both linearize with the model's own Jacobians (``model.propagate_jacobian`` and
``model.output_jacobian``), so a backend's sensitivity Jacobians are used where it
has them. With ``F = d f / d x`` at the posterior mean and ``H = d h / d x`` at the
prior mean (Simon, Optimal State Estimation, 2006, sec. 13.2)::

    predict:  x- = f(x+, u, t0, t1)              P- = F P+ F^T + Q
    update:   S = H P- H^T + R                   K = P- H^T S^-1
              x+ = x- + K (y - h(x-, u, t))      P+ = (I - K H) P- (I - K H)^T + K R K^T
"""

from __future__ import annotations

from typing import ClassVar

import numpy as np

from fmukf.filters.base import Correction, Filter
from fmukf.filters.gating import DEFAULT_GATE, DEFAULT_GATE_LIMIT
from fmukf.filters.estimates import GaussianEstimate, SqrtGaussianEstimate
from fmukf.filters.linalg import chol_solve_right, joseph_update, symmetrize, tria, whiten


class EKF(Filter):
    """Extended Kalman filter holding the dense covariance ``P``.

    Options (besides ``bounds``, ``repair``, ``t0`` of :class:`~fmukf.filters.base.Filter`):

    joseph : bool, default True
        Joseph-form covariance update, which stays symmetric positive semi-definite
        under round-off. ``False`` uses ``P - K S K^T``: slightly cheaper, but it can go
        indefinite with very precise measurements; turn it off only to compare.
    """

    name: ClassVar[str] = "ekf"
    compiled_core: ClassVar[bool] = True
    options: ClassVar[tuple[str, ...]] = ("joseph",)

    def __init__(self, model, x0, P0, Q, R, *, joseph: bool = True, **common):
        self.joseph = bool(joseph)
        super().__init__(model, x0, P0, Q, R, **common)

    def _initial_estimate(self, x0, P0):
        return GaussianEstimate(x0, P0)

    def _predict(self, est, u, t0, t1):
        fast = self._compiled()
        if fast is not None and (prior := fast.predict(est, u, t0, t1)) is not None:
            return prior
        x1, F = self.model.propagate_jacobian(est.mean, u, t0, t1)
        x1 = self._check_propagated(x1, est.mean, t1)
        F = np.asarray(F, dtype=float)
        if self._smoothing_links is not None:       # kept for the RTS smoother
            self._smoothing_step = {"F": F}
        return self._covariance_predict(est, x1, F, self._where("predict", t0, t1))

    def _correct(self, est, y, mask, R_m, u, t):
        fast = self._compiled()
        if fast is not None and (corr := fast.correct(est, y, mask, R_m, u, t)) is not None:
            return corr
        y_hat, H = self.model.output_jacobian(est.mean, u, t)
        y_hat = np.asarray(y_hat, dtype=float)
        H_m = np.asarray(H, dtype=float)[mask]
        nu = y[mask] - y_hat[mask]
        post, Ls = self._covariance_update(est, nu, H_m, mask, R_m, self._where("update", t))
        return Correction(post, y_hat, Ls)

    # ---- the hooks the square-root variant replaces -----------------------------------
    def _covariance_predict(self, est: GaussianEstimate, x1: np.ndarray, F: np.ndarray,
                            where: str) -> GaussianEstimate:
        """``P- = F P F^T + Q``."""
        P1 = symmetrize(F @ est.cov @ F.T + self.Q)
        P1, _ = self._factor(P1, f"{where}: predicted covariance")
        return GaussianEstimate(x1, P1)

    def _covariance_update(self, est: GaussianEstimate, nu, H, mask, R_m, where: str):
        """Gain by Cholesky solve, then the Joseph (or simple) covariance update."""
        P = est.cov
        PHt = P @ H.T
        S = symmetrize(H @ PHt + R_m)
        S, Ls = self._factor(S, f"{where}: innovation covariance")
        K = chol_solve_right(PHt, Ls)
        x = est.mean + K @ nu
        if self.joseph:
            P1 = joseph_update(P, K, H, R_m)
        else:
            P1 = symmetrize(P - K @ S @ K.T)
        P1, _ = self._factor(P1, f"{where}: posterior covariance")
        return GaussianEstimate(x, P1), Ls


class SquareRootEKF(EKF):
    """EKF propagating the Cholesky factor ``L`` (``P = L L^T``) by QR triangularization.

    Predict: ``L- = tria([F L+, Q^(1/2)])``. Update by the array algorithm
    (Kailath, Sayed & Hassibi, Linear Estimation, 2000, sec. 12.3)::

        tria([[R^(1/2), H L-], [0, L-]]) = [[S^(1/2), 0], [K S^(1/2), L+]]

    so ``x+ = x- + (K S^(1/2)) S^(-1/2) nu`` and ``P`` is never formed nor refactored.
    ``joseph`` does not apply (the array form is as stable as the Joseph form).
    """

    name: ClassVar[str] = "ekf-sr"
    compiled_core: ClassVar[bool] = True
    options: ClassVar[tuple[str, ...]] = ()

    def __init__(self, model, x0, P0, Q, R, *, bounds=None, repair="raise", t0: float = 0.0,
                 gate=DEFAULT_GATE, gate_mode="element", gate_limit=DEFAULT_GATE_LIMIT):
        super().__init__(model, x0, P0, Q, R, bounds=bounds, repair=repair, t0=t0, gate=gate,
                         gate_mode=gate_mode, gate_limit=gate_limit)

    def _initial_estimate(self, x0, P0):
        _, L = self._factor(P0, "P0")
        return SqrtGaussianEstimate(x0, L)

    def _covariance_predict(self, est: SqrtGaussianEstimate, x1, F, where):
        L1 = tria(np.hstack([F @ est.chol, self.Q_sqrt]))
        return SqrtGaussianEstimate(x1, self._check_chol(L1, f"{where}: predicted covariance"))

    def _covariance_update(self, est: SqrtGaussianEstimate, nu, H, mask, R_m, where):
        L = est.chol
        m, n = H.shape
        pre = np.zeros((m + n, m + n))
        pre[:m, :m] = self._R_sqrt(mask, R_m)
        pre[:m, m:] = H @ L
        pre[m:, m:] = L
        post = tria(pre)
        Ls = self._check_chol(post[:m, :m], f"{where}: innovation covariance")
        KS = post[m:, :m]
        x = est.mean + KS @ whiten(Ls, nu)
        L1 = self._check_chol(post[m:, m:], f"{where}: posterior covariance")
        return SqrtGaussianEstimate(x, L1), Ls
