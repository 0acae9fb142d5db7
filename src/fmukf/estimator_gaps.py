"""Gaps in logged data: where the offline pass refuses them, or restarts the filter after each.

A time step between the rows a filter uses longer than :data:`GAP_FACTOR` filter periods
is a gap. :func:`segments` finds them before any integration and, unless gaps are
allowed, raises :class:`~fmukf.errors.DataError` naming the rows; with gaps allowed the
filter restarts after each (:func:`restart_after_gap`) and :func:`concatenate` joins the
segments' runs into one.
"""

from __future__ import annotations

import numpy as np

from fmukf.errors import DataError
from fmukf.filters import FilterRun, SmoothedEstimates
from fmukf.spec import MAX_STEPS, FilterSpec

__all__ = ["GAP_FACTOR", "concatenate", "filter_period", "restart_after_gap", "segments"]

GAP_FACTOR = 100.0
"""A time step between the rows a filter uses longer than this many filter periods is a gap:
reported before integration (:meth:`fmukf.estimator.Estimator.run`), or, when allowed, a
filter restart."""


def filter_period(spec: FilterSpec, t: np.ndarray) -> float:
    """The filter period: the spec's, else the median step of the used rows ``t``."""
    return spec.filter_period or float(np.median(np.diff(t)))


def segments(spec: FilterSpec, t: np.ndarray, source: str, allow_gaps: bool) -> list[int]:
    """Indices (into the used rows ``t``) where the filter starts: 0 and, with
    ``allow_gaps``, after each gap; without it a gap raises :class:`DataError`."""
    if t.shape[0] < 2:
        return [0]
    dt = np.diff(t)
    period = filter_period(spec, t)
    step = spec.integrator.step
    if step and period / step > MAX_STEPS:
        raise DataError(f"{source}: the data's filter period {period:g} s with "
                        f"integrator.step = {step:g} s makes {period / step:.3g} integrator "
                        f"steps per sample, more than {MAX_STEPS:g}; use a step near "
                        f"{period / 10:g} s in {spec.source or 'the spec'}")
    gaps = np.flatnonzero(dt > GAP_FACTOR * period)
    if gaps.size == 0:
        return [0]
    if allow_gaps:
        return [0] + [int(k) + 1 for k in gaps]
    k = int(gaps[0])
    f = spec.sample_factor
    cost = (f"; predicting across it would take {dt[k] / step:.3g} integrator steps "
            f"(integrator.step = {step:g} s)" if step else "")
    raise DataError(f"{source}: a time gap of {dt[k]:.6g} s between data rows "
                    f"{k * f + 1} and {(k + 1) * f + 1} (t = {t[k]:.6g} s and "
                    f"{t[k + 1]:.6g} s), {dt[k] / period:.3g} times the filter period "
                    f"{period:g} s{cost}; {gaps.size} such gap(s) in all. Remove or "
                    f"split the data there, or allow gaps (--allow-gaps on the command "
                    f"line, Estimator.run(allow_gaps=True)) to restart the filter after "
                    f"each")


def restart_after_gap(x0: np.ndarray, P0: np.ndarray, Q: np.ndarray, n_plant: int,
                      before: FilterRun, t0: float,
                      period: float) -> tuple[np.ndarray, np.ndarray]:
    """``(x0, P0)`` of the filter restarted at ``t0`` after a gap in the data.

    ``x0``, ``P0``, ``Q`` are the initial estimate and process noise of the filter's
    state (``P0`` and ``Q`` as diagonals or matrices), whose first ``n_plant`` entries
    are the plant states and the rest estimated parameters; ``before`` is the run up to
    the gap. The plant states restart from ``x0`` and ``P0``. The estimated parameters
    carry over: a plant's load or damping does not change because the logger lost
    data. They keep the mean ``m_p`` and the marginal covariance block ``P_pp`` of the
    last estimate before the gap (filter coordinates ``zeta``), with no correlation to
    the restarted states, plus the random walk over the gap: ``Q`` is added once per
    filter period by each predict, so a gap of ``dt`` adds ``Q_pp dt / period`` (a
    Wiener process of intensity ``Q_pp / period``)::

        x0 = [x0_plant, m_p],   P0 = [[P0_plant, 0], [0, P_pp + Q_pp dt / period]]
    """
    n = n_plant
    x0 = np.array(x0, dtype=float)
    x0[n:] = before.means[-1, n:]
    P0 = np.array(P0 if P0.ndim == 2 else np.diag(P0), dtype=float)
    Q = Q if Q.ndim == 2 else np.diag(Q)
    P0[n:, :] = 0.0
    P0[:, n:] = 0.0
    P0[n:, n:] = before.covs[-1, n:, n:] + Q[n:, n:] * ((t0 - before.times[-1]) / period)
    return x0, P0


def concatenate(parts: list[FilterRun]) -> FilterRun:
    """One :class:`FilterRun` from consecutive runs (a filter restarted after gaps)."""
    fields = ("times", "means", "covs", "stds", "outputs", "innovations", "innovation_covs",
              "nis", "nis_dof", "log_likelihoods")
    stacked = {f: np.concatenate([getattr(p, f) for p in parts]) for f in fields}
    smoothed = None
    if all(p.smoothed is not None for p in parts):
        # the smoother restarts at each gap: no gain links a segment's last sample to the
        # next one's first, so that step's gain is NaN and gains[k] stays step k -> k + 1
        nx = parts[0].means.shape[1]
        no_gain = np.full((1, nx, nx), np.nan)
        gains = [g for i, p in enumerate(parts) for g in ((no_gain,) if i else ())
                 + (p.smoothed.gains,)]
        smoothed = SmoothedEstimates(**{
            f: np.concatenate([getattr(p.smoothed, f) for p in parts])
            for f in ("times", "means", "covs", "stds")}, gains=np.concatenate(gains),
            lag=parts[0].smoothed.lag)
    slow = [p for p in parts if p.path == "python"] or [p for p in parts if p.path_reason]
    return FilterRun(**stacked, state_names=parts[0].state_names,
                     output_names=parts[0].output_names,
                     gated=np.concatenate([p.gated for p in parts]), smoothed=smoothed,
                     path=slow[0].path if slow else parts[0].path,
                     path_reason=slow[0].path_reason if slow else None)
