"""A logged table read through a filter spec's columns: the offline pass's arrays.

:func:`table_arrays` gives the time, inputs, measurements and per-row measurement
variances (``R_column``) in the model's order, refusing missing, non-numeric or
non-finite columns with :class:`~fmukf.errors.DataError`; :func:`true_states` the
``<state>:true`` columns of simulated data, which enable NEES.
"""

from __future__ import annotations

import warnings
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from fmukf.columns import TRUE, estimate_columns
from fmukf.errors import DataError, SpecError
from fmukf.io import check_time
from fmukf.spec import FilterSpec
from fmukf.toml_document import format_key

__all__ = ["SAMPLE_TIME_TOLERANCE", "TRUE_SUFFIX", "numeric", "table_arrays", "true_states"]

TRUE_SUFFIX = TRUE
"""Columns ``<state>:true`` hold the true state (simulated data); they enable NEES."""

SAMPLE_TIME_TOLERANCE = 0.01
"""Relative mismatch between the data's median time step and ``sample_time`` that warns."""


def numeric(values, column: str, source: str) -> np.ndarray:
    """The column ``column`` of ``source`` as a 1-D float array, else :class:`DataError`."""
    try:
        arr = np.asarray(values, dtype=float)
    except (TypeError, ValueError):
        raise DataError(f"{source}: column {column!r} is not numeric") from None
    if arr.ndim != 1:
        raise DataError(f"{source}: column {column!r} must be 1-D, got shape {arr.shape}")
    return arr


def table_arrays(spec: FilterSpec, input_names: Sequence[str], output_names: Sequence[str],
                 data: Mapping[str, Any], source: str, row0: int | None = None
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray | None]:
    """``(time, U, Y, R)`` from a table mapped through the spec's columns: inputs and
    outputs in the order ``input_names`` / ``output_names`` (the model's), ``R`` the
    per-row measurement variances (None without ``R_column``).

    Raises :class:`DataError` for missing columns (listing those present),
    non-numeric or non-finite time and inputs, and non-increasing time.
    ``row0``: ``data`` is a chunk of a table whose time column was checked (and its
    sample time compared) whole, its first row the table's data row ``row0 + 1``; the
    messages name the table's rows.
    """
    inputs = {i.name: i for i in spec.inputs}
    keys = {spec.time_column: "data.time"}
    for n in input_names:
        if inputs[n].column is not None:
            keys.setdefault(inputs[n].column, f"inputs.{format_key((n,))}.column")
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
    table = {c: numeric(data[c], c, source) for c in cols}
    lengths = {c: a.shape[0] for c, a in table.items()}
    if len(set(lengths.values())) > 1:
        raise DataError(f"{source}: columns have different lengths {lengths}")
    time = check_time(table[spec.time_column], source, spec.time_column) if row0 is None \
        else table[spec.time_column]
    first = row0 or 0
    n = time.shape[0]
    U = np.empty((n, len(input_names)))
    for j, name in enumerate(input_names):
        ins = inputs[name]
        if ins.column is None:
            U[:, j] = ins.value
            continue
        col = table[ins.column]
        bad = np.flatnonzero(~np.isfinite(col))
        if bad.size:
            raise DataError(f"{source}: input column {ins.column!r} (input {name!r}) has "
                            f"the non-finite value {col[bad[0]]} in data row "
                            f"{first + bad[0] + 1}; "
                            f"inputs must be given at every sample")
        U[:, j] = col
    Y = np.full((n, len(output_names)), np.nan)
    outputs = {o.name: o for o in spec.outputs}
    for j, name in enumerate(output_names):
        column = outputs[name].column
        if column is not None:
            col = table[column]
            if np.any(np.isinf(col)):
                row = int(np.flatnonzero(np.isinf(col))[0])
                raise DataError(f"{source}: measurement column {column!r} has an infinite "
                                f"value in data row {first + row + 1}; leave the cell empty "
                                f"or NaN "
                                f"for 'not measured'")
            Y[:, j] = col
    R = _measurement_variances(spec, output_names, table, source, n, first)
    if row0 is None:
        check_sample_time(spec, time, source)
    return time, U, Y, R


def _measurement_variances(spec: FilterSpec, output_names: Sequence[str], table, source: str,
                           n: int, first: int = 0) -> np.ndarray | None:
    """``(n, ny)`` variances from the spec's ``R_column`` columns (NaN = the spec's R)."""
    outputs = {o.name: o for o in spec.outputs}
    if all(outputs[name].R_column is None for name in output_names):
        return None
    if spec.matrices.get("R") is not None:
        raise SpecError(f"{spec.source or 'spec'}: R_column needs a diagonal R; "
                        f"remove [matrices.R] or the R_column keys")
    R = np.full((n, len(output_names)), np.nan)
    for j, name in enumerate(output_names):
        column = outputs[name].R_column
        if column is None:
            continue
        col = table[column]
        bad = np.flatnonzero(~(np.isnan(col) | (np.isfinite(col) & (col > 0))))
        if bad.size:
            raise DataError(f"{source}: R column {column!r} (output {name!r}) has "
                            f"{col[bad[0]]} in data row {first + bad[0] + 1}; a measurement "
                            f"variance must be positive and finite (empty = the spec's R)")
        R[:, j] = col
    return R


def median_step(time: np.ndarray) -> float:
    """``np.median(np.diff(time))`` of at least two finite times, computed as
    :func:`numpy.median` does (the mean of the middle one or two partitioned steps) but
    without it, which imports :mod:`numpy.ma` (about 15 ms of a run's start-up)."""
    steps = np.diff(time)
    n = steps.size
    middle = [n // 2] if n % 2 else [n // 2 - 1, n // 2]
    part = np.partition(steps, middle)
    return float(np.mean(part[middle[0]:middle[-1] + 1]))


def check_sample_time(spec: FilterSpec, time: np.ndarray, source: str) -> None:
    """Warn where the data's median time step is not the spec's ``sample_time``."""
    dt_spec = spec.sample_time
    if dt_spec is None or time.shape[0] < 2:
        return
    dt = median_step(time)
    if abs(dt - dt_spec) > SAMPLE_TIME_TOLERANCE * dt_spec:
        warnings.warn(f"{source}: the data's time step ({dt:.6g} s) differs from the spec's "
                      f"sample_time ({dt_spec:.6g} s); the filter still uses every "
                      f"sample_factor-th row (sample_factor = {spec.sample_factor}) "
                      f"and adds Q once per filter period", RuntimeWarning, stacklevel=3)


def true_states(data: Mapping[str, Any], plant_states: Sequence[str],
                parameter_names: Sequence[str], rows: np.ndarray,
                source: str) -> tuple[np.ndarray | None, tuple[str, ...]]:
    """``(truth, known)``: the ``<state>:true`` columns at ``rows`` and the states they
    hold, where the data hold every plant state's truth (each estimated parameter's where
    they hold it); else ``(None, ())``. Columns by :func:`fmukf.columns.estimate_columns`
    (a state's own name where nothing clashes)."""
    plant_states, parameter_names = tuple(plant_states), tuple(parameter_names)
    columns, _ = estimate_columns(plant_states + parameter_names, (), parameter_names)
    column = dict(zip(plant_states + parameter_names, columns))
    if not all(column[n] + TRUE_SUFFIX in data for n in plant_states):
        return None, ()
    known = plant_states + tuple(n for n in parameter_names if column[n] + TRUE_SUFFIX in data)
    truth = np.column_stack([numeric(data[column[n] + TRUE_SUFFIX], column[n] + TRUE_SUFFIX,
                                     source)[rows] for n in known])
    return truth, known
