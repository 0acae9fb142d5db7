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
from dataclasses import dataclass
from functools import cached_property
from typing import Any

import numpy as np

from fmukf import chi2
from fmukf.errors import DataError, FmukfError, SpecError
from fmukf.filters import (
    DEFAULT_GATE,
    UKF,
    Filter,
    FilterRun,
    GaussianEstimate,
    SmoothedEstimates,
    UpdateResult,
    make_filter,
    run_filter,
)
from fmukf.models import load_fmu_model
from fmukf.isolation import breadcrumb
from fmukf.isolation.process import in_worker
from fmukf.io import check_time
from fmukf.models.base import Model
from fmukf.settling import settled
from fmukf.spec import (
    ADAPTIVE_ALPHA,
    ADAPTIVE_INTEGRATORS,
    MAX_STEPS,
    MIN_ADAPTIVE_ALPHA,
    FilterSpec,
)
from fmukf.toml_document import format_key

__all__ = ["Estimator", "EstimatorRun", "TRUE_SUFFIX"]

TRUE_SUFFIX = ":true"
"""Columns ``<state>:true`` hold the true state (simulated data); they enable NEES."""

DEFAULT_ALPHA = inspect.signature(UKF).parameters["alpha"].default
"""The unscented filters' own default ``alpha``."""

SAMPLE_TIME_TOLERANCE = 0.01
"""Relative mismatch between the data's median time step and ``sample_time`` that warns."""

GAP_FACTOR = 100.0
"""A time step between the rows a filter uses longer than this many filter periods is a gap:
reported before integration (:meth:`Estimator.run`), or, when allowed, a filter restart."""


def _load_model(spec: FilterSpec) -> Model:
    integ = spec.integrator
    # a filter sets arbitrary states (sigma points, perturbations): a Co-Simulation FMU must
    # accept written states for that
    mode = "cs-set-states" if integ.method == "fmu" and spec.mode == "auto" else spec.mode
    # an estimated parameter starts at its init: the FMU is initialized with it
    parameters = {**dict(spec.parameters), **{p.name: p.init for p in spec.estimated}}
    try:
        return load_fmu_model(spec.fmu_path, mode=mode, integrator=integ.method,
                              step=integ.step, rtol=integ.rtol, atol=integ.atol,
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
            self.x0, self.P0, self.Q = self._augmented(self.x0, self.P0, self.Q)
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

    def _augmented(self, x0, P0, Q):
        """``x0``, ``P0``, ``Q`` with the estimated parameters appended in their
        unconstrained coordinates: ``zeta0 = g^-1(init)`` and the spec's physical variances
        divided by ``g'(zeta0)^2`` (delta method, :mod:`fmukf.models.parameters`)."""
        model = self.model
        est = self.spec.estimated
        zeta0 = model.unconstrained([p.init for p in est])
        scale = model.derivative(zeta0) ** 2
        n, m = x0.shape[0], len(est)

        def block(A, diag):
            A = np.asarray(A, dtype=float)
            if A.ndim == 1:
                return np.concatenate([A, diag])
            out = np.zeros((n + m, n + m))
            out[:n, :n] = A
            out[n:, n:] = np.diag(diag)
            return out

        return (np.concatenate([x0, zeta0]),
                block(P0, np.array([p.P0 for p in est]) / scale),
                block(Q, np.array([p.Q for p in est]) / scale))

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
        """A fresh filter at the spec's initial estimate (time ``t0``).

        Warns (``RuntimeWarning``) when an unscented filter with ``alpha`` below
        :data:`fmukf.spec.MIN_ADAPTIVE_ALPHA` runs on an adaptive integrator: the
        integration noise in each sigma point, amplified by weights of about
        ``1 / (n alpha^2)``, then distorts the mean and covariance.
        """
        return self._new_filter(t0, self.x0, self.P0)

    def _new_filter(self, t0: float, x0: np.ndarray, P0: np.ndarray) -> Filter:
        """:meth:`new_filter` from the initial estimate ``(x0, P0)``."""
        options = dict(self.spec.options)
        self._check_sigma_point_spread(options)
        options.setdefault("bounds", self.bounds)
        options["gate"] = self.gate
        try:
            return make_filter(self.spec.algorithm, self.model, x0, P0, self.Q, self.R,
                               t0=t0, **options)
        except (TypeError, ValueError) as exc:
            raise SpecError(f"{self.spec.source or 'spec'}: [filter] algorithm "
                            f"{self.spec.algorithm!r} with options {dict(self.spec.options)}: "
                            f"{exc}") from exc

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
        if runs_filter:
            uk = self._held_input(t) if u is None else self.input_vector(u)
            yk = self.measurement_vector(y)
        self._t_last = t
        self._calls += 1
        if not runs_filter:
            return self.estimate
        if self.filter is None:
            self.filter = self.new_filter(t0=t)
        else:
            self.filter.predict(self._u_filter, self._t_filter, t)
        self.last_update = self.filter.update(yk, uk, t)
        self._t_filter, self._u_filter = t, uk
        self._input_pending = u is None and self._needs_input
        return self.estimate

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
        return self._arrays(data, source)[:3]

    def _arrays(self, data: Mapping[str, Any], source: str):
        """:meth:`arrays` plus the per-row measurement variances (None without R_column)."""
        spec = self.spec
        keys = {spec.time_column: "data.time"}
        for n in self.input_names:
            if self._inputs[n].column is not None:
                keys.setdefault(self._inputs[n].column, f"inputs.{format_key((n,))}.column")
        for o in spec.outputs:
            if o.column is not None:
                keys.setdefault(o.column, f"outputs.{format_key((o.name,))}.column")
            if o.R_column is not None:
                keys.setdefault(o.R_column, f"outputs.{format_key((o.name,))}.R_column")
        missing = [c for c in keys if c not in data]
        if missing:
            named = ", ".join(f"{c!r} (the spec's {keys[c]})" for c in missing)
            raise DataError(f"{source} lacks column(s) {named}; columns present: "
                            f"{', '.join(repr(c) for c in data) or 'none'}. Rename the "
                            f"column or edit the spec{f' {spec.source}' if spec.source else ''}")
        cols = list(keys)
        table = {c: _numeric(data[c], c, source) for c in cols}
        lengths = {c: a.shape[0] for c, a in table.items()}
        if len(set(lengths.values())) > 1:
            raise DataError(f"{source}: columns have different lengths {lengths}")
        time = check_time(table[spec.time_column], source, spec.time_column)
        n = time.shape[0]
        U = np.empty((n, len(self.input_names)))
        for j, name in enumerate(self.input_names):
            ins = self._inputs[name]
            if ins.column is None:
                U[:, j] = ins.value
                continue
            col = table[ins.column]
            bad = np.flatnonzero(~np.isfinite(col))
            if bad.size:
                raise DataError(f"{source}: input column {ins.column!r} (input {name!r}) has "
                                f"the non-finite value {col[bad[0]]} in data row {bad[0] + 1}; "
                                f"inputs must be given at every sample")
            U[:, j] = col
        Y = np.full((n, len(self.output_names)), np.nan)
        outputs = {o.name: o for o in spec.outputs}
        for j, name in enumerate(self.output_names):
            column = outputs[name].column
            if column is not None:
                col = table[column]
                if np.any(np.isinf(col)):
                    row = int(np.flatnonzero(np.isinf(col))[0])
                    raise DataError(f"{source}: measurement column {column!r} has an infinite "
                                    f"value in data row {row + 1}; leave the cell empty or NaN "
                                    f"for 'not measured'")
                Y[:, j] = col
        R = self._measurement_variances(table, source, n)
        self._check_sample_time(time, source)
        return time, U, Y, R

    def _measurement_variances(self, table, source: str, n: int) -> np.ndarray | None:
        """``(n, ny)`` variances from the spec's ``R_column`` columns (NaN = the spec's R)."""
        outputs = {o.name: o for o in self.spec.outputs}
        if all(outputs[name].R_column is None for name in self.output_names):
            return None
        if self.spec.matrices.get("R") is not None:
            raise SpecError(f"{self.spec.source or 'spec'}: R_column needs a diagonal R; "
                            f"remove [matrices.R] or the R_column keys")
        R = np.full((n, len(self.output_names)), np.nan)
        for j, name in enumerate(self.output_names):
            column = outputs[name].R_column
            if column is None:
                continue
            col = table[column]
            bad = np.flatnonzero(~(np.isnan(col) | (np.isfinite(col) & (col > 0))))
            if bad.size:
                raise DataError(f"{source}: R column {column!r} (output {name!r}) has "
                                f"{col[bad[0]]} in data row {bad[0] + 1}; a measurement "
                                f"variance must be positive and finite (empty = the spec's R)")
            R[:, j] = col
        return R

    def _check_sample_time(self, time: np.ndarray, source: str) -> None:
        dt_spec = self.spec.sample_time
        if dt_spec is None or time.shape[0] < 2:
            return
        dt = float(np.median(np.diff(time)))
        if abs(dt - dt_spec) > SAMPLE_TIME_TOLERANCE * dt_spec:
            warnings.warn(f"{source}: the data's time step ({dt:.6g} s) differs from the spec's "
                          f"sample_time ({dt_spec:.6g} s); the filter still uses every "
                          f"sample_factor-th row (sample_factor = {self.spec.sample_factor}) "
                          f"and adds Q once per filter period", RuntimeWarning, stacklevel=3)

    def run(self, data: Mapping[str, np.ndarray], progress: bool = False,
            source: str = "data", allow_gaps: bool = False, smooth: bool = False
            ) -> EstimatorRun:
        """Offline pass over a table (columns by name); does not touch the online state.

        Before any integration, a time gap between used rows of more than
        :data:`GAP_FACTOR` filter periods raises :class:`DataError` naming the rows and
        the integrator steps it would take; with ``allow_gaps`` the filter restarts
        after each gap instead: the plant states from the spec's initial estimate, the
        estimated parameters from their estimate before the gap
        (:meth:`_restart_after_gap`). With an isolated model
        (``[fmu] isolate = true``) the whole pass runs in the model's worker process:
        one round trip, the same numbers. ``smooth`` adds the fixed-interval smoothed
        estimates (:mod:`fmukf.filters.smoother`; each gap-separated segment on its own)
        as ``result.smoothed`` and ``<state>:smoothed`` / ``<state>:smoothed_sd`` columns.
        """
        from fmukf.models.isolated import IsolatedModel

        isolated = getattr(self.model, "base", self.model)   # under estimated parameters
        if isinstance(isolated, IsolatedModel):
            result, caught = isolated.call(_run_on, self.spec, dict(data), progress, source,
                                             allow_gaps, smooth)
            for message, category in caught:  # the worker's warnings, raised here
                warnings.warn(message, category, stacklevel=2)
            return result
        try:
            return self._run_here(data, progress, source, allow_gaps, smooth)
        finally:   # FMU work done, or failed: what follows (writing, an idle worker) is not timed
            breadcrumb.leave()

    def _run_here(self, data: Mapping[str, np.ndarray], progress: bool, source: str,
                  allow_gaps: bool, smooth: bool) -> EstimatorRun:
        time, U, Y, R = self._arrays(data, source)
        factor = self.spec.sample_factor
        if factor > time.shape[0]:
            raise DataError(f"{source}: sample_factor = {factor} (the spec's [filter] "
                            f"sample_factor) exceeds the data's {time.shape[0]} rows; the "
                            f"filter would use only the first row")
        rows = np.arange(0, time.shape[0], factor)
        starts = self._segments(time[rows], source, allow_gaps)
        R = None if R is None else R[rows]
        bar = None
        if progress:
            from tqdm.auto import tqdm

            bar = tqdm(total=rows.shape[0], desc=f"{self.spec.algorithm} filter", unit="sample",
                       disable=None, leave=False)
        try:
            parts = []
            for a, b in zip(starts, list(starts[1:]) + [rows.shape[0]]):
                seg = rows[a:b]
                t0 = float(time[seg[0]])
                if parts and self.parameter_names:
                    flt = self._new_filter(t0, *self._restart_after_gap(
                        parts[-1], t0, self._period(time[rows])))
                else:
                    flt = self.new_filter(t0=t0)
                parts.append(run_filter(flt if bar is None else _CountingFilter(flt, bar),
                                        time[seg], U[seg], Y[seg], None if R is None else R[a:b],
                                        smooth=smooth))
        finally:
            if bar is not None:
                bar.close()
        result = parts[0] if len(parts) == 1 else _concatenate(parts)
        output_stds = self._output_stds(result, U[rows])
        if self.parameter_names:
            from fmukf.models.parameters import physical_run

            result = physical_run(self.model, result)
        truth, known = None, ()
        plant = self.state_names[:len(self.state_names) - len(self.parameter_names)]
        if all(n + TRUE_SUFFIX in data for n in plant):
            # every plant state's truth, and each estimated parameter's where the data hold it
            known = plant + tuple(n for n in self.parameter_names if n + TRUE_SUFFIX in data)
            truth = np.column_stack([_numeric(data[n + TRUE_SUFFIX], n + TRUE_SUFFIX,
                                              source)[rows] for n in known])
        return EstimatorRun(result, self.state_names, self.output_names, rows, truth,
                            self.spec.algorithm, output_stds, known)

    def _period(self, t: np.ndarray) -> float:
        """The filter period: the spec's, else the median step of the used rows ``t``."""
        return self.spec.filter_period or float(np.median(np.diff(t)))

    def _restart_after_gap(self, before: FilterRun, t0: float,
                           period: float) -> tuple[np.ndarray, np.ndarray]:
        """``(x0, P0)`` of the filter restarted at ``t0`` after a gap in the data.

        The plant states restart from the spec's ``init`` and ``P0``. The estimated
        parameters carry over: a plant's load or damping does not change because the
        logger lost data. They keep the mean ``m_p`` and the marginal covariance block
        ``P_pp`` of the last estimate before the gap (filter coordinates ``zeta``), with
        no correlation to the restarted states, plus the random walk over the gap: ``Q``
        is added once per filter period by each predict, so a gap of ``dt`` adds
        ``Q_pp dt / period`` (a Wiener process of intensity ``Q_pp / period``)::

            x0 = [x0_plant, m_p],   P0 = [[P0_plant, 0], [0, P_pp + Q_pp dt / period]]
        """
        n = len(self.state_names) - len(self.parameter_names)
        x0 = np.array(self.x0, dtype=float)
        x0[n:] = before.means[-1, n:]
        P0 = np.array(self.P0 if self.P0.ndim == 2 else np.diag(self.P0), dtype=float)
        Q = self.Q if self.Q.ndim == 2 else np.diag(self.Q)
        P0[n:, :] = 0.0
        P0[:, n:] = 0.0
        P0[n:, n:] = before.covs[-1, n:, n:] + Q[n:, n:] * ((t0 - before.times[-1]) / period)
        return x0, P0

    def _segments(self, t: np.ndarray, source: str, allow_gaps: bool) -> list[int]:
        """Indices (into the used rows) where the filter starts: 0 and, with ``allow_gaps``,
        after each gap; without it a gap raises :class:`DataError`."""
        if t.shape[0] < 2:
            return [0]
        dt = np.diff(t)
        period = self._period(t)
        step = self.spec.integrator.step
        if step and period / step > MAX_STEPS:
            raise DataError(f"{source}: the data's filter period {period:g} s with "
                            f"integrator.step = {step:g} s makes {period / step:.3g} integrator "
                            f"steps per sample, more than {MAX_STEPS:g}; use a step near "
                            f"{period / 10:g} s in {self.spec.source or 'the spec'}")
        gaps = np.flatnonzero(dt > GAP_FACTOR * period)
        if gaps.size == 0:
            return [0]
        if allow_gaps:
            return [0] + [int(k) + 1 for k in gaps]
        k = int(gaps[0])
        f = self.spec.sample_factor
        cost = (f"; predicting across it would take {dt[k] / step:.3g} integrator steps "
                f"(integrator.step = {step:g} s)" if step else "")
        raise DataError(f"{source}: a time gap of {dt[k]:.6g} s between data rows "
                        f"{k * f + 1} and {(k + 1) * f + 1} (t = {t[k]:.6g} s and "
                        f"{t[k + 1]:.6g} s), {dt[k] / period:.3g} times the filter period "
                        f"{period:g} s{cost}; {gaps.size} such gap(s) in all. Remove or "
                        f"split the data there, or allow gaps (--allow-gaps on the command "
                        f"line, Estimator.run(allow_gaps=True)) to restart the filter after "
                        f"each")

    def _output_stds(self, result: FilterRun, U: np.ndarray) -> np.ndarray:
        """``sqrt(diag(H P H^T))`` per sample, ``H = dh/dx`` at the posterior mean: the
        first-order standard deviation of the estimated outputs (exact for linear ``h``);
        in the compiled core (:mod:`fmukf.engine`) where the model has one."""
        kernel = self.model.compiled_kernel()
        if kernel is not None:
            return kernel.output_stds(result.times, U, result.means, result.covs)
        out = np.empty((result.times.shape[0], len(self.output_names)))
        for k, (t, x, P) in enumerate(zip(result.times, result.means, result.covs)):
            _, H = self.model.output_jacobian(x, U[k], float(t))
            H = np.asarray(H, dtype=float)
            out[k] = np.sqrt(np.maximum(np.einsum("ij,jk,ik->i", H, P, H), 0.0))
        return out


def _run_on(model: Model, spec: FilterSpec, data, progress: bool, source: str,
            allow_gaps: bool = False, smooth: bool = False):
    """``(Estimator.run on model, [(warning message, category)])``, in an isolated model's
    worker process."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        result = Estimator(spec, model=model).run(data, progress=progress, source=source,
                                                   allow_gaps=allow_gaps, smooth=smooth)
    return result, [(str(w.message), w.category) for w in caught]


class _CountingFilter:
    """A filter seen through a progress bar: each update or step ticks ``bar``."""

    def __init__(self, flt, bar):
        self._filter = flt
        self._bar = bar

    def __getattr__(self, name):
        return getattr(self._filter, name)

    def update(self, *args, **kwargs):
        res = self._filter.update(*args, **kwargs)
        self._bar.update(1)
        return res

    def step(self, *args, **kwargs):
        res = self._filter.step(*args, **kwargs)
        self._bar.update(1)
        return res


def _concatenate(parts: list[FilterRun]) -> FilterRun:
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
            for f in ("times", "means", "covs", "stds")}, gains=np.concatenate(gains))
    return FilterRun(**stacked, state_names=parts[0].state_names,
                     output_names=parts[0].output_names,
                     gated=np.concatenate([p.gated for p in parts]), smoothed=smoothed)


def _numeric(values, column: str, source: str) -> np.ndarray:
    try:
        arr = np.asarray(values, dtype=float)
    except (TypeError, ValueError):
        raise DataError(f"{source}: column {column!r} is not numeric") from None
    if arr.ndim != 1:
        raise DataError(f"{source}: column {column!r} must be 1-D, got shape {arr.shape}")
    return arr


@dataclass(frozen=True, eq=False)
class EstimatorRun:
    """The offline pass: the filter runner's result plus NEES where the truth is known.

    ``rows`` are the data rows the filter used (every ``sample_factor``-th).
    With the true states ``x_k`` known,

        NEES_k = (x_k - m_k)^T P_k^-1 (x_k - m_k)   ~ chi2(nx) for a consistent filter

    (Bar-Shalom, Li & Kirubarajan, Estimation with Applications to Tracking and
    Navigation, 2001, sec. 5.4).
    """

    result: FilterRun
    state_names: tuple[str, ...]
    output_names: tuple[str, ...]
    rows: np.ndarray
    truth: np.ndarray | None
    algorithm: str
    output_stds: np.ndarray | None = None
    """``(K, ny)`` standard deviations of the estimated outputs (first order, ``H P H^T``)."""
    truth_names: tuple[str, ...] = ()
    """The states whose truth the columns of :attr:`truth` hold, in their order: every
    plant state and the estimated parameters with a known truth (empty: the first
    ``truth.shape[1]`` states)."""

    @cached_property
    def known(self) -> tuple[str, ...]:
        """The states with a known truth (NEES over them, ``chi2(len(known))``)."""
        if self.truth is None:
            return ()
        return self.truth_names or self.state_names[:self.truth.shape[1]]

    @cached_property
    def nees(self) -> np.ndarray | None:
        """``NEES_k`` per sample (None without the truth) over the states with a known
        truth (:attr:`known`; the marginal of ``N(m_k, P_k)`` on them); computed once, on
        first use."""
        if self.truth is None:
            return None
        idx = [self.state_names.index(n) for n in self.known]
        means, covs = self.result.means[:, idx], self.result.covs[:, idx][:, :, idx]
        err = self.truth - means
        out = np.empty(err.shape[0])
        for k in range(err.shape[0]):
            L = np.linalg.cholesky(covs[k])
            w = np.linalg.solve(L, err[k])
            out[k] = w @ w
        return out

    def to_table(self) -> dict[str, np.ndarray]:
        """Columns ``time``, states, ``<state>:sd``, outputs, ``<output>:sd`` (with
        :attr:`output_stds`), ``<output>:innovation``, ``nis`` and, with the truth known,
        ``nees``."""
        table = dict(self.result.to_table())
        if self.output_stds is not None:
            taken = {"time", "nis", *self.state_names}
            columns = [f"{n}:output" if n in taken else n for n in self.output_names]
            ordered: dict[str, np.ndarray] = {}
            for key, values in table.items():
                ordered[key] = values
                if key in columns:
                    ordered[f"{key}:sd"] = self.output_stds[:, columns.index(key)]
            table = ordered
        nees = self.nees
        if nees is not None:
            table["nees"] = nees
        return table

    def summary(self, settle_time: float | None = None) -> dict[str, Any]:
        """Figures of the run: ``samples``, ``mean_nis`` (``nis_dof`` = most outputs measured
        at once), ``nis_in_95`` (share of samples inside the two-sided 95 % chi-square
        interval of their measured count), ``log_likelihood``, ``gated`` (measurements the
        innovation gate skipped; with ``gated_rows``, the first data rows) and, with the
        truth known, ``mean_nees``, ``nees_in_95`` and ``rmse:<state>`` after settling
        (:mod:`fmukf.settling`; ``settle_time`` in the result), and ``rmse_smoothed:<state>``
        over the same samples for a smoothed run."""
        table = self.result.to_table()
        out: dict[str, Any] = {"algorithm": self.algorithm, "samples": int(len(table["time"]))}
        nis = np.asarray(table["nis"], dtype=float)
        ok = np.isfinite(nis)
        dof = int(np.max(self.result.nis_dof[ok])) if ok.any() else 0
        out["mean_nis"] = float(np.mean(nis[ok])) if ok.any() else math.nan
        out["nis_dof"] = dof
        if ok.any() and dof:
            dofs = self.result.nis_dof[ok]
            lo, hi = chi2.ppf(0.025, dofs), chi2.ppf(0.975, dofs)
            out["nis_in_95"] = float(np.mean((nis[ok] >= lo) & (nis[ok] <= hi)))
        out["log_likelihood"] = self.result.log_likelihood
        gated = self.result.gated
        out["gated"] = int(gated.sum())
        if out["gated"]:
            first = self.result.gated_rows[:5]
            names = ["/".join(self.output_names[j] for j in np.flatnonzero(gated[k]))
                     for k in first]
            out["gated_rows"] = ", ".join(f"{int(self.rows[k]) + 1} ({n})"
                                          for k, n in zip(first, names)) + (" ..." if self.result.gated_rows.size > 5 else "")
        nees = self.nees
        if nees is not None:
            known = self.known
            lo, hi = chi2.ppf([0.025, 0.975], len(known))
            out["mean_nees"] = float(np.mean(nees))
            out["nees_in_95"] = float(np.mean((nees >= lo) & (nees <= hi)))
            after, out["settle_time"] = settled(self.result.times, settle_time)
            for i, name in enumerate(known):
                err = np.asarray(table[name])[after] - self.truth[after, i]
                out[f"rmse:{name}"] = float(np.sqrt(np.mean(err ** 2)))
            smoothed = self.result.smoothed
            for i, name in enumerate(known if smoothed is not None else ()):
                j = self.state_names.index(name)
                err = smoothed.means[after, j] - self.truth[after, i]
                out[f"rmse_smoothed:{name}"] = float(np.sqrt(np.mean(err ** 2)))
        return out
