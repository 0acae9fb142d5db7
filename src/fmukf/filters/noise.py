"""Validation of the covariance arguments ``P0``, ``Q`` (per state) and ``R`` (per output).

Each may be given as a 1-D array of variances (a diagonal matrix), a full 2-D
symmetric matrix, or a mapping ``{name: variance}`` covering every name.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

CovarianceLike = np.ndarray | Sequence[float] | Mapping[str, float]
"""What ``P0``, ``Q`` and ``R`` may be given as."""


def as_covariance(value: CovarianceLike, names: Sequence[str], argument: str, *,
                  what: str = "state", positive: bool = False, hint: str = "") -> np.ndarray:
    """Return ``value`` as an ``(n, n)`` symmetric matrix over ``names`` or raise ``ValueError``.

    ``positive=True`` demands a positive-definite matrix (``P0``), otherwise positive
    semi-definite is enough (``Q``, ``R``: a zero variance means "no noise there").
    Messages name ``argument`` and the offending ``what`` (state / output) by name;
    ``hint`` is appended to the message for a zero or singular matrix.
    """
    why = f" ({hint})" if hint else ""
    names = tuple(names)
    n = len(names)
    if isinstance(value, Mapping):
        unknown = [k for k in value if k not in names]
        missing = [k for k in names if k not in value]
        if unknown or missing:
            raise ValueError(
                f"{argument}: mapping must give one variance per {what} "
                f"({', '.join(names)}); unknown {unknown}, missing {missing}")
        value = [value[k] for k in names]
    try:
        M = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{argument} must be numeric (1-D variances or a 2-D matrix), "
                         f"got {type(value).__name__}") from None
    if M.ndim == 0 and n == 1:
        M = M.reshape(1)
    if M.ndim == 1:
        if M.shape[0] != n:
            raise ValueError(f"{argument} must have {n} variances, one per {what} "
                             f"({', '.join(names)}), got {M.shape[0]}")
        for i, v in enumerate(M):
            if not np.isfinite(v):
                raise ValueError(f"{argument}: variance of {what} {names[i]!r} must be finite, "
                                 f"got {v}")
            if v < 0 or (positive and v == 0):
                bound = "> 0" if positive else ">= 0"
                raise ValueError(f"{argument}: variance of {what} {names[i]!r} must be {bound}, "
                                 f"got {v}{why if v == 0 else ''}")
        return np.diag(M)
    if M.ndim != 2 or M.shape != (n, n):
        raise ValueError(f"{argument} must be a 1-D array of {n} variances or an ({n}, {n}) matrix "
                         f"over {what}s ({', '.join(names)}), got shape {M.shape}")
    bad = np.argwhere(~np.isfinite(M))
    if bad.size:
        i, j = bad[0]
        raise ValueError(f"{argument}[{names[i]!r}, {names[j]!r}] must be finite, got {M[i, j]}")
    scale = max(float(np.max(np.abs(M))), np.finfo(float).tiny)
    asym = np.abs(M - M.T)
    if np.max(asym) > 1e-12 * scale:
        i, j = np.unravel_index(np.argmax(asym), asym.shape)
        raise ValueError(f"{argument} must be symmetric: [{names[i]!r}, {names[j]!r}] = "
                         f"{M[i, j]} but [{names[j]!r}, {names[i]!r}] = {M[j, i]}")
    for i in range(n):
        if M[i, i] < 0 or (positive and M[i, i] == 0):
            bound = "> 0" if positive else ">= 0"
            raise ValueError(f"{argument}: variance of {what} {names[i]!r} must be {bound}, "
                             f"got {M[i, i]}{why if M[i, i] == 0 else ''}")
    M = 0.5 * (M + M.T)
    if _factors(M):   # positive definite: no eigendecomposition (LAPACK's threads would
        return M      # spin on the cores a threaded run is about to use)
    w, V = np.linalg.eigh(M)
    tol = 1e-12 * scale * n
    if (positive and w[0] <= 0) or w[0] < -tol:
        kind = "positive definite" if positive else "positive semi-definite"
        k = int(np.argmax(np.abs(V[:, 0])))
        raise ValueError(f"{argument} must be {kind}: smallest eigenvalue {w[0]:.3e}, its "
                         f"direction dominated by {what} {names[k]!r}{why if w[0] >= -tol else ''}")
    return M


def _factors(M: np.ndarray) -> bool:
    """Whether ``M`` has a Cholesky factor (then it is positive definite)."""
    try:
        np.linalg.cholesky(M)
    except np.linalg.LinAlgError:
        return False
    return True


def psd_sqrt(M: np.ndarray) -> np.ndarray:
    """A square root ``S`` with ``S S^T = M`` for a symmetric PSD ``M``.

    The lower Cholesky factor when ``M`` is positive definite, else ``V sqrt(max(w, 0))``
    from the eigendecomposition (a singular ``Q`` or ``R`` is valid input). Square-root
    filters only need *a* square root: they re-triangularize by QR.
    """
    try:
        return np.linalg.cholesky(M)
    except np.linalg.LinAlgError:
        w, V = np.linalg.eigh(M)
        return V * np.sqrt(np.maximum(w, 0.0))
