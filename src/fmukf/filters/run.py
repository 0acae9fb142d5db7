"""Offline runs: a filter over logged times, inputs and measurements."""

from __future__ import annotations

import math
import time
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from fmukf.columns import GATED, INNOVATION, SD, SMOOTHED, SMOOTHED_SD, estimate_columns
from fmukf.errors import DataError
from fmukf.filters.base import Filter
from fmukf.filters.compiled import fused_run
from fmukf.filters.run_columns import RunColumns
from fmukf.filters.smoother import SmoothedEstimates, SmoothingRecord, check_lag
from fmukf.filters.smoother import smooth as _smooth
from fmukf.isolation import breadcrumb


def _frozen(a) -> np.ndarray:
    """A read-only copy; an array already read-only that owns its data, or a read-only view
    of such an array, is taken as it is (run_filter hands over the arrays it filled so)."""
    if isinstance(a, np.ndarray) and not a.flags.writeable:
        b = a.base
        if b is None or (type(b) is np.ndarray and b.base is None and not b.flags.writeable):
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
    ``smoothing_record``: what the smoother needs (``run_filter(..., keep_for_smoothing=True)``
    or ``smooth=True``; for a ``smooth`` run on the compiled core the core's arrays, a
    :class:`~fmukf.filters.smoother_record.CoreRecord`), else None; ``smoothed``: the
    smoothed estimates (``run_filter(..., smooth=True)``), else None.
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
    smoothing_record: SmoothingRecord | Any | None = None
    smoothed: SmoothedEstimates | None = None
    path: str = "python"
    """Which path ran the filter's steps: ``"compiled core"`` or ``"python"``."""
    path_reason: str | None = None
    """Why the Python path ran (one phrase), or for the core how many samples it handed
    back (numerical trouble the Python path repairs, or an event the core leaves to it);
    ``None`` where the core ran every step."""

    def __post_init__(self):
        if self.gated is None:
            object.__setattr__(self, "gated", np.zeros(np.shape(self.outputs), dtype=bool))
        for f in ("times", "means", "covs", "stds", "outputs", "innovations", "innovation_covs",
                  "nis", "nis_dof", "log_likelihoods", "gated"):
            object.__setattr__(self, f, _frozen(getattr(self, f)))
        object.__setattr__(self, "state_names", tuple(self.state_names))
        object.__setattr__(self, "output_names", tuple(self.output_names))

    @classmethod
    def _of_columns(cls, times: np.ndarray, columns: RunColumns, row0: int, state_names,
                    output_names, path: str, path_reason: str | None) -> FilterRun:
        """A run whose arrays come from a pass's sealed ``columns`` (rows ``row0 ..``), each
        made on first access (:meth:`RunColumns.frozen`); ``times`` read-only, owned."""
        run = object.__new__(cls)
        run.__dict__.update(times=times, state_names=tuple(state_names),
                            output_names=tuple(output_names), smoothing_record=None,
                            smoothed=None, path=path, path_reason=path_reason,
                            _columns=columns, _row0=row0)
        return run

    def __getattr__(self, name: str):
        # a run of FilterPass.run makes its arrays from the pass's columns on first access
        d = self.__dict__
        columns = d.get("_columns")
        if columns is None or name not in _LAZY_RUN_FIELDS:
            raise AttributeError(f"{type(self).__name__!r} object has no attribute {name!r}")
        value = d[name] = columns.frozen(name, d["_row0"])
        return value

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


_LAZY_RUN_FIELDS = frozenset(("means", "covs", "stds", "outputs", "innovations",
                              "innovation_covs", "nis", "nis_dof", "log_likelihoods", "gated"))
del FilterRun.gated   # its default lives in __init__: a lazy run's comes from __getattr__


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
    if math.isfinite(np.add.reduce(a, None)):   # a finite sum: every element is finite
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
    given the data up to ``N`` samples later. On the compiled core the core records each
    step's prior and smoother gain ``G_k`` (:mod:`fmukf.filters.smoother_record`) and, for
    a ``smooth`` run without ``keep_for_smoothing`` or ``lag``, runs the backward pass too;
    such a run keeps the core's arrays as :attr:`FilterRun.smoothing_record` (a
    :class:`~fmukf.filters.smoother_record.CoreRecord`, where one object per step would
    cost more than the run). A square-root filter's record for ``keep_for_smoothing`` or a
    ``lag`` is written by its Python steps.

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
    fixed_interval = smooth and lag is None and not keep_for_smoothing
    flow = FilterPass(filter, first=first, progress=progress, keep_for_smoothing=keep,
                      fixed_interval=fixed_interval)
    try:
        run = flow.run(times, inputs, measurements, R)
    finally:
        flow.close()
    if not keep:
        return run
    if flow.core_record and fixed_interval:   # the core's backward pass, its arrays kept
        record = flow.core_record_arrays()
        return replace(run, smoothing_record=record, smoothed=flow.smoothed(record))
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
    the end (it stops the recording, also after a failure). ``fixed_interval``: only the
    fixed-interval smoother reads the record (:meth:`smoothed`, :meth:`take_links`), which
    the core then keeps for the square-root filters too (it holds no
    :class:`~fmukf.filters.smoother.SmoothingRecord` for them).
    """

    def __init__(self, filter: Filter, *, first: str = "update",
                 progress: Callable[[int], object] | None = None,
                 keep_for_smoothing: bool = False, fixed_interval: bool = False) -> None:
        if first not in FIRST_STEPS:
            raise ValueError(f"first must be 'update' or 'predict', got {first!r}")
        self.filter = filter
        self.first = first
        self.progress = progress
        self.keep = keep_for_smoothing
        self.samples = 0
        fast = _fused(filter)
        # the core records the steps (a square-root filter's for the fixed-interval smoother
        # alone); else the Python steps write the record
        self.core_record = self.keep and fast is not None and fast.records \
            and (fixed_interval or not fast.sqrt_form)
        self._record_reason = None
        self._links = None
        if self.keep and not self.core_record:
            self._record_reason = _record_refusal(filter, fast)
            self._links = filter._start_smoothing_record()
            fast = None
        self._posteriors: list = []
        self._times: list[np.ndarray] = []
        self._link_rows: list[np.ndarray] = []   # the core's record, a chunk each
        self._fast = fast
        self._steps0 = filter.engine_steps
        self._last: tuple | None = None   # (time, input, R row) of the last sample run
        self._chunker = _Chunker()
        self.path, self.path_reason = "python", None

    def close(self) -> None:
        """Stop the smoothing record (where one is kept)."""
        if self.keep and self._links is not None:
            self.filter._stop_smoothing_record()

    def take_links(self) -> np.ndarray:
        """The core's record of the samples run since the last call (:attr:`core_record`):
        ``(K, 2 n + 2 n^2)``, row ``k`` the link into sample ``k`` (prior mean, gain of the
        step before and more; NaN where no step led there: the pass's first sample), as
        :mod:`fmukf.filters.smoother_record` reads it; these and the samples'
        posteriors and times are let go here."""
        rows, self._link_rows = self._link_rows, []
        self._posteriors, self._times = [], []
        return rows[0] if len(rows) == 1 else np.concatenate(rows)

    @property
    def rts_backward(self) -> Callable:
        """The core's backward pass (``fe_rts_backward``) where :attr:`core_record`
        (:func:`fmukf.filters.smoother_record.backward_pass`)."""
        from fmukf.filters.smoother_record import backward_pass

        return backward_pass(self._fast.kernel, self._fast.sqrt_form, self.filter.name)

    def core_record_arrays(self):
        """The core's record of the samples run (:attr:`core_record`) as a
        :class:`~fmukf.filters.smoother_record.CoreRecord`; let go here."""
        from fmukf.filters.smoother_record import CoreRecord

        times = np.concatenate(self._times)
        means = np.concatenate([p[0] for p in self._posteriors])
        covs = np.concatenate([p[1] for p in self._posteriors])
        return CoreRecord(self.filter.name, self._fast.sqrt_form, times, means, covs,
                          self.take_links())

    def smoothed(self, record=None) -> SmoothedEstimates:
        """The fixed-interval smoothed estimates of the samples run (or of ``record``, their
        :meth:`core_record_arrays`), by the core's backward pass (:attr:`core_record`)."""
        from fmukf.filters.smoother_record import smoothed_of

        r = self.core_record_arrays() if record is None else record
        return smoothed_of(self.rts_backward, r.times, r.means, r.covs, r.links)

    def record(self) -> SmoothingRecord:
        """The smoothing record of the samples run (``keep_for_smoothing``)."""
        if not self.keep:
            raise ValueError("this pass keeps no smoothing record (keep_for_smoothing=False)")
        f = self.filter
        if self.core_record:
            from fmukf.filters.smoother_record import record_of

            r = self.core_record_arrays()
            return record_of(f.name, r.times, r.means, r.covs, r.links, f.Q, f.Q_sqrt)
        links = self._links[1:] if self.first == "predict" else self._links
        points = getattr(f, "points", None)
        times = np.concatenate(self._times) if self._times else np.zeros(0)
        return SmoothingRecord(f.name, times, tuple(self._posteriors), tuple(links), f.Q,
                               f.Q_sqrt, None if points is None else points.Wc)

    def run(self, times, inputs, measurements, R=None) -> FilterRun:
        """The next samples: their :class:`FilterRun` (arguments as for :func:`run_filter`)."""
        filter = self.filter
        model = filter.model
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
        nx, ny = model.nx, model.ny
        U = _as_samples(inputs, K, model.nu, "inputs", model.input_names, allow_nan=False)
        Y = _as_samples(measurements, K, ny, "measurements", model.output_names,
                        allow_nan=True)
        R_rows = None
        if R is not None:
            Rk = _as_samples(R, K, ny, "R", model.output_names, allow_nan=True)
            R_rows = np.where(np.isnan(Rk), np.diag(filter.R), Rk)
        if start:
            t_last, u_last, r_last = self._last
            times = np.concatenate([[t_last], times])
            U = np.concatenate([u_last[None], U])
            Y = np.concatenate([np.full((1, ny), np.nan), Y])
            if R_rows is not None:
                R_rows = np.concatenate([np.diag(filter.R)[None] if r_last is None
                                         else r_last[None], R_rows])
        # strictly increasing (NaN fails the test) between finite ends: all finite; else say why
        if not (math.isfinite(times[0]) and math.isfinite(times[-1])
                and (times[1:] > times[:-1]).all()):
            _check_times(times[int(start):])
            raise DataError(f"times must be strictly increasing across chunks: times[0] = "
                            f"{float(times[1])!r} after the previous chunk's last time "
                            f"{float(times[0])!r}")
        n = times.shape[0]
        columns = RunColumns(n, nx, ny)
        if self._fast is not None:
            times = np.ascontiguousarray(times)   # (float already)
            U, Y = np.ascontiguousarray(U), np.ascontiguousarray(Y)
            if R_rows is not None:
                R_rows = np.ascontiguousarray(R_rows)
        links = np.full((n, 2 * nx + 2 * nx * nx), np.nan) if self.core_record else None
        try:
            self._rows(times, U, Y, R_rows, columns, int(start), predict_first, links)
        finally:
            breadcrumb.leave()   # the pass's FMI calls are over: the smoother's work is not one
        columns.seal()
        row0 = int(start)   # (after the first chunk, row 0 is the previous chunk's last)
        self._last = (float(times[-1]), U[-1].copy(),
                      None if R_rows is None else R_rows[-1].copy())
        times = _frozen(times[row0:] if start else times)
        self.samples += K
        if self.keep:
            self._times.append(times)
        self.path, self.path_reason = path, reason = _path(
            filter, self._record_reason, self.samples, filter.engine_steps - self._steps0)
        if path == "python" and self.samples > PYTHON_PATH_WARN_SAMPLES:
            _warn_python_path(reason)
        run = FilterRun._of_columns(times, columns, row0, model.state_names, model.output_names,
                                    path, reason)
        if links is not None:
            self._link_rows.append(links[row0:])
            self._posteriors.append((run.means, run.covs))
        return run

    def _rows(self, times, U, Y, R_rows, columns, k: int, predict_first: bool,
              links=None) -> None:
        """Fill ``columns`` at rows ``k ..`` (row ``k - 1``: the estimate the filter holds);
        ``links``: the core's smoothing record of the rows (:meth:`take_links`), or None."""
        filter, fast, progress = self.filter, self._fast, self.progress
        K = times.shape[0]
        while k < K:
            if fast is not None and (k or not predict_first):
                # the compiled core runs rows until one needs the Python path
                if progress is None:
                    stop = K
                    done = fast.run_rows(k, times, U, Y, R_rows, columns, links)
                else:
                    stop = min(K, k + self._chunker.rows)
                    began = time.perf_counter()
                    done = fast.run_rows(k, times[:stop], U[:stop], Y[:stop],
                                         None if R_rows is None else R_rows[:stop],
                                         columns, None if links is None else links[:stop])
                    self._chunker.measured(done - k, time.perf_counter() - began)
                    progress(done - k)
                k = done
                if k == stop:
                    continue
            r = None if R_rows is None else R_rows[k]
            if links is not None and k > 0:   # the core's record: this row's link from Python
                res = self._python_link(times, U, Y, r, k, links[k])
            elif k == 0 and predict_first:
                res = filter.step(filter.time, times[0], U[0], Y[0], U[0], r)
            elif k == 0:
                res = filter.update(Y[0], U[0], times[0], r)
            else:
                res = filter.step(times[k - 1], times[k], U[k - 1], Y[k], U[k], r)
            est = res.estimate
            means, covs, outputs, innovations, S, nis, dof, loglik, gated = columns.views()
            means[k], covs[k] = est.mean, est.cov
            outputs[k] = filter.output_estimate
            innovations[k], S[k] = res.innovation, res.innovation_cov
            nis[k], dof[k], loglik[k] = res.nis, res.nis_dof, res.log_likelihood
            gated[k] = res.gated
            if self._links is not None:
                self._posteriors.append(filter._est)
            k += 1
            if progress is not None:
                progress(1)

    def _python_link(self, times, U, Y, r, k: int, out: np.ndarray):
        """Row ``k`` on the Python path where the core keeps the record: its step with the
        Python record on for it, its link written to ``out`` as the core writes it
        (:func:`fmukf.filters.smoother_record.link_row`); returns the step's result."""
        from fmukf.filters.smoother_record import link_row

        filter = self.filter
        post = filter._est
        steps = filter._start_smoothing_record()
        try:
            res = filter.step(times[k - 1], times[k], U[k - 1], Y[k], U[k], r)
        finally:
            filter._stop_smoothing_record()
        points = getattr(filter, "points", None)
        link_row(post, steps[-1], None if points is None else points.Wc, filter.Q_sqrt, out)
        return res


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


def _record_refusal(filter: Filter, fast) -> str:
    """Why the Python steps write a pass's smoothing record (the core does not)."""
    refusal = filter.compiled_refusal()
    if refusal is not None:
        return refusal
    if fast is None or not fast.sqrt_form:
        return ("a smoothing record is kept (keep_for_smoothing / smooth), which the "
                "Python steps write")
    return ("a square-root filter's smoothing record is kept for keep_for_smoothing or a "
            "lag, which the Python steps write (the core records it for the fixed-interval "
            "smoother alone)")


def _path(filter: Filter, record_reason: str | None, K: int, steps: int
          ) -> tuple[str, str | None]:
    """``(path, reason)`` of a run of ``K`` samples in which the core ran ``steps`` steps
    (:attr:`FilterRun.path`); ``record_reason``: why the Python steps write the smoothing
    record, where they do."""
    if record_reason is not None:
        return "python", record_reason
    if filter._compiled() is None:
        return "python", filter.compiled_refusal()
    total = 2 * K - 1
    if steps >= total:
        return "compiled core", None
    if steps == 0:
        return "python", ("every step needed the Python path (numerical trouble it repairs, "
                          "or events the compiled core leaves to it)")
    return "compiled core", (f"{total - steps} of {total} predict/update steps ran on the "
                             f"Python path (numerical trouble it repairs, or events the "
                             f"compiled core leaves to it)")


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
    return fused_run(filter)
