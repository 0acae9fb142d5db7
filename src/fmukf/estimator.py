"""The estimator block: a filter spec made live (FMU model + filter), online and offline.

:class:`Estimator` loads the spec's FMU with its integrator and parameter overrides,
builds the spec's filter on it, and then offers

* :meth:`Estimator.step` for use inside a controller loop: one call per clock
  sample, returning the current estimate;
* :meth:`Estimator.run` for the offline pass over a logged table (what
  ``fmukf run`` does), returning an :class:`EstimatorRun`.

Both follow the design's time-step convention on the filter's own clock, which
ticks on every ``sample_factor``-th sample ``k = 0, f, 2f, ...``::

    k = 0:   update(y[0], u[0], t[0])                  (initial correction)
    k > 0:   predict(u[k-f], t[k-f], t[k])             (input of the last filter sample held)
             update(y[k], u[k], t[k])

so a run with sample factor ``f`` equals a run with factor 1 on every ``f``-th row,
and ``step`` called once per row gives the same estimates as ``run`` on the table.
"""

from __future__ import annotations

import inspect
import math
import os
import warnings
from collections.abc import Mapping
from typing import Any

import numpy as np

from fmukf.errors import DataError, FmukfError, SpecError
from fmukf.estimator_data import TRUE_SUFFIX, table_arrays, true_states
from fmukf.estimator_gaps import concatenate, filter_period, restart_after_gap, segments
from fmukf.estimator_run import EstimatorRun
from fmukf.filters import (
    DEFAULT_GATE,
    UKF,
    Filter,
    FilterRun,
    GaussianEstimate,
    UpdateResult,
    make_filter,
    run_filter,
)
from fmukf.filters.output_stds import output_stds
from fmukf.filters.run import FIRST_STEPS
from fmukf.filters.smoother import check_lag
from fmukf.isolation import breadcrumb
from fmukf.isolation.process import in_worker
from fmukf.models import load_fmu_model
from fmukf.models.base import Model

_FLOAT = np.dtype(float)
from fmukf.spec import (
    ADAPTIVE_ALPHA,
    ADAPTIVE_INTEGRATORS,
    MIN_ADAPTIVE_ALPHA,
    FilterSpec,
)

__all__ = ["Estimator", "EstimatorRun", "TRUE_SUFFIX"]

DEFAULT_ALPHA = inspect.signature(UKF).parameters["alpha"].default
"""The unscented filters' own default ``alpha``."""


def _load_model(spec: FilterSpec) -> Model:
    if spec.python_model:
        raise SpecError(f"{spec.source or 'spec'}: [fmu] path = {spec.fmu!r} names a Python "
                        f"model, which a spec cannot load: pass the model with it, "
                        f"Estimator(spec, model=...)")
    integ = spec.integrator
    # a filter sets arbitrary states (sigma points, perturbations): a Co-Simulation FMU must
    # accept written states for that
    mode = "cs-set-states" if integ.method == "fmu" and spec.mode == "auto" else spec.mode
    # an estimated parameter starts at its init: the FMU is initialized with it
    parameters = {**dict(spec.parameters), **{p.name: p.init for p in spec.estimated}}
    try:
        return load_fmu_model(spec.fmu_path, mode=mode, integrator=integ.method,
                              step=integ.step, rtol=integ.rtol, atol=integ.atol,
                              max_events=integ.max_events,
                              parameters=parameters or None,
                              inputs=list(spec.input_names), outputs=list(spec.output_names),
                              isolate=spec.isolate and not in_worker(),
                              call_timeout=spec.call_timeout)
    except FmukfError as exc:
        where = f"{spec.source}: " if spec.source else ""
        raise _with_message(exc, f"{where}cannot load the spec's FMU {spec.fmu_path}: "
                                 f"{exc}") from exc


def _with_message(exc: FmukfError, message: str) -> FmukfError:
    """``exc`` with the message ``message``: its class and attributes (an FMICallError's
    function and status) kept, also for a class made from more than a message
    (FMICallError, FMUCrashError, FMUTimeoutError), whose ``__init__`` is not called."""
    new = type(exc).__new__(type(exc), message)
    new.__dict__.update(exc.__dict__)
    return new


class Estimator:
    """A filter spec made live: the FMU model and the spec's filter on it.

    Build with :meth:`from_spec`. ``state_names`` / ``input_names`` /
    ``output_names`` follow the model (the FMU's order); with estimated parameters
    (``[parameters."p"]`` tables) the model is a
    :class:`~fmukf.models.parameters.ParameterAugmentedModel` and ``state_names``
    end with :attr:`parameter_names`. The filter then holds each parameter in its
    unconstrained coordinate; :meth:`step`, :attr:`estimate` and :meth:`run` report
    it in physical units (:meth:`physical`).
    """

    def __init__(self, spec: FilterSpec, model: Model | None = None):
        from fmukf.models.parameters import ParameterAugmentedModel

        self.spec = spec
        model = model if model is not None else _load_model(spec)
        if spec.estimated and not isinstance(model, ParameterAugmentedModel):
            try:
                model = ParameterAugmentedModel(model, spec.estimated_names,
                                                [p.transform for p in spec.estimated])
            except BaseException as exc:
                close = getattr(model, "close", None)
                if close is not None:
                    close()
                if isinstance(exc, FmukfError):
                    raise SpecError(f"{spec.source or 'spec'}: [parameters]: {exc}") from exc
                raise
        self.model = model
        self.parameter_names: tuple[str, ...] = spec.estimated_names
        self.state_names: tuple[str, ...] = tuple(self.model.state_names)
        self.input_names: tuple[str, ...] = tuple(self.model.input_names)
        self.output_names: tuple[str, ...] = tuple(self.model.output_names)
        self._check_model()
        states = {s.name: s for s in spec.states}
        plant_states = self.state_names[:len(self.state_names) - len(self.parameter_names)]
        self.x0 = np.array([states[n].init for n in plant_states])
        self.P0 = np.array([states[n].P0 for n in plant_states])
        self.Q = np.array([states[n].Q for n in plant_states])
        outputs = {o.name: o for o in spec.outputs}
        self.R = np.array([outputs[n].R for n in self.output_names])
        self.P0, self.Q, self.R = (self._full(key, v) for key, v in
                                   (("P0", self.P0), ("Q", self.Q), ("R", self.R)))
        if spec.estimated:
            from fmukf.models.parameter_prior import augmented_prior

            est = spec.estimated
            self.x0, self.P0, self.Q = augmented_prior(
                self.model, self.x0, self.P0, self.Q, [p.init for p in est],
                [p.P0 for p in est], [p.Q for p in est])
            breadcrumb.leave()   # the parameters' values were read: FMU work done for now
        default_gate = spec.options.get("gate", DEFAULT_GATE)
        self.gate = {n: default_gate if outputs[n].gate is None else outputs[n].gate
                     for n in self.output_names}
        lo, hi = self.model.state_bounds
        lo, hi = np.array(lo, dtype=float), np.array(hi, dtype=float)
        for i, n in enumerate(plant_states):
            if states[n].min is not None:
                lo[i] = states[n].min
            if states[n].max is not None:
                hi[i] = states[n].max
        self.bounds = (lo, hi)
        self._inputs = {i.name: i for i in spec.inputs}
        self._needs_input = any(self._inputs[n].value is None for n in self.input_names)
        self.reset()

    @classmethod
    def from_spec(cls, spec_or_path: FilterSpec | str | os.PathLike) -> Estimator:
        """An estimator from a :class:`~fmukf.spec.FilterSpec` or the path of a spec file."""
        if isinstance(spec_or_path, FilterSpec):
            spec = spec_or_path
            spec.check_fmu()
        elif isinstance(spec_or_path, (str, os.PathLike)):
            spec = FilterSpec.load(spec_or_path)
        else:
            raise TypeError(f"from_spec needs a FilterSpec or a spec file path, got "
                            f"{type(spec_or_path).__name__}")
        return cls(spec)

    @classmethod
    def for_model(cls, model: Model, **spec: Any) -> Estimator:
        """An estimator on a plant given as a Python model (a
        :class:`~fmukf.models.PythonModel`, :class:`~fmukf.models.LinearModel`), its spec
        from :meth:`fmukf.spec.FilterSpec.for_model` with the keywords ``spec`` (``init``,
        ``P0``, ``Q``, ``R``, ``algorithm``, ``sample_time``, ``estimate``, ...). With
        ``estimate``, the model must take parameters (``PythonModel(parameters=...)``,
        ``LinearModel(parameters=...)``). :func:`fmukf.tune` tunes it as it tunes a spec."""
        return cls(FilterSpec.for_model(model, **spec), model=model)

    def physical(self, estimate: GaussianEstimate) -> GaussianEstimate:
        """``estimate`` of the filter's state in physical units: estimated parameters
        ``g(zeta)`` with the delta method's covariance; the estimate itself without them."""
        if not self.parameter_names:
            return estimate
        mean, cov = self.model.to_physical(estimate.mean, estimate.cov)
        return GaussianEstimate(mean, cov)

    def _check_model(self) -> None:
        spec = self.spec
        plant = self.state_names[:len(self.state_names) - len(self.parameter_names)]
        for what, have, want in (("states", spec.state_names, plant),
                                 ("outputs", spec.output_names, self.output_names),
                                 ("inputs", spec.input_names, self.input_names)):
            if set(have) != set(want):
                raise SpecError(f"the model loaded from {spec.fmu_path} has {what} "
                                f"{list(want)}, but the spec lists {list(have)}")

    def _full(self, key: str, diagonal: np.ndarray) -> np.ndarray:
        """``spec.matrices[key]`` reordered to the model's names, else ``diagonal``."""
        rows = self.spec.matrices.get(key)
        if rows is None:
            return diagonal
        spec_names = self.spec.output_names if key == "R" else self.spec.state_names
        model_names = self.output_names if key == "R" else \
            self.state_names[:len(self.state_names) - len(self.parameter_names)]
        order = [spec_names.index(n) for n in model_names]
        return np.asarray(rows, dtype=float)[np.ix_(order, order)]

    # ---- the filter --------------------------------------------------------
    def new_filter(self, t0: float = 0.0) -> Filter:
        """A fresh filter at the spec's initial estimate (time ``t0``), the model's hidden
        state (an FMU's reference state with its modes) back to the one after initialization
        too (:meth:`~fmukf.models.base.Model.restart_reference`), so that every run of the
        estimator starts alike.

        Warns (``RuntimeWarning``) when an unscented filter with ``alpha`` below
        :data:`fmukf.spec.MIN_ADAPTIVE_ALPHA` runs on an adaptive integrator: the
        integration noise in each sigma point, amplified by weights of about
        ``1 / (n alpha^2)``, then distorts the mean and covariance.
        """
        self.model.restart_reference()
        return self._new_filter(t0, self.x0, self.P0)

    def segment_filter(self, t0: float, before: FilterRun | None = None,
                       period: float | None = None) -> Filter:
        """A fresh filter for a stretch of data from ``t0``: at the spec's initial estimate,
        or after a gap (``before``: the run up to it, ``period``: the filter period) with the
        estimated parameters carried over (:func:`~fmukf.estimator_gaps.restart_after_gap`)."""
        if before is None or not self.parameter_names:
            return self.new_filter(t0=t0)
        plant = len(self.state_names) - len(self.parameter_names)
        return self._new_filter(t0, *restart_after_gap(self.x0, self.P0, self.Q, plant, before,
                                                       t0, period))

    def _new_filter(self, t0: float, x0: np.ndarray, P0: np.ndarray) -> Filter:
        """:meth:`new_filter` from the initial estimate ``(x0, P0)``."""
        options = dict(self.spec.options)
        self._check_sigma_point_spread(options)
        options.setdefault("bounds", self.bounds)
        options["gate"] = self.gate
        try:
            filt = make_filter(self.spec.algorithm, self.model, x0, P0, self.Q, self.R,
                               t0=t0, **options)
        except (TypeError, ValueError) as exc:
            raise SpecError(f"{self.spec.source or 'spec'}: [filter] algorithm "
                            f"{self.spec.algorithm!r} with options {dict(self.spec.options)}: "
                            f"{exc}") from exc
        self._use_threads(filt)
        return filt

    threads_source: str | None = None
    """Where :attr:`threads` came from, for its errors (default: the spec's key)."""

    @property
    def threads(self) -> int:
        """FMU instances (one thread each) the filters' batches run on: the spec's
        ``[filter] threads`` unless set here (``fmukf run --threads``)."""
        return getattr(self, "_threads", self.spec.threads)

    @threads.setter
    def threads(self, n: int) -> None:
        from fmukf.filters.threads import check_threads

        self._threads = check_threads(n, self.threads_source or "threads")

    def _use_threads(self, filt: Filter) -> None:
        from fmukf.filters.threads import use_threads

        try:
            use_threads(filt, self.threads)
        except ValueError as exc:
            where = self.threads_source or f"{self.spec.source or 'spec'}: [filter] threads"
            raise SpecError(f"{where}: {exc}") from exc

    def _check_sigma_point_spread(self, options: Mapping[str, Any]) -> None:
        spec = self.spec
        if spec.algorithm not in ("ukf", "ukf-sr") \
                or spec.integrator.method not in ADAPTIVE_INTEGRATORS:
            return
        alpha = options.get("alpha", DEFAULT_ALPHA)
        if isinstance(alpha, (int, float)) and not isinstance(alpha, bool) \
                and alpha < MIN_ADAPTIVE_ALPHA:
            warnings.warn(f"{spec.source or 'spec'}: [filter.options] alpha = {alpha:g} with the "
                          f"adaptive integrator {spec.integrator.method!r}: its step-size noise "
                          f"in each sigma point is amplified by weights of about "
                          f"1/(n alpha^2) = {1.0 / (len(spec.states) * alpha ** 2):.3g} and "
                          f"distorts the estimate; set alpha = {ADAPTIVE_ALPHA:g} (any value >= "
                          f"{MIN_ADAPTIVE_ALPHA:g}) or use a fixed-step integrator",
                          RuntimeWarning, stacklevel=3)

    def reset(self) -> None:
        """Forget all samples: the next :meth:`step` starts from the initial estimate."""
        self.filter: Filter | None = None
        self._calls = 0
        self._t_last: float | None = None
        self._t_filter: float | None = None
        self._u_filter: np.ndarray | None = None
        self._input_pending = False
        self.last_update: UpdateResult | None = None

    # ---- inputs and measurements by name -----------------------------------
    def input_vector(self, u: Mapping[str, float] | np.ndarray | None) -> np.ndarray:
        """``u`` as an array in :attr:`input_names` order (constants from the spec filled in)."""
        if type(u) is np.ndarray and u.dtype is _FLOAT and u.shape == (len(self.input_names),):
            return u   # as it is: the common case
        if isinstance(u, Mapping):
            unknown = [k for k in u if k not in self.input_names]
            if unknown:
                raise DataError(f"unknown input(s) {unknown}; the model's inputs are "
                                f"{list(self.input_names)}")
            values = []
            for n in self.input_names:
                if n in u:
                    values.append(float(u[n]))
                elif self._inputs[n].value is not None:
                    values.append(self._inputs[n].value)
                else:
                    raise DataError(f"input {n!r} missing (inputs: {list(self.input_names)})")
            return np.array(values, dtype=float)
        if u is None:
            if all(self._inputs[n].value is not None for n in self.input_names):
                return np.array([self._inputs[n].value for n in self.input_names], dtype=float)
            raise DataError(f"inputs required: {list(self.input_names)}")
        arr = np.asarray(u, dtype=float).reshape(-1)
        if arr.shape[0] != len(self.input_names):
            raise DataError(f"u must have {len(self.input_names)} values "
                            f"({', '.join(self.input_names) or 'none'}), got {arr.shape[0]}")
        return arr

    def measurement_vector(self, y: Mapping[str, float] | np.ndarray | None) -> np.ndarray:
        """``y`` as an array in :attr:`output_names` order; absent or NaN = not measured."""
        if type(y) is np.ndarray and y.dtype is _FLOAT and y.shape == (len(self.output_names),):
            return y   # as it is: the common case
        if y is None:
            return np.full(len(self.output_names), np.nan)
        if isinstance(y, Mapping):
            unknown = [k for k in y if k not in self.output_names]
            if unknown:
                raise DataError(f"unknown output(s) {unknown}; the model's outputs are "
                                f"{list(self.output_names)}")
            return np.array([float(y.get(n, np.nan)) for n in self.output_names])
        arr = np.asarray(y, dtype=float).reshape(-1)
        if arr.shape[0] != len(self.output_names):
            raise DataError(f"y must have {len(self.output_names)} values "
                            f"({', '.join(self.output_names)}), got {arr.shape[0]}")
        return arr

    # ---- online --------------------------------------------------------------
    def step(self, t: float, u: Mapping[str, float] | np.ndarray | None = None,
             y: Mapping[str, float] | np.ndarray | None = None) -> GaussianEstimate:
        """Feed one clock sample; return the current estimate (a ``GaussianEstimate``).

        ``u`` is the input applied from ``t`` on, ``y`` the measurement at ``t``
        (arrays in :attr:`input_names` / :attr:`output_names` order, or mappings by
        name; NaN or absent = not measured). Only every ``sample_factor``-th call
        runs the filter (the first call does); the others return the latest
        estimate. Sample times must increase.

        In a control loop, where ``u`` is computed from the returned estimate, call
        ``step(t, y=y)`` and then :meth:`set_input` with the input applied from ``t``;
        the update then uses the input held so far (which matters only for outputs
        with direct feedthrough).
        """
        t = float(t)
        if not math.isfinite(t):
            raise DataError(f"step: time must be finite, got {t!r}")
        if self._t_last is not None and not t > self._t_last:
            raise DataError(f"step: time must increase, got t = {t!r} after {self._t_last!r}")
        k = self._calls
        runs_filter = k % self.spec.sample_factor == 0
        if runs_filter:   # (float64 arrays of the right size taken as they are, inline)
            if type(u) is np.ndarray and u.dtype is _FLOAT \
                    and u.shape == (len(self.input_names),):
                uk = u
            else:
                uk = self._held_input(t) if u is None else self.input_vector(u)
            if type(y) is np.ndarray and y.dtype is _FLOAT \
                    and y.shape == (len(self.output_names),):
                yk = y
            else:
                yk = self.measurement_vector(y)
        self._t_last = t
        self._calls += 1
        if not runs_filter:
            return self.estimate
        f = self.filter
        if f is None:
            f = self.filter = self.new_filter(t0=t)
            self.last_update = f.update(yk, uk, t)
        else:   # predict(u_filter, t_filter, t), then update(yk, uk, t): one call on the core
            self.last_update = f.step(self._t_filter, t, self._u_filter, yk, uk)
        self._t_filter, self._u_filter = t, uk
        self._input_pending = u is None and self._needs_input
        return self.physical(f.estimate) if self.parameter_names else f.estimate

    def set_input(self, u: Mapping[str, float] | np.ndarray) -> None:
        """Set the input applied from the latest :meth:`step`'s time on (held until the next
        filter sample); for control loops that compute ``u`` from the estimate."""
        if self.filter is None:
            raise DataError("set_input: call step(t, y=...) first; the input is held from "
                            "that sample's time on")
        if self._calls % self.spec.sample_factor != 1 % self.spec.sample_factor:
            return
        self._u_filter = self.input_vector(u)
        self._input_pending = False

    def _held_input(self, t: float) -> np.ndarray:
        if self._u_filter is not None:
            if self._input_pending:
                raise DataError(f"step at t = {t!r}: no input was given for the previous sample "
                                f"at t = {self._t_filter!r}; pass u to step or call set_input")
            return self._u_filter
        if self._needs_input:
            raise DataError(f"step at t = {t!r}: the first call needs the input u "
                            f"({', '.join(self.input_names)}); no input is held yet")
        return self.input_vector(None)

    @property
    def estimate(self) -> GaussianEstimate | None:
        """The latest estimate (None before the first :meth:`step`), estimated parameters in
        physical units (:meth:`physical`; ``filter.estimate`` holds the filter's own)."""
        return None if self.filter is None else self.physical(self.filter.estimate)

    # ---- offline -------------------------------------------------------------
    def arrays(self, data: Mapping[str, Any],
               source: str = "data") -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(time, U, Y)`` from a table mapped through the spec's columns.

        Raises :class:`DataError` for missing columns (listing those present),
        non-numeric or non-finite time and inputs, and non-increasing time.
        """
        return table_arrays(self.spec, self.input_names, self.output_names, data, source)[:3]

    def run(self, data: Mapping[str, np.ndarray] | str | os.PathLike, progress: bool = False,
            source: str = "data", allow_gaps: bool = False, smooth: bool = False,
            lag: int | None = None, first: str = "update") -> EstimatorRun:
        """Offline pass over a table (columns by name, or the path of a CSV or Parquet file
        :func:`fmukf.io.read_csv` reads); does not touch the online state. ``progress``
        draws a bar with the time left on a terminal (the compiled core runs the rows in
        pieces of about 0.2 s for it; Ctrl-C stops between them). :meth:`run_file` runs a
        file into a file in chunks, in bounded memory.

        Before any integration, a time gap between used rows of more than
        :data:`~fmukf.estimator_gaps.GAP_FACTOR` filter periods raises :class:`DataError`
        naming the rows and the integrator steps it would take; with ``allow_gaps`` the
        filter restarts after each gap instead: the plant states from the spec's initial
        estimate, the estimated parameters from their estimate before the gap
        (:func:`~fmukf.estimator_gaps.restart_after_gap`). With an isolated model
        (``[fmu] isolate = true``) the whole pass runs in the model's worker process:
        one round trip, the same numbers. ``smooth`` adds the fixed-interval smoothed
        estimates (:mod:`fmukf.filters.smoother`; each gap-separated segment on its own)
        as ``result.smoothed`` and ``<state>:smoothed`` / ``<state>:smoothed_sd`` columns;
        ``lag`` ``N`` (implies ``smooth``) makes them fixed-lag estimates, each sample given
        the data up to ``N`` filter samples later (:func:`fmukf.filters.smoother.smooth`).
        ``first``: ``"update"`` (default) takes the spec's initial estimate as the prior at
        the first used row; ``"predict"`` as the estimate one filter period earlier, so that
        the first row is predicted to and then updated like every other (filterpy's
        convention; after a gap the restarted filter does the same).
        """
        from fmukf.models.isolated import IsolatedModel

        if isinstance(data, (str, os.PathLike)):
            from fmukf.io import read_csv

            source = str(data) if source == "data" else source
            data = read_csv(data)
        isolated = getattr(self.model, "base", self.model)   # under estimated parameters
        if isinstance(isolated, IsolatedModel):
            result, caught = isolated.call(_run_on, self.spec, dict(data), progress, source,
                                             allow_gaps, smooth, lag, first)
            for message, category in caught:  # the worker's warnings, raised here
                warnings.warn(message, category, stacklevel=2)
            return result
        try:
            return self._run_here(data, progress, source, allow_gaps, smooth, lag, first)
        finally:   # FMU work done, or failed: what follows (writing, an idle worker) is not timed
            breadcrumb.leave()

    def run_file(self, data: str | os.PathLike, output: str | os.PathLike, *,
                 progress: bool = False, source: str | None = None, allow_gaps: bool = False,
                 smooth: bool = False, lag: int | None = None, first: str = "update",
                 settle_time: float | None = None, chunk_rows: int | None = None,
                 stream: bool | None = None):
        """The offline pass from the file ``data`` into the file ``output`` (CSV, or Parquet
        by its name; the columns of :meth:`EstimatorRun.to_table`), written atomically, as
        ``fmukf run`` does; returns the run's figures (``summary()``, ``path_line()``).
        A long log is read, filtered and written ``chunk_rows`` rows at a time, the filter
        carried across, in memory that does not grow with the estimates
        (:func:`fmukf.estimator_stream.run_file`, which says when it streams)."""
        from fmukf.estimator_stream import run_file

        return run_file(self, data, output, progress=progress, source=source,
                        allow_gaps=allow_gaps, smooth=smooth, lag=lag, first=first,
                        settle_time=settle_time, chunk_rows=chunk_rows, stream=stream)

    def _run_here(self, data: Mapping[str, np.ndarray], progress: bool, source: str,
                  allow_gaps: bool, smooth: bool, lag: int | None = None,
                  first: str = "update") -> EstimatorRun:
        if first not in FIRST_STEPS:
            raise ValueError(f"first must be 'update' or 'predict', got {first!r}")
        check_lag(lag)
        time, U, Y, R = table_arrays(self.spec, self.input_names, self.output_names, data,
                                     source)
        factor = self.spec.sample_factor
        if factor > time.shape[0]:
            raise DataError(f"{source}: sample_factor = {factor} (the spec's [filter] "
                            f"sample_factor) exceeds the data's {time.shape[0]} rows; the "
                            f"filter would use only the first row")
        rows = np.arange(0, time.shape[0], factor)
        plant = self.state_names[:len(self.state_names) - len(self.parameter_names)]
        starts = segments(self.spec, time[rows], source, allow_gaps)
        R = None if R is None else R[rows]
        before = 0.0   # how long before its first row a filter's initial estimate holds
        if first == "predict":
            before = filter_period(self.spec, time[rows]) if rows.shape[0] > 1 \
                else self.spec.filter_period
            if not before:
                raise DataError(f"{source}: first = 'predict' starts one filter period before "
                                f"the first row, but one row gives no period; set [filter] "
                                f"sample_time in {self.spec.source or 'the spec'}")
        bar = None
        if progress:
            from tqdm.auto import tqdm

            bar = tqdm(total=rows.shape[0], desc=f"{self.spec.algorithm} filter", unit="sample",
                       disable=None, leave=False)
        try:
            parts = []
            for a, b in zip(starts, list(starts[1:]) + [rows.shape[0]]):
                seg = rows[a:b]
                t0 = float(time[seg[0]]) - before
                flt = self.segment_filter(t0, parts[-1] if parts else None,
                                          filter_period(self.spec, time[rows]))
                parts.append(run_filter(flt, time[seg], U[seg], Y[seg],
                                        None if R is None else R[a:b], smooth=smooth, lag=lag,
                                        first=first, progress=None if bar is None else bar.update))
        finally:
            if bar is not None:
                bar.close()
        result = parts[0] if len(parts) == 1 else concatenate(parts)
        stds = output_stds(self.model, result, U[rows])
        if self.parameter_names:
            from fmukf.models.parameters import physical_run

            result = physical_run(self.model, result)
        truth, known = true_states(data, plant, self.parameter_names, rows, source)
        return EstimatorRun(result, self.state_names, self.output_names, rows, truth,
                            self.spec.algorithm, stds, known, self.parameter_names)


def _run_on(model: Model, spec: FilterSpec, data, progress: bool, source: str,
            allow_gaps: bool = False, smooth: bool = False, lag: int | None = None,
            first: str = "update"):
    """``(Estimator.run on model, [(warning message, category)])``, in an isolated model's
    worker process."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        result = Estimator(spec, model=model).run(data, progress=progress, source=source,
                                                   allow_gaps=allow_gaps, smooth=smooth,
                                                   lag=lag, first=first)
    return result, [(str(w.message), w.category) for w in caught]

