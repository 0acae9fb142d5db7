"""The tables a report reads, and the figures it computes from them.

An estimates table as :meth:`fmukf.estimator_run.EstimatorRun.to_table` writes it
(columns named by :mod:`fmukf.columns`, docs/outputs.md): ``time``; each state and
estimated parameter with ``:sd`` (and ``:smoothed`` / ``:smoothed_sd`` from
``fmukf run --smooth``); each output's column with ``:sd``, ``:innovation`` and
``:gated``; ``nis``; with the truth known ``nees`` and ``nees_dof``. Optionally a
measurement table: the measured outputs, ``:true`` columns. Truth may sit in either
table; a measurement table on a finer time grid (sample factor > 1) is interpolated
onto the estimate times.

Every mean after settling, and NEES / NIS against chi-square bounds, comes from
:mod:`fmukf.settling` (the rule ``fmukf run``, ``tune``, ``demo`` and the fleet share).
When the table has no ``nees`` column, NEES is computed from the reported standard
deviations, ``sum_i (e_i / sd_i)^2``, which ignores cross-covariances.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from fmukf.columns import (GATED, INNOVATION, KIND_SUFFIX, SD, SMOOTHED, SMOOTHED_SD, TRUE,
                           read_estimate_columns)
from fmukf.errors import DataError
from fmukf.settling import ConsistencyStat, consistency, settled

__all__ = ["ParameterEstimate", "ReportMetrics", "Tables", "Variable", "VariableMetrics",
           "metrics", "nees_series", "nis_series", "read_tables"]


@dataclass(frozen=True)
class Variable:
    """One estimated variable of the table: its FMU ``name``, ``kind`` (``state``,
    ``parameter`` or ``output``) and ``column`` (``x0:output`` for an output that shares
    a state's name)."""

    name: str
    kind: str
    column: str


@dataclass(frozen=True)
class VariableMetrics:
    """Error statistics of one variable after settling (``*_smoothed``: of the smoothed
    estimate, NaN without one)."""

    name: str
    kind: str  # "state", "parameter" or "output"
    rmse: float
    mean_sd: float
    inside_3sd: float  # fraction of samples with |error| <= 3 sd
    rmse_smoothed: float = math.nan
    inside_3sd_smoothed: float = math.nan


@dataclass(frozen=True)
class ParameterEstimate:
    """An estimated parameter at the last sample: ``value`` and ``sd`` (``true``: the
    truth where the data hold it, else NaN)."""

    name: str
    value: float
    sd: float
    true: float = math.nan


@dataclass(frozen=True)
class ReportMetrics:
    settle_time: float
    variables: tuple[VariableMetrics, ...]
    nees: ConsistencyStat | None
    nis: ConsistencyStat | None
    parameters: tuple[ParameterEstimate, ...] = ()

    def rmse(self, name: str, kind: str | None = None) -> float:
        """The RMSE of ``name`` (the state before an output of the same name, unless
        ``kind`` says which)."""
        for v in self.variables:
            if v.name == name and kind in (None, v.kind):
                return v.rmse
        raise KeyError(f"no error statistics for {name!r} (no ':true' column); have "
                       f"{', '.join(v.name for v in self.variables) or 'none'}")


@dataclass
class Tables:
    time: np.ndarray
    states: list[Variable]
    parameters: list[Variable]
    outputs: list[Variable]
    est: Mapping[str, np.ndarray]
    meas: Mapping[str, np.ndarray] | None
    meas_time: np.ndarray | None
    units: Mapping[str, str] = dataclasses.field(default_factory=dict)
    measured_columns: Mapping[str, str | None] = dataclasses.field(default_factory=dict)
    """output name -> the data column that measures it (default: the output's name)"""

    @property
    def estimated(self) -> list[Variable]:
        """The filter's state: plant states, then estimated parameters."""
        return self.states + self.parameters

    def label(self, v: Variable) -> str:
        """``name [unit]`` for axes (the bare name where the unit is unknown;
        ``name (output)`` where the output's name is a state's too)."""
        unit = self.units.get(v.name)
        name = v.name if v.column == v.name else f"{v.name} ({v.kind})"
        return f"{name} [{unit}]" if unit else name

    def values(self, v: Variable, suffix: str = "") -> np.ndarray | None:
        key = v.column + suffix
        return None if key not in self.est else np.asarray(self.est[key], dtype=float)

    def sd(self, v: Variable) -> np.ndarray | None:
        return self.values(v, SD)

    def smoothed(self, v: Variable) -> tuple[np.ndarray, np.ndarray | None] | None:
        mean = self.values(v, SMOOTHED)
        return None if mean is None else (mean, self.values(v, SMOOTHED_SD))

    def truth(self, v: Variable) -> np.ndarray | None:
        key = v.column + TRUE
        if key in self.est:
            return np.asarray(self.est[key], dtype=float)
        if self.meas is not None and key in self.meas:
            return _on_grid(self.meas_time, np.asarray(self.meas[key], float), self.time)
        return None

    def gated(self, v: Variable) -> np.ndarray | None:
        """Samples where the innovation gate skipped output ``v`` (None: no column)."""
        g = self.values(v, GATED)
        return None if g is None else g > 0

    def measured(self, v: Variable) -> tuple[np.ndarray, np.ndarray] | None:
        column = self.measured_columns.get(v.name, v.name)
        if self.meas is not None and column and column in self.meas:
            return self.meas_time, np.asarray(self.meas[column], dtype=float)
        return None


def _on_grid(t_src: np.ndarray, values: np.ndarray, t: np.ndarray) -> np.ndarray:
    out = np.interp(t, t_src, values)
    out[(t < t_src[0]) | (t > t_src[-1])] = np.nan
    return out


def _checked_time(table: Mapping[str, np.ndarray], what: str) -> np.ndarray:
    from fmukf.io import check_time

    if "time" not in table:
        raise DataError(f"{what} has no 'time' column (columns: "
                        f"{', '.join(repr(c) for c in table) or 'none'})")
    t = check_time(table["time"], what)
    for name, col in table.items():
        if np.shape(col) != t.shape:
            raise DataError(f"{what}: column {name!r} has {np.size(col)} values, "
                            f"'time' has {t.size}")
    return t


def read_tables(estimates: Mapping, measurements: Mapping | None,
                sources: tuple[str, str] = ("estimates", "measurements"),
                parameters: Sequence[str] = (), units: Mapping[str, str] | None = None,
                measured_columns: Mapping[str, str | None] | None = None) -> Tables:
    """The report's view of the tables; ``parameters`` name the estimated parameters
    among the state columns (from the spec; without it they count as states)."""
    t = _checked_time(estimates, sources[0])
    states, outputs = read_estimate_columns(estimates)
    missing = [c for _, c in outputs if c not in estimates]
    if missing:
        raise DataError(f"{sources[0]}: innovations but no estimate column for "
                        f"{', '.join(map(repr, missing))}")
    if not states and not outputs:
        raise DataError(f"{sources[0]}: no estimated variables (expected '<name>' with "
                        "'<name>:sd' columns, as written by 'fmukf run'); columns: "
                        f"{', '.join(repr(c) for c in estimates)}")
    params, columns = set(parameters), set(states)

    def variable(column: str) -> Variable:
        for kind in ("state", "parameter"):
            tail = KIND_SUFFIX[kind]
            if column.endswith(tail):
                return Variable(column[: -len(tail)], kind, column)
        if column in params and column + KIND_SUFFIX["parameter"] not in columns:
            return Variable(column, "parameter", column)
        return Variable(column, "state", column)

    found = [variable(c) for c in states]
    t_meas = None if measurements is None else _checked_time(measurements, sources[1])
    return Tables(t, [v for v in found if v.kind == "state"],
                  [v for v in found if v.kind == "parameter"],
                  [Variable(n, "output", c) for n, c in outputs], estimates, measurements,
                  t_meas, dict(units or {}), dict(measured_columns or {}))


# ---- figures of the run ----------------------------------------------------------------


def nees_series(tab: Tables) -> tuple[np.ndarray, np.ndarray] | None:
    """``(nees, dof)`` per sample: the ``nees`` column with its ``nees_dof`` (the states
    with a known truth), or computed from the sds over the states with truth."""
    with_truth = [v for v in tab.estimated if tab.truth(v) is not None]
    if "nees" in tab.est:
        if "nees_dof" in tab.est:
            return np.asarray(tab.est["nees"], float), np.asarray(tab.est["nees_dof"], float)
        # a table written before nees_dof: over the truths at hand, else the plant states
        plant = [v for v in tab.states if tab.truth(v) is not None] or tab.states
        known = len(plant) + sum(tab.truth(v) is not None for v in tab.parameters)
        return np.asarray(tab.est["nees"], float), np.full(tab.time.size, float(known))
    if not with_truth:
        return None
    z = np.zeros(tab.time.size)
    for v in with_truth:
        z += ((tab.values(v) - tab.truth(v)) / tab.sd(v)) ** 2
    return z, np.full(tab.time.size, float(len(with_truth)))


def nis_series(tab: Tables) -> tuple[np.ndarray, np.ndarray] | None:
    """``(nis, dof)`` per sample, ``dof`` = the measured elements the update used."""
    if "nis" not in tab.est:
        return None
    dof = np.zeros(tab.time.size)
    for v in tab.outputs:
        dof += np.isfinite(tab.values(v, INNOVATION))
        gated = tab.gated(v)
        if gated is not None:          # gated elements keep their innovation, not in NIS
            dof -= gated
    return np.asarray(tab.est["nis"], float), dof


def _errors(e: np.ndarray, sd: np.ndarray | None) -> tuple[float, float, float]:
    """``(rmse, mean sd, share inside 3 sd)`` of the errors ``e`` (NaN where none)."""
    ok = np.isfinite(e)
    sd = np.full(e.shape, np.nan) if sd is None else sd
    if not ok.any():
        return math.nan, math.nan, math.nan
    return (float(np.sqrt(np.mean(e[ok] ** 2))),
            float(np.nanmean(sd)) if np.isfinite(sd).any() else math.nan,
            float(np.mean(np.abs(e[ok]) <= 3 * sd[ok])))


def metrics(tab: Tables, settle_time: float | None) -> ReportMetrics:
    """The report's figures of ``tab`` after settling (see :func:`fmukf.report.report_metrics`)."""
    after, settle = settled(tab.time, settle_time)
    rows = []
    for v in tab.states + tab.parameters + tab.outputs:
        truth = tab.truth(v)
        if truth is None:
            continue
        sd = tab.sd(v)
        rmse, mean_sd, inside = _errors((tab.values(v) - truth)[after],
                                        None if sd is None else sd[after])
        smoothed = tab.smoothed(v)
        rmse_s = inside_s = math.nan
        if smoothed is not None:
            rmse_s, _, inside_s = _errors((smoothed[0] - truth)[after],
                                          None if smoothed[1] is None else smoothed[1][after])
        rows.append(VariableMetrics(v.name, v.kind, rmse, mean_sd, inside, rmse_s, inside_s))
    params = []
    for v in tab.parameters:
        value, sd, truth = tab.values(v), tab.sd(v), tab.truth(v)
        params.append(ParameterEstimate(v.name, float(value[-1]),
                                        math.nan if sd is None else float(sd[-1]),
                                        math.nan if truth is None else float(truth[-1])))
    nees, nis = nees_series(tab), nis_series(tab)
    return ReportMetrics(
        settle_time=settle, variables=tuple(rows),
        nees=None if nees is None else consistency("NEES", *nees, tab.time, settle),
        nis=None if nis is None else consistency("NIS", *nis, tab.time, settle),
        parameters=tuple(params))
