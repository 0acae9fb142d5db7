"""Kalman-type filters on the model contract: EKF, square-root EKF, UKF, square-root UKF.

All share one interface (:class:`Filter`): ``Filter(model, x0, P0, Q, R, **options)``,
``predict(u, t0, t1)``, ``update(y, u, t)``, ``step(t0, t1, u, y)``, and the current
``estimate`` / ``mean`` / ``cov`` / ``std`` / ``output_estimate``.
"""

from fmukf.filters.base import Filter, UpdateResult
from fmukf.filters.ekf import EKF, SquareRootEKF
from fmukf.filters.gating import DEFAULT_GATE, InnovationGate
from fmukf.filters.estimates import GaussianEstimate, SqrtGaussianEstimate
from fmukf.filters.registry import FILTERS, make_filter
from fmukf.filters.run import FilterRun, run_filter
from fmukf.filters.smoother import SmoothedEstimates, SmoothingRecord, smooth
from fmukf.filters.sigma_points import MerweScaledSigmaPoints
from fmukf.filters.ukf import UKF, SquareRootUKF

__all__ = [
    "DEFAULT_GATE",
    "InnovationGate",
    "EKF",
    "FILTERS",
    "Filter",
    "FilterRun",
    "GaussianEstimate",
    "MerweScaledSigmaPoints",
    "SmoothedEstimates",
    "SmoothingRecord",
    "SqrtGaussianEstimate",
    "SquareRootEKF",
    "SquareRootUKF",
    "UKF",
    "UpdateResult",
    "make_filter",
    "run_filter",
    "smooth",
]
