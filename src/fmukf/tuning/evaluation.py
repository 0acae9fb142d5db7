"""One dataset's filter runs for a tuning: the log-likelihood at given noise entries, and
its score and Fisher information there.

With ``nu_k``, ``S_k`` the innovations and their covariances of a run, the log-likelihood
``l = sum_k -0.5 (nu_k^T S_k^-1 nu_k + log det(2 pi S_k))`` has the score
``g_i = dl / dtheta_i`` and the Fisher information (Gupta & Mehra, IEEE TAC 19, 1974;
Shumway & Stoffer, Time Series Analysis, 4th ed., sec. 6.3)::

    F_ij = sum_k 0.5 tr(S_k^-1 dS_k/dtheta_i S_k^-1 dS_k/dtheta_j)
                 + (dnu_k/dtheta_i)^T S_k^-1 dnu_k/dtheta_j

:func:`derivatives` takes both from forward differences of whole runs, one run per
entry: ``g`` from the log-likelihoods, ``dnu`` and ``dS`` from the runs' arrays.
``F`` is positive semi-definite whatever the data, which makes the scoring step of
:mod:`fmukf.tuning.scoring` an ascent direction; it is computed where the runs are
(a fleet's worker), so only ``n`` numbers and an ``n x n`` matrix travel.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from fmukf.errors import FmukfError
from fmukf.tuning.entries import TuneEntry

__all__ = ["Prepared", "Evaluation", "prepare", "evaluate", "derivatives", "SerialEvaluator",
           "DIFFERENCE_STEP"]

DIFFERENCE_STEP = 1e-3
"""Forward-difference step in the log of an entry (a 0.1 % change of the variance)."""


@dataclass(frozen=True)
class Prepared:
    """One dataset's arrays as the filter reads them (every ``sample_factor``-th row);
    ``after``: the samples after settling, over which the printed mean NIS is taken
    (:mod:`fmukf.settling`; None: all)."""

    time: np.ndarray
    U: np.ndarray
    Y: np.ndarray
    Rk: np.ndarray | None
    after: np.ndarray | None = None
    settle_time: float = 0.0


@dataclass(frozen=True, eq=False)
class Evaluation:
    """A filter run's figures: log-likelihood (NaN: the run failed, ``failure`` says
    why), the NIS sum, count and degrees of freedom of its finite NIS values, and from
    :func:`derivatives` the score and Fisher information over the free entries."""

    log_likelihood: float
    nis_sum: float = 0.0
    nis_count: int = 0
    nis_dof: int = 0
    failure: str = ""
    score: np.ndarray | None = None
    fisher: np.ndarray | None = None

    def __add__(self, other: Evaluation) -> Evaluation:
        def add(a, b):
            return None if a is None or b is None else a + b

        return Evaluation(self.log_likelihood + other.log_likelihood,
                          self.nis_sum + other.nis_sum, self.nis_count + other.nis_count,
                          self.nis_dof + other.nis_dof, self.failure or other.failure,
                          add(self.score, other.score), add(self.fisher, other.fisher))


def prepare(est, data: Mapping[str, Any], source: str,
            settle_time: float | None = None) -> Prepared:
    """``data``'s columns for ``est``'s filter; a time gap is refused (naming the rows).
    ``settle_time`` (default: the rule of :mod:`fmukf.settling`) marks the samples the
    mean NIS is taken over."""
    from fmukf.estimator_data import table_arrays
    from fmukf.estimator_gaps import segments
    from fmukf.settling import settled

    time, U, Y, Rk = table_arrays(est.spec, est.input_names, est.output_names, data, source)
    rows = np.arange(0, time.shape[0], est.spec.sample_factor)
    segments(est.spec, time[rows], source, allow_gaps=False)
    after, settle = settled(time[rows], settle_time)
    return Prepared(time[rows], U[rows], Y[rows], None if Rk is None else Rk[rows], after,
                    settle)


def _run(est, prepared: Prepared, entries: Sequence[TuneEntry], theta: np.ndarray, gate: bool):
    """The filter run over ``prepared`` with the entries at ``exp(theta)`` (``-inf``: 0),
    the other noise entries as ``est`` has them; the gate off unless ``gate``."""
    from fmukf.filters import run_filter

    Q0, R0 = est.Q, est.R
    Q, R = np.array(Q0, dtype=float), np.array(R0, dtype=float)
    for e, v in zip(entries, np.exp(theta)):
        M = Q if e.kind == "Q" else R
        i = (est.state_names if e.kind == "Q" else est.output_names).index(e.name)
        if e.kind == "Q" and e.name in est.parameter_names:   # physical -> filter coordinate
            j = est.parameter_names.index(e.name)
            n = len(est.state_names) - len(est.parameter_names)
            v = v / est.model.derivative(est.x0[n:])[j] ** 2
        if M.ndim == 1:
            M[i] = v
        else:
            M[i, i] = v
    est.Q, est.R = Q, R
    saved = est.gate
    if not gate:
        est.gate = {n: False for n in est.output_names}
    try:
        return run_filter(est.new_filter(t0=float(prepared.time[0])), prepared.time,
                          prepared.U, prepared.Y, prepared.Rk)
    finally:
        est.gate = saved
        est.Q, est.R = Q0, R0


def _figures(run, after: np.ndarray | None = None) -> Evaluation:
    """The run's log-likelihood (every sample) and its NIS figures over the samples after
    settling (``after``; the rule of :func:`fmukf.settling.consistency`)."""
    ok = np.isfinite(run.nis) & (run.nis_dof > 0)
    if after is not None:
        ok &= after
    ll = float(run.log_likelihood)
    return Evaluation(ll if math.isfinite(ll) else math.nan, float(np.sum(run.nis[ok])),
                      int(ok.sum()), int(np.sum(run.nis_dof[ok])),
                      "" if math.isfinite(ll) else "the log-likelihood is not finite")


def evaluate(est, prepared: Prepared, entries: Sequence[TuneEntry], theta: np.ndarray,
             gate: bool) -> Evaluation:
    """One filter run over ``prepared`` with the entries at ``exp(theta)`` (``-inf``: 0;
    the other noise entries as ``est`` has them); the gate off unless ``gate``. A failed
    run (lost definiteness, a failed integration) gives a NaN log-likelihood and the
    reason in ``failure``; a failed gated run raises."""
    from fmukf.messages import failure_line

    try:
        run = _run(est, prepared, entries, theta, gate)
    except FmukfError as exc:
        if gate:
            raise
        return Evaluation(math.nan, failure=failure_line(exc))
    return _figures(run, prepared.after)


def derivatives(est, prepared: Prepared, entries: Sequence[TuneEntry], theta: np.ndarray,
                moves: Sequence[tuple[int, float, float]]) -> Evaluation:
    """The run at ``theta`` (gate off) with the score and Fisher information (module
    docstring) by forward differences: per move ``(j, t, step)`` one run with entry ``j``
    at ``exp(t)``, differenced over ``step`` (``DIFFERENCE_STEP`` in the log of a positive
    entry; a variance, in the entry's units, for one at 0). A difference run that fails
    leaves that move's score and information 0; a failed run at ``theta`` gives a NaN
    log-likelihood (``failure`` says why)."""
    from fmukf.messages import failure_line

    try:
        base = _run(est, prepared, entries, theta, False)
    except FmukfError as exc:
        return Evaluation(math.nan, failure=failure_line(exc))
    figures = _figures(base, prepared.after)
    if not math.isfinite(figures.log_likelihood):
        return figures
    n = len(moves)
    score, dnu, dS = np.zeros(n), [], []
    nu0, S0 = base.innovations, base.innovation_covs
    for i, (j, t_j, step) in enumerate(moves):
        t = np.array(theta, dtype=float)
        t[j] = t_j
        try:
            run = _run(est, prepared, entries, t, False)
        except FmukfError:
            run = None
        if run is None or not math.isfinite(run.log_likelihood):
            dnu.append(np.zeros_like(nu0))
            dS.append(np.zeros_like(S0))
            continue
        score[i] = (run.log_likelihood - base.log_likelihood) / step
        dnu.append((run.innovations - nu0) / step)
        dS.append((run.innovation_covs - S0) / step)
    fisher = _fisher(nu0, S0, np.stack(dnu), np.stack(dS)) if n else np.zeros((0, 0))
    return Evaluation(figures.log_likelihood, figures.nis_sum, figures.nis_count,
                      figures.nis_dof, score=score, fisher=fisher)


def _fisher(nu0: np.ndarray, S0: np.ndarray, dnu: np.ndarray, dS: np.ndarray) -> np.ndarray:
    """``F`` (module docstring) from the innovations ``nu0`` ``(K, ny)``, their covariances
    ``S0`` ``(K, ny, ny)`` (NaN where not measured) and their derivatives ``dnu``
    ``(n, K, ny)``, ``dS`` ``(n, K, ny, ny)``; the rows grouped by which outputs they
    measure."""
    n = dnu.shape[0]
    F = np.zeros((n, n))
    measured = np.isfinite(nu0)
    patterns, which = np.unique(measured, axis=0, return_inverse=True)
    which = which.reshape(-1)
    for p, mask in enumerate(patterns):
        if not mask.any():
            continue
        rows = np.flatnonzero(which == p)
        idx = np.flatnonzero(mask)
        S = S0[np.ix_(rows, idx, idx)]
        Sinv = np.linalg.inv(S)
        d_nu = dnu[:, rows][:, :, idx]
        d_S = dS[:, rows][:, :, idx][:, :, :, idx]
        A = np.einsum("kab,jkbc->jkac", Sinv, d_S)
        F += 0.5 * np.einsum("ikab,jkba->ij", A, A)
        F += np.einsum("ika,kab,jkb->ij", d_nu, Sinv, d_nu)
    F = 0.5 * (F + F.T)
    return np.where(np.isfinite(F), F, 0.0)


class SerialEvaluator:
    """The summed :class:`Evaluation` over datasets, one filter run after another in this
    process (``datasets``: ``(columns, source)`` pairs)."""

    parallel = False

    def __init__(self, est, datasets: Sequence[tuple[Mapping[str, Any], str]],
                 entries: Sequence[TuneEntry], settle_time: float | None = None):
        self.est, self.entries = est, tuple(entries)
        self.prepared = [prepare(est, data, source, settle_time) for data, source in datasets]
        self.datasets = len(self.prepared)
        self.runs = 0
        self.settle_time = (self.prepared[0].settle_time if len(self.prepared) == 1
                            else settle_time)

    def __call__(self, thetas: Sequence[np.ndarray], gate: bool) -> list[Evaluation]:
        out = []
        for theta in thetas:
            total = None
            for p in self.prepared:
                e = evaluate(self.est, p, self.entries, np.asarray(theta, dtype=float), gate)
                total = e if total is None else total + e
            out.append(total)
        self.runs += len(thetas) * len(self.prepared)
        return out

    def derivatives(self, theta: np.ndarray, moves: Sequence[tuple[int, float, float]]
                    ) -> Evaluation:
        """The summed :func:`derivatives` over the datasets."""
        total = None
        for p in self.prepared:
            e = derivatives(self.est, p, self.entries, np.asarray(theta, dtype=float), moves)
            total = e if total is None else total + e
        self.runs += (len(moves) + 1) * len(self.prepared)
        return total

    def measured(self) -> np.ndarray:
        """Per output of the model, whether any dataset holds a finite measurement of it."""
        return np.any([np.isfinite(p.Y).any(axis=0) for p in self.prepared], axis=0)
