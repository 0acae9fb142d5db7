"""One definition of "after settling", shared by ``fmukf run``, ``report`` and ``demo``.

A filter started from a wrong initial guess needs some time to converge; error and
consistency figures skip that transient. The samples that count are those with
``t >= t_0 + settle_time``, where ``settle_time`` defaults to
:data:`DEFAULT_SETTLE_FRACTION` of the run's span.
"""

from __future__ import annotations

import math

import numpy as np

from fmukf.errors import DataError

DEFAULT_SETTLE_FRACTION = 0.2
"""Without an explicit ``settle_time``, this fraction of the run at its start is skipped."""


def settle_time(times: np.ndarray, settle: float | None = None) -> float:
    """The settling time in s: ``settle`` checked, or the default fraction of the span."""
    times = np.asarray(times, dtype=float)
    if settle is None:
        return DEFAULT_SETTLE_FRACTION * float(times[-1] - times[0])
    if isinstance(settle, bool) or not (math.isfinite(settle) and settle >= 0):
        raise DataError(f"settle_time must be finite and >= 0 s, got {settle!r}")
    return float(settle)


def settled(times: np.ndarray, settle: float | None = None) -> tuple[np.ndarray, float]:
    """``(mask, settle_time)``: the samples after settling; raise when none is left."""
    times = np.asarray(times, dtype=float)
    s = settle_time(times, settle)
    mask = times >= times[0] + s
    if not np.any(mask):
        raise DataError(f"settle_time {s!r} s leaves no samples (the run spans "
                        f"{float(times[-1] - times[0])!r} s)")
    return mask, s


def describe(settle: float) -> str:
    """``"after settling (t >= t0 + 1.2 s)"`` for printed figures."""
    return f"after settling (t >= t0 + {settle:g} s)"
