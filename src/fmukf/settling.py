"""One rule for every figure: "after settling", and the mean NIS / NEES computed under it.

A filter started from a wrong initial guess needs some time to converge; error and
consistency figures skip that transient. The samples that count are those with
``t >= t_0 + settle_time``, where ``settle_time`` defaults to
:data:`DEFAULT_SETTLE_FRACTION` of the run's span. ``fmukf run``, ``report``, ``tune``,
``demo`` and the fleet summary all compute their mean NIS / NEES with
:func:`consistency` and print it with :func:`stat_line`.

Consistency (Bar-Shalom, Li & Kirubarajan, *Estimation with Applications to Tracking and
Navigation*, 2001, sec. 5.4): ``NIS_k ~ chi2(m_k)`` with ``m_k`` the measured elements of
sample ``k``, ``NEES_k ~ chi2(n)`` with ``n`` the states with a known truth. The mean of
the ``K`` samples after settling has the two-sided 95 % bounds
``chi2.ppf({0.025, 0.975}, sum_k m_k) / K`` (the samples taken as independent, so
indicative only); a sample with nothing measured (``m_k = 0``) or a NaN value does not
count.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from fmukf import chi2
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


@dataclass(frozen=True)
class ConsistencyStat:
    """The mean of NEES or NIS after settling against its chi-square 95 % bounds."""

    name: str
    dof: int
    """degrees of freedom per sample (their mean over the samples, rounded)"""
    samples: int
    mean: float
    mean_bounds: tuple[float, float]
    inside_fraction: float
    """share of the samples inside their own two-sided 95 % interval"""
    settle_time: float = 0.0

    @property
    def consistent(self) -> bool:
        return self.mean_bounds[0] <= self.mean <= self.mean_bounds[1]


def consistency(name: str, values, dof, times, settle: float | None = None
                ) -> ConsistencyStat | None:
    """``name``'s mean over the samples after settling with a finite value and ``dof > 0``
    (``dof``: one count per sample, or one for all), against its 95 % bounds; None when no
    sample counts."""
    values = np.asarray(values, dtype=float)
    dof = np.asarray(dof)
    after, s = settled(times, settle)
    ok = after & np.isfinite(values)
    ok &= np.broadcast_to(dof > 0, values.shape)
    if not np.any(ok):
        return None
    v, d = values[ok], np.broadcast_to(dof, values.shape)[ok].astype(int)
    del ok, after   # a long run's samples: keep what is live small
    K, total = v.size, int(d.sum())
    inside = 0   # per distinct dof (a few): each sample against its own 95 % interval
    for k in np.flatnonzero(np.bincount(d)):
        lo, hi = chi2.ppf(0.025, float(k)), chi2.ppf(0.975, float(k))
        mine = v[d == k]
        inside += int(np.count_nonzero((mine >= lo) & (mine <= hi)))
    return ConsistencyStat(name=name, dof=int(np.round(total / K)), samples=K,
                           mean=float(v.mean()),
                           mean_bounds=(float(chi2.ppf(0.025, total) / K),
                                        float(chi2.ppf(0.975, total) / K)),
                           inside_fraction=inside / K,
                           settle_time=s)


def number(x: float) -> str:
    """A figure as every command prints it: four significant digits."""
    return f"{x:.4g}"


def stat_line(stat: ConsistencyStat) -> str:
    """``mean NIS 1.984 (dof 2, 401 samples after settling (t >= t0 + 4 s); 95 % bounds of
    the mean [1.8, 2.2]): consistent``: how every command prints the figure."""
    verdict = "consistent" if stat.consistent else "outside the 95 % bounds"
    return (f"mean {stat.name} {number(stat.mean)} (dof {stat.dof}, {stat.samples} samples "
            f"{describe(stat.settle_time)}; 95 % bounds of the mean "
            f"[{number(stat.mean_bounds[0])}, {number(stat.mean_bounds[1])}]): {verdict}")
