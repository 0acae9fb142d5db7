"""The names of the columns fmukf writes: one scheme for states, parameters, outputs, inputs.

Every variable has a *column name*, its own name unless that is taken, and each of its
columns is that column name, alone or with a suffix (``:sd``, ``:innovation``, ...).
A name is taken by fmukf's own columns (:data:`RESERVED`) and, in this order, by the
states, the estimated parameters and the outputs: a later variable whose name is
taken gets ``<name>:<kind>`` (``x0:output`` for an output ``x0`` of an FMU whose state
``x0`` is also its output). Where nothing clashes, every column name is the variable's
own name. docs/outputs.md lists every column.

In a data table (``fmukf simulate``'s, what ``fmukf run`` reads) the inputs and the
measured outputs have plain columns (an input named like an output, or ``time``, gets
``<name>:input``); truth columns are ``<column name>:true``.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence

__all__ = ["RESERVED", "SD", "TRUE", "INNOVATION", "GATED", "SMOOTHED", "SMOOTHED_SD",
           "KIND_SUFFIX", "estimate_columns", "data_input_columns",
           "read_estimate_columns"]

RESERVED = ("time", "nis", "nees", "nees_dof")
"""fmukf's own columns of an estimates table: no variable's column name is one of them."""

SD = ":sd"
TRUE = ":true"
INNOVATION = ":innovation"
GATED = ":gated"
SMOOTHED = ":smoothed"
SMOOTHED_SD = ":smoothed_sd"
KIND_SUFFIX = {"state": ":state", "parameter": ":parameter", "output": ":output",
               "input": ":input"}


def _assign(kinds: Iterable[tuple[str, Sequence[str]]], taken: Iterable[str]) -> dict:
    """``{kind: [column name per variable]}``, each kind's names taken after the earlier."""
    used = set(taken)
    out: dict[str, list[str]] = {}
    for kind, names in kinds:
        columns = []
        for n in names:
            column = n
            while column in used:
                column += KIND_SUFFIX[kind]
            columns.append(column)
            used.add(column)
        used.update(names)
        out[kind] = columns
    return out


def estimate_columns(states: Sequence[str], outputs: Sequence[str],
                     parameters: Sequence[str] = ()) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """The column names of the filter's ``states`` (the plant states and the estimated
    ``parameters`` among them) and of the ``outputs`` in an estimates table."""
    params = set(parameters)
    plant = [n for n in states if n not in params]
    estimated = [n for n in states if n in params]
    got = _assign([("state", plant), ("parameter", estimated), ("output", outputs)], RESERVED)
    by_name = dict(zip(plant, got["state"])) | dict(zip(estimated, got["parameter"]))
    return tuple(by_name[n] for n in states), tuple(got["output"])


def data_input_columns(inputs: Sequence[str], outputs: Sequence[str]) -> tuple[str, ...]:
    """The column of each input in a data table: its name, or ``<name>:input`` where the
    name is ``time`` or an output's (whose measurement has the plain column)."""
    return tuple(_assign([("input", inputs)], ("time", *outputs))["input"])


def read_estimate_columns(table: Mapping) -> tuple[list[str], list[tuple[str, str]]]:
    """``(states, outputs)`` of an estimates table: the column names of the states (and
    parameters), each with a ``:sd`` column, and ``(name, column name)`` of each output
    (found by its ``:innovation`` column; ``name`` without the ``:output`` suffix)."""
    outputs = []
    for c in table:
        if c.endswith(INNOVATION):
            column = c[: -len(INNOVATION)]
            kind = KIND_SUFFIX["output"]
            name = column[: -len(kind)] if column.endswith(kind) else column
            outputs.append((name, column))
    output_columns = {c for _, c in outputs}
    states = [c[: -len(SD)] for c in table
              if c.endswith(SD) and c[: -len(SD)] in table and c[: -len(SD)] not in output_columns]
    return states, outputs
