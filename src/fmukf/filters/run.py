"""Offline runs: a filter over logged times, inputs and measurements."""

from __future__ import annotations

import math
import time
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace

import numpy as np

from fmukf.columns import GATED, INNOVATION, SD, SMOOTHED, SMOOTHED_SD, estimate_columns
from fmukf.errors import DataError
from fmukf.filters.base import Filter
from fmukf.filters.smoother import SmoothedEstimates, SmoothingRecord, check_lag
from fmukf.filters.smoother import smooth as _smooth
from fmukf.isolation import breadcrumb


def _frozen(a) -> np.ndarray:
    """A read-only copy; an array already read-only that owns its data is taken as it is
    (run_filter hands over the arrays it filled so)."""
    if isinstance(a, np.ndarray) and a.base is None and not a.flags.writeable:
        return a
    a = np.array(a, copy=True)
    a.flags.writeable = False
    return a


@dataclass(frozen=True, eq=False)
class FilterRun:
    """Every step of a filter run, stacked over the ``K`` samples (read-only arrays).

    ``means``, ``stds`` ``(K, nx)``; ``covs`` ``(K, nx, nx)``: posterior at each sample.
    ``outputs`` ``(K, ny)``: model outputs at the posterior mean.
    ``innovations`` ``(K, ny)`` and ``innovation_covs`` ``(K, ny, ny)``: NaN where an
    output was not measured. ``nis`` ``(K,)`` (NaN for an all-NaN row), ``nis_dof``
    ``(K,)`` measured elements, ``log_likelihoods`` ``(K,)`` increments
    ``-0.5 (NIS + log det(2 pi S))``; :attr:`log_likelihood` is their sum.
    ``gated`` ``(K, ny)``: measured elements the innovation gate rejected.
    ``path`` / ``path_reason``: which path ran the steps and why (see the fields).
    ``smoothing_record``: what the smoother needs (``run_filter(..., keep_for_smoothing=True)``),
    else None; ``smoothed``: the smoothed estimates (``run_filter(..., smooth=True)``), else None.
    """

    times: np.ndarray
    means: np.ndarray
    covs: np.ndarray
    stds: np.ndarray
    outputs: np.ndarray
    innovations: np.ndarray
    innovation_covs: np.ndarray
    nis: np.ndarray
    nis_dof: np.ndarray
    log_likelihoods: np.ndarray
    state_names: tuple[str, ...]
    output_names: tuple[str, ...]
    gated: np.ndarray | None = None
    smoothing_record: SmoothingRecord | None = None
    smoothed: SmoothedEstimates | None = None
    path: str = "python"
    """Which path ran the filter's steps: ``"compiled core"`` or ``"python"``."""
    path_reason: str | None = None
    """Why the Python path ran (one phrase), or for the core how many samples it handed
    back (steps that held an event); ``None`` where the core ran every step."""

    def __post_init__(self):
        if self.gated is None:
            object.__setattr__(self, "gated", np.zeros(np.shape(self.outputs), dtype=bool))
        for f in ("times", "means", "covs", "stds", "outputs", "innovations", "innovation_covs",
                  "nis", "nis_dof", "log_likelihoods", "gated"):
            object.__setattr__(self, f, _frozen(getattr(self, f)))
        object.__setattr__(self, "state_names", tuple(self.state_names))
        object.__setattr__(self, "output_names", tuple(self.output_names))

    @property
    def log_likelihood(self) -> float:
        """Total log-likelihood ``sum_k log p(y_k | y_1..k-1)`` of the measured data."""
        return float(np.sum(self.log_likelihoods))

    @property
    def gated_rows(self) -> np.ndarray:
        """Indices of the samples where the gate rejected at least one element."""
        return np.flatnonzero(np.any(self.gated, axis=1))

    def to_table(self, parameters: Sequence[str] = ()) -> dict[str, np.ndarray]:
        """Columns ``time``, states, ``<state>:sd``, outputs, ``<output>:innovation``,
        ``<output>:gated`` (1 where the gate rejected that measurement, else 0), ``nis``;
        with :attr:`smoothed`, ``<state>:smoothed`` and ``<state>:smoothed_sd`` after the
        ``<state>:sd`` columns.

        Names as :func:`fmukf.columns.estimate_columns` gives them (``parameters``: the
        estimated parameters among the states): an output named like a state (or
        ``time``, ``nis``) has the columns ``<output>:output``,
        ``<output>:output:innovation`` and ``<output>:output:gated``.
        """
        states, outputs = estimate_columns(self.state_names, self.output_names, parameters)
        table: dict[str, np.ndarray] = {"time": self.times}
        for i, name in enumerate(states):
            table[name] = self.means[:, i]
        for i, name in enumerate(states):
            table[name + SD] = self.stds[:, i]
        if self.smoothed is not None:
            for i, name in enumerate(states):
                table[name + SMOOTHED] = self.smoothed.means[:, i]
            for i, name in enumerate(states):
                table[name + SMOOTHED_SD] = self.smoothed.stds[:, i]
        for i, name in enumerate(outputs):
            table[name] = self.outputs[:, i]
        for i, name in enumerate(outputs):
            table[name + INNOVATION] = self.innovations[:, i]
        for i, name in enumerate(outputs):
            table[name + GATED] = self.gated[:, i].astype(float)
        table["nis"] = self.nis
        return table


def _as_samples(a, K: int, n: int, what: str, names, allow_nan: bool) -> np.ndarray:
    if a is None:
        if n == 0:
            return np.zeros((K, 0))
        raise DataError(f"{what} are required: {n} column(s) ({', '.join(names)})")
    a = np.asarray(a, dtype=float)
    if a.ndim == 1 and n == 1:
        a = a[:, None]
    if a.shape != (K, n):
        raise DataError(f"{what} must have shape ({K}, {n}) (one row per time, columns "
                        f"{', '.join(names) or 'none'}), got {a.shape}")
    if not allow_nan and math.isfinite(a.sum()):   # a finite sum: every element is finite
        return a
    bad = np.isinf(a) if allow_nan else ~np.isfinite(a)
    if bad.any():
        k, j = np.argwhere(bad)[0]
        hint = "; use NaN for 'not measured'" if allow_nan else "; inputs must be finite"
        raise DataError(f"{what}: column {names[j]!r} row {k} is {a[k, j]}{hint}")
    return a


def _check_times(times: np.ndarray) -> None:
    """Raise the :class:`DataError` that says what is wrong with ``times``."""
    if not np.isfinite(times).all():
        k = int(np.flatnonzero(~np.isfinite(times))[0])
        raise DataError(f"times must be finite; row {k} is {times[k]}")
    steps = np.diff(times)
    if (steps <= 0).any():
        k = int(np.flatnonzero(steps <= 0)[0])
        raise DataError(f"times must be strictly increasing: times[{k}] = {float(times[k])!r}, "
                        f"times[{k + 1}] = {float(times[k + 1])!r}")


FIRST_STEPS = ("update", "predict")
"""What :func:`run_filter` does at sample 0 (its ``first`` argument)."""


def run_filter(filter: Filter, times, inputs, measurements, R=None, *,
               keep_for_smoothing: bool = False, smooth: bool = False,
               lag: int | None = None, first: str = "update",
               progress: Callable[[int], object] | None = None) -> FilterRun:
    """Run ``filter`` over samples ``k = 0..K-1`` and collect every step.

    ``times`` ``(K,)`` strictly increasing; ``inputs`` ``(K, nu)`` (``None`` when the
    model has no inputs); ``measurements`` ``(K, ny)``, NaN = not measured.
    Sample ``k >= 1`` predicts from ``times[k-1]`` to ``times[k]`` with ``inputs[k-1]``
    held, then updates with ``measurements[k]`` (and ``inputs[k]`` for outputs with
    direct feedthrough). ``R`` ``(K, ny)``, optional: a measurement-noise variance per
    sample (time-varying ``R``; NaN = the filter's own).

    ``first``: sample 0 with ``"update"`` (default) is an update only: the filter's
    current estimate is taken as the prior at ``times[0]``. With ``"predict"`` it is a
    predict and an update like every other sample (filterpy's convention: ``x``, ``P``
    are the estimate before the first measurement): it predicts from the filter's time
    (its ``t0``, which must be earlier than ``times[0]``) to ``times[0]`` with
    ``inputs[0]`` held.

    ``keep_for_smoothing`` keeps each step's prior and Jacobian (EKFs) or sigma-point
    deviations (UKFs) in :attr:`FilterRun.smoothing_record` (memory ``~ K (2 nx + 1) nx``
    floats) for :func:`fmukf.filters.smoother.smooth`; ``smooth`` implies it and fills
    :attr:`FilterRun.smoothed` with the fixed-interval smoothed estimates, or with a
    ``lag`` of ``N`` samples (which implies ``smooth``) the fixed-lag ones: each sample
    given the data up to ``N`` samples later. Recording needs the filter's own
    ``predict`` at every step, so a run that records goes step by step through this
    loop (a compiled whole-run path, where there is one, does not record).

    ``progress``: called with the number of samples done since its last call, between
    runs of the compiled core sized to about :data:`PROGRESS_SECONDS` each (and after
    each sample of the Python path). A run over samples given a chunk at a time is a
    :class:`FilterPass`.
    """
    if first not in FIRST_STEPS:
        raise ValueError(f"first must be 'update' or 'predict', got {first!r}")
    check_lag(lag)
    smooth = smooth or lag is not None
    keep = keep_for_smoothing or smooth
    flow = FilterPass(filter, first=first, progress=progress, keep_for_smoothing=keep)
    try:
        run = flow.run(times, inputs, measurements, R)
    finally:
        flow.close()
    if not keep:
        return run
    record = flow.record()
    return replace(run, smoothing_record=record,
                   smoothed=_smooth(record, lag) if smooth else None)


PROGRESS_SECONDS = 0.2
"""About how long one compiled run of rows lasts where progress is reported: the rows per
run adapt to the measured speed."""


class _Chunker:
    """Rows per compiled call, adapted so that a call lasts about :data:`PROGRESS_SECONDS`."""

    def __init__(self) -> None:
        self.rows = 64

    def measured(self, rows: int, seconds: float) -> None:
        if rows > 0 and seconds > 0:
            want = rows * PROGRESS_SECONDS / seconds
            self.rows = int(min(max(want, 1), 4 * self.rows, 1 << 20))


class FilterPass:
    """One filter run over samples handed in consecutive chunks, the filter's state carried
    across: :meth:`run` for each chunk returns its :class:`FilterRun`, and the chunks'
    runs equal one :func:`run_filter` call over all the samples bit for bit (means,
    covariances, gate marks and the gate's recovery state, NIS, log-likelihoods).

    A chunk after the first is run with the previous chunk's last sample put before it,
    so that its first sample predicts from there as in one run (on the compiled core,
    ``fe_run`` resumes at row 1 from the estimate the filter holds). ``first``,
    ``progress`` as for :func:`run_filter`; :attr:`path` / :attr:`path_reason` describe
    the samples run so far. ``keep_for_smoothing`` records what
    :func:`fmukf.filters.smoother.smooth` needs (:meth:`record`); call :meth:`close` at
    the end (it stops the recording, also after a failure).
    """

    def __init__(self, filter: Filter, *, first: str = "update",
                 progress: Callable[[int], object] | None = None,
                 keep_for_smoothing: bool = False) -> None:
        if first not in FIRST_STEPS:
            raise ValueError(f"first must be 'update' or 'predict', got {first!r}")
        self.filter = filter
        self.first = first
        self.progress = progress
        self.keep = keep_for_smoothing
        self.samples = 0
        self._links = filter._start_smoothing_record() if self.keep else None
        self._posteriors: list = []
        self._times: list[np.ndarray] = []
        self._fast = None if self.keep else _fused(filter)   # the Python steps record
        self._steps0 = filter.engine_steps
        self._last: tuple | None = None   # (time, input, R row) of the last sample run
        self._chunker = _Chunker()
        self.path, self.path_reason = "python", None

    def close(self) -> None:
        """Stop the smoothing record (where one is kept)."""
        if self.keep and self._links is not None:
            self.filter._stop_smoothing_record()

    def record(self) -> SmoothingRecord:
        """The smoothing record of the samples run (``keep_for_smoothing``)."""
        if not self.keep:
            raise ValueError("this pass keeps no smoothing record (keep_for_smoothing=False)")
        f = self.filter
        links = self._links[1:] if self.first == "predict" else self._links
        points = getattr(f, "points", None)
        times = np.concatenate(self._times) if self._times else np.zeros(0)
        return SmoothingRecord(f.name, times, tuple(self._posteriors), tuple(links), f.Q,
                               f.Q_sqrt, None if points is None else points.Wc)

    def run(self, times, inputs, measurements, R=None) -> FilterRun:
        """The next samples: their :class:`FilterRun` (arguments as for :func:`run_filter`)."""
        filter, model = self.filter, self.filter.model
        times = np.asarray(times, dtype=float).reshape(-1)
        K = times.shape[0]
        if K == 0:
            raise DataError("times is empty; need at least one sample")
        start = self._last is not None   # row 0 of the arrays below: the last sample run
        predict_first = self.first == "predict" and not start
        if predict_first and not filter.time < times[0]:
            raise ValueError(f"first='predict' predicts from the filter's time to times[0] = "
                             f"{float(times[0])!r}, but the filter's estimate is at t = "
                             f"{filter.time!r}; make the filter with an earlier t0 (e.g. "
                             f"times[0] minus the sample period)")
        U = _as_samples(inputs, K, model.nu, "inputs", model.input_names, allow_nan=False)
        Y = _as_samples(measurements, K, model.ny, "measurements", model.output_names,
                        allow_nan=True)
        Rk = None if R is None else _as_samples(R, K, model.ny, "R", model.output_names,
                                                allow_nan=True)
        R_rows = None if Rk is None else np.where(np.isnan(Rk), np.diag(filter.R), Rk)
        if start:
            t_last, u_last, r_last = self._last
            times = np.concatenate([[t_last], times])
            U = np.concatenate([u_last[None], U])
            Y = np.concatenate([np.full((1, model.ny), np.nan), Y])
            if R_rows is not None:
                R_rows = np.concatenate([np.diag(filter.R)[None] if r_last is None
                                         else r_last[None], R_rows])
        steps = times[1:] - times[:-1]
        # strictly increasing (NaN fails the test) between finite ends: all finite; else say why
        if not (math.isfinite(times[0]) and math.isfinite(times[-1]) and (steps > 0).all()):
            _check_times(times[int(start):])
            raise DataError(f"times must be strictly increasing across chunks: times[0] = "
                            f"{float(times[1])!r} after the previous chunk's last time "
                            f"{float(times[0])!r}")
        n = times.shape[0]
        nx, ny = model.nx, model.ny
        columns = (np.empty((n, nx)), np.empty((n, nx, nx)), np.empty((n, ny)),
                   np.empty((n, ny)), np.empty((n, ny, ny)), np.empty(n),
                   np.empty(n, dtype=int), np.empty(n), np.zeros((n, ny), dtype=bool))
        if self._fast is not None:
            times, U, Y = (np.ascontiguousarray(a, dtype=float) for a in (times, U, Y))
            if R_rows is not None:
                R_rows = np.ascontiguousarray(R_rows)
        try:
            self._rows(times, U, Y, R_rows, columns, int(start), predict_first)
        finally:
            breadcrumb.leave()   # the pass's FMI calls are over: the smoother's work is not one
        if start:
            columns = tuple(np.ascontiguousarray(c[1:]) for c in columns)
            times = times[1:]
        self._last = (float(times[-1]), U[-1].copy(),
                      None if R_rows is None else R_rows[-1].copy())
        self.samples += K
        if self.keep:
            self._times.append(times.copy())
        means, covs, outputs, innovations, S, nis, dof, loglik, gated = columns
        stds = np.sqrt(covs.diagonal(0, 1, 2))
        for a in (*columns, stds):
            a.flags.writeable = False   # owned and filled here: FilterRun need not copy them
        self.path, self.path_reason = _path(filter, self.keep, self.samples,
                                            filter.engine_steps - self._steps0)
        if self.path == "python" and self.samples > PYTHON_PATH_WARN_SAMPLES:
            _warn_python_path(self.path_reason)
        return FilterRun(times, means, covs, stds, outputs, innovations, S, nis, dof, loglik,
                         model.state_names, model.output_names, gated, None, None, self.path,
                         self.path_reason)

    def _rows(self, times, U, Y, R_rows, columns, k: int, predict_first: bool) -> None:
        """Fill ``columns`` at rows ``k ..`` (row ``k - 1``: the estimate the filter holds)."""
        filter, fast, progress = self.filter, self._fast, self.progress
        means, covs, outputs, innovations, S, nis, dof, loglik, gated = columns
        K = times.shape[0]
        while k < K:
            if fast is not None and (k or not predict_first):
                # the compiled core runs rows until one needs the Python path
                stop = K if progress is None else min(K, k + self._chunker.rows)
                began = time.perf_counter()
                done = fast.run_rows(k, times[:stop], U[:stop], Y[:stop],
                                     None if R_rows is None else R_rows[:stop],
                                     tuple(c[:stop] for c in columns))
                if progress is not None:
                    self._chunker.measured(done - k, time.perf_counter() - began)
                    progress(done - k)
                k = done
                if k == stop:
                    continue
            r = None if R_rows is None else R_rows[k]
            if k == 0 and predict_first:
                res = filter.step(filter.time, times[0], U[0], Y[0], U[0], r)
            elif k == 0:
                res = filter.update(Y[0], U[0], times[0], r)
            else:
                res = filter.step(times[k - 1], times[k], U[k - 1], Y[k], U[k], r)
            est = res.estimate
            means[k], covs[k] = est.mean, est.cov
            outputs[k] = filter.output_estimate
            innovations[k], S[k] = res.innovation, res.innovation_cov
            nis[k], dof[k], loglik[k] = res.nis, res.nis_dof, res.log_likelihood
            gated[k] = res.gated
            if self.keep:
                self._posteriors.append(filter._est)
            k += 1
            if progress is not None:
                progress(1)


PYTHON_PATH_WARN_SAMPLES = 1000
"""A Python-path run of more samples than this warns (once per reason and process)."""

_WARNED: set[str] = set()


class PythonPathWarning(UserWarning):
    """A long filter run took the Python path (10-1000x slower than the compiled core)."""


def _warn_python_path(reason: str) -> None:
    if reason in _WARNED:
        return
    _WARNED.add(reason)
    warnings.warn(f"fmukf: the filter ran on the Python path (10-1000x slower than the "
                  f"compiled core): {reason}", PythonPathWarning, stacklevel=3)


def _path(filter: Filter, keep: bool, K: int, steps: int) -> tuple[str, str | None]:
    """``(path, reason)`` of a run of ``K`` samples in which the core ran ``steps`` steps
    (:attr:`FilterRun.path`)."""
    if keep:
        reason = ("a smoothing record is kept (keep_for_smoothing / smooth), which the "
                  "Python steps write")
        return "python", reason
    if filter._compiled() is None:
        return "python", filter.compiled_refusal()
    total = 2 * K - 1
    if steps >= total:
        return "compiled core", None
    if steps == 0:
        return "python", "every step needed the Python path (numerical trouble or events)"
    return "compiled core", (f"{total - steps} of {total} predict/update steps ran on the "
                             f"Python path (steps that held an event, or numerical trouble)")


def _fused(filter: Filter):
    """The compiled core's whole-run loop for ``filter`` (:mod:`fmukf.filters.compiled`), or
    ``None``.

    Only while the shared filter base has exactly the options the compiled loop
    implements (bounds, repair, t0, gate, gate_mode, gate_limit): a new common option turns the
    loop off until it learns it, and rows go through ``Filter.update`` (still on the
    compiled single steps).
    """
    if Filter.common_options != ("bounds", "repair", "t0", "gate", "gate_mode", "gate_limit"):
        return None
    from fmukf.filters.compiled import fused_run

    return fused_run(filter)
