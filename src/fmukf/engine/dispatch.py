"""Filters' side of the compiled core: one call per predict or update where it applies.

:func:`filter_kernel` gives a stock filter (:class:`~fmukf.filters.UKF`,
:class:`~fmukf.filters.SquareRootUKF`, :class:`~fmukf.filters.EKF`,
:class:`~fmukf.filters.SquareRootEKF`) whose model has a compiled kernel a
:class:`FilterKernel`; the filter's ``_predict`` / ``_correct`` ask it first and
take the Python path when it answers ``None`` (no kernel, or numerical trouble
the Python path then reports or repairs). The measured elements arrive as the
``mask`` the filter base computed, so a per-element gate on the innovation
narrows the mask before the call.
"""

from __future__ import annotations

import numpy as np

from fmukf.filters.base import Correction
from fmukf.filters.estimates import GaussianEstimate, SqrtGaussianEstimate


class FilterKernel:
    """The compiled steps of one filter on one model's :class:`~fmukf.engine.kernel.FmuKernel`."""

    def __init__(self, filt, kernel) -> None:
        self.filter = filt
        self.kernel = kernel
        self.sqrt_form = filt.name.endswith("-sr")
        self.unscented = filt.name.startswith("ukf")
        c = np.ascontiguousarray
        self.Q, self.Qs = c(filt.Q, dtype=float), c(filt.Q_sqrt, dtype=float)
        if self.unscented:
            pts = filt.points
            self.Wm, self.Wc, self.gamma = c(pts.Wm, dtype=float), c(pts.Wc, dtype=float), pts.gamma
        self.lower, self.upper = c(filt.lower, dtype=float), c(filt.upper, dtype=float)

    def _held(self, est) -> np.ndarray:
        return est.chol if self.sqrt_form else est.cov

    def _estimate(self, mean, PL):
        return SqrtGaussianEstimate(mean, PL) if self.sqrt_form else GaussianEstimate(mean, PL)

    def predict(self, est, u, t0: float, t1: float):
        """The prior at ``t1``, or ``None`` to take the Python path."""
        k = self.kernel
        k.set_bounds(self.lower, self.upper)
        u = np.ascontiguousarray(u, dtype=float)
        if self.unscented:
            out = k.ukf_predict(est.mean, self._held(est), self.sqrt_form, u, t0, t1, self.Wm,
                                self.Wc, self.gamma, self.Q, self.Qs)
        else:
            out = k.ekf_predict(est.mean, self._held(est), self.sqrt_form, u, t0, t1, self.Q,
                                self.Qs)
        if out is None:
            return None
        self.filter.engine_steps += 1
        return self._estimate(*out)

    def correct(self, est, y, mask, R_m, u, t: float):
        """The :class:`~fmukf.filters.base.Correction`, or ``None`` to take the Python path."""
        f, k = self.filter, self.kernel
        k.set_bounds(self.lower, self.upper)
        u = np.ascontiguousarray(u, dtype=float)
        y = np.ascontiguousarray(y, dtype=float)
        imask = np.ascontiguousarray(mask, dtype=np.int32)
        R_m = np.ascontiguousarray(R_m, dtype=float)
        Rs = np.ascontiguousarray(f._R_sqrt(mask, R_m), dtype=float)
        if self.unscented:
            out = k.ukf_update(est.mean, self._held(est), self.sqrt_form, u, t, y, imask, R_m, Rs,
                               self.Wm, self.Wc, self.gamma)
        else:
            out = k.ekf_update(est.mean, self._held(est), self.sqrt_form, u, t, y, imask, R_m, Rs,
                               getattr(f, "joseph", True))
        if out is None:
            return None
        mean, PL, z, Ls, _stats = out
        f.engine_steps += 1
        return Correction(self._estimate(mean, PL), z, Ls)


def filter_kernel(filt) -> FilterKernel | None:
    """A :class:`FilterKernel` for a stock filter whose model has a compiled kernel, else ``None``."""
    from fmukf.filters.ekf import EKF, SquareRootEKF
    from fmukf.filters.sigma_points import MerweScaledSigmaPoints
    from fmukf.filters.ukf import UKF, SquareRootUKF

    if type(filt) not in (UKF, SquareRootUKF, EKF, SquareRootEKF):
        return None
    if isinstance(filt, UKF) and type(filt.points) is not MerweScaledSigmaPoints:
        return None
    kernel = filt.model.compiled_kernel()
    return None if kernel is None else FilterKernel(filt, kernel)
