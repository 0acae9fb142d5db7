"""Standard deviations of a filter run's estimated outputs, to first order.

``sqrt(diag(H P H^T))`` per sample with ``H = dh/dx`` at the posterior mean: the
first-order standard deviation of the outputs ``h(x)`` under the estimate
``N(m, P)`` (exact for linear ``h``).
"""

from __future__ import annotations

import numpy as np

from fmukf.filters.run import FilterRun
from fmukf.models.base import Model

__all__ = ["output_stds"]


def output_stds(model: Model, run: FilterRun, U: np.ndarray) -> np.ndarray:
    """``(K, ny)`` standard deviations of the estimated outputs of ``run`` on ``model``
    (``U`` the inputs at its samples); in the compiled core (:mod:`fmukf.engine`) where
    the model has one, else from ``model.output_jacobian`` per sample."""
    kernel = model.compiled_kernel()
    if kernel is not None:
        return kernel.output_stds(run.times, U, run.means, run.covs)
    out = np.empty((run.times.shape[0], len(model.output_names)))
    for k, (t, x, P) in enumerate(zip(run.times, run.means, run.covs)):
        _, H = model.output_jacobian(x, U[k], float(t))
        H = np.asarray(H, dtype=float)
        out[k] = np.sqrt(np.maximum(np.einsum("ij,jk,ik->i", H, P, H), 0.0))
    return out
