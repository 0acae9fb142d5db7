"""The initial estimate and process noise of a parameter-augmented state.

The estimated parameters' initial values and their ``P0`` and ``Q`` are given in
physical units; a filter on a :class:`~fmukf.models.parameters.ParameterAugmentedModel`
holds them in the unconstrained coordinate ``zeta``: ``zeta0 = g^-1(init)`` and the
variances divided by ``g'(zeta0)^2`` (the delta method, :mod:`fmukf.models.parameters`).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from fmukf.models.parameters import ParameterAugmentedModel

__all__ = ["augmented_prior"]


def augmented_prior(model: ParameterAugmentedModel, x0: np.ndarray, P0: np.ndarray,
                    Q: np.ndarray, init: Sequence[float], P0_parameters: Sequence[float],
                    Q_parameters: Sequence[float]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``x0``, ``P0``, ``Q`` of the plant states (``P0`` and ``Q`` as diagonals or
    matrices) with the estimated parameters appended in their unconstrained coordinates:
    ``init``, ``P0_parameters`` and ``Q_parameters`` are their physical initial values
    and variances, one per :attr:`~ParameterAugmentedModel.parameter_names`. A matrix
    gets the parameters' block on its diagonal, uncorrelated with the states."""
    zeta0 = model.unconstrained(list(init))
    scale = model.derivative(zeta0) ** 2
    n, m = x0.shape[0], len(zeta0)

    def block(A, diag):
        A = np.asarray(A, dtype=float)
        if A.ndim == 1:
            return np.concatenate([A, diag])
        out = np.zeros((n + m, n + m))
        out[:n, :n] = A
        out[n:, n:] = np.diag(diag)
        return out

    return (np.concatenate([x0, zeta0]),
            block(P0, np.array(P0_parameters, dtype=float) / scale),
            block(Q, np.array(Q_parameters, dtype=float) / scale))
