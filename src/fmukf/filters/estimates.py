"""Immutable Gaussian estimates: ``x ~ N(mean, cov)`` and its square-root form, and what a
correction step gives."""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np


def _owned(cls, first: np.ndarray, second: np.ndarray):
    """``cls(first, second)`` over two arrays the caller made for it (float, C-contiguous,
    the right shapes, not shared), without the constructor's copies and checks: they are
    set read-only and taken as they are (the compiled core's results, once per step)."""
    first.flags.writeable = second.flags.writeable = False
    est = object.__new__(cls)
    est.__dict__.update(zip(cls.__dataclass_fields__, (first, second)))
    return est


def _frozen(a, ndim: int, what: str) -> np.ndarray:
    arr = np.array(a, dtype=float, copy=True)
    if arr.ndim != ndim:
        raise ValueError(f"{what} must be {ndim}-D, got shape {arr.shape}")
    arr.flags.writeable = False
    return arr


@dataclass(frozen=True, eq=False)
class GaussianEstimate:
    """``x ~ N(mean, cov)`` with ``mean`` ``(n,)`` and symmetric ``cov`` ``(n, n)``; read-only."""

    mean: np.ndarray
    cov: np.ndarray

    def __post_init__(self):
        mean = _frozen(self.mean, 1, "mean")
        cov = _frozen(self.cov, 2, "cov")
        if cov.shape != (mean.shape[0], mean.shape[0]):
            raise ValueError(f"cov must have shape {(mean.shape[0],) * 2}, got {cov.shape}")
        object.__setattr__(self, "mean", mean)
        object.__setattr__(self, "cov", cov)

    @property
    def std(self) -> np.ndarray:
        """Marginal standard deviations ``sqrt(diag(cov))``."""
        return np.sqrt(np.diag(self.cov))


@dataclass(frozen=True, eq=False)
class SqrtGaussianEstimate:
    """``x ~ N(mean, L L^T)`` held by its lower Cholesky factor ``chol = L``; read-only.

    Square-root filters propagate ``L`` itself (QR, rank-one updates); ``cov`` is
    formed only when asked for.
    """

    mean: np.ndarray
    chol: np.ndarray

    def __post_init__(self):
        mean = _frozen(self.mean, 1, "mean")
        chol = _frozen(self.chol, 2, "chol")
        if chol.shape != (mean.shape[0], mean.shape[0]):
            raise ValueError(f"chol must have shape {(mean.shape[0],) * 2}, got {chol.shape}")
        if np.any(np.triu(chol, 1) != 0):
            raise ValueError("chol must be lower triangular")
        object.__setattr__(self, "mean", mean)
        object.__setattr__(self, "chol", chol)

    @property
    def cov(self) -> np.ndarray:
        """``L L^T``."""
        return self.chol @ self.chol.T

    @property
    def std(self) -> np.ndarray:
        """Row norms of ``L``, i.e. ``sqrt(diag(L L^T))`` without forming the product."""
        return np.linalg.norm(self.chol, axis=1)

    def to_gaussian(self) -> GaussianEstimate:
        """The same estimate as ``GaussianEstimate(mean, L L^T)``."""
        return _owned(GaussianEstimate, self.mean, self.cov)   # both read-only, cov fresh


Estimate = GaussianEstimate | SqrtGaussianEstimate


class Correction(NamedTuple):
    """What a filter's :meth:`~fmukf.filters.base.Filter._correct` returns."""

    estimate: Estimate
    """the posterior"""
    predicted_output: np.ndarray
    """``(ny,)`` predicted output (all outputs, measured or not)"""
    innovation_chol: np.ndarray
    """``(m, m)`` lower Cholesky factor of the innovation covariance ``S``"""
    nis_and_log_det: tuple[float, float] | None = None
    """``(NIS, log det S)`` where the filter computed them already (the compiled core)"""
