"""A spec for a plant given as a Python model (:class:`~fmukf.models.PythonModel`,
:class:`~fmukf.models.LinearModel`, any :class:`~fmukf.models.Model`): the noise, the
initial estimate, the estimated parameters and the data columns, given in Python.

Such a spec names its plant ``python:<class name>`` instead of an FMU file: it is made
live with the model itself, ``Estimator(spec, model=model)`` (or
:meth:`fmukf.Estimator.for_model`), and :func:`fmukf.tune` tunes it through that
estimator. It saves and loads like any spec; a loaded one still needs its model.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any

from fmukf.errors import SpecError
from fmukf.spec.parts import InputSpec, OutputSpec, ParameterSpec, StateSpec

if TYPE_CHECKING:
    from fmukf.spec.filter_spec import FilterSpec

__all__ = ["PYTHON_MODEL_PREFIX", "is_python_model", "spec_for_model"]

PYTHON_MODEL_PREFIX = "python:"
"""How a spec names a plant that is a Python model rather than an FMU file."""


def is_python_model(fmu: str) -> bool:
    """Whether a spec's ``[fmu] path`` names a Python model (``python:<name>``)."""
    return fmu.startswith(PYTHON_MODEL_PREFIX)


def _per_name(values, names: Sequence[str], what: str, key: str) -> list[float]:
    """One number per name from a ``{name: value}`` mapping (every name), a sequence in
    ``names`` order, or one number for all."""
    if isinstance(values, Mapping):
        unknown = [k for k in values if k not in names]
        missing = [n for n in names if n not in values]
        if unknown or missing:
            raise SpecError(f"{key}: {what}s are {', '.join(names)}"
                            + (f"; unknown: {', '.join(map(str, unknown))}" if unknown else "")
                            + (f"; missing: {', '.join(missing)}" if missing else ""))
        out = [values[n] for n in names]
    elif isinstance(values, (int, float)) and not isinstance(values, bool):
        out = [values] * len(names)
    else:
        out = list(values)
        if len(out) != len(names):
            raise SpecError(f"{key}: need {len(names)} values, one per {what} "
                            f"({', '.join(names)}), got {len(out)}")
    try:
        return [float(v) for v in out]
    except (TypeError, ValueError):
        raise SpecError(f"{key}: need numbers, got {out!r}") from None


def spec_for_model(cls: type[FilterSpec], model, *, init, P0, Q, R, algorithm: str = "ukf",
                   sample_time: float | None = None, sample_factor: int = 1,
                   options: Mapping[str, Any] | None = None,
                   columns: Mapping[str, str | None] | None = None,
                   inputs: Mapping[str, str | float] | None = None,
                   estimate: Mapping[str, Mapping[str, float]] | None = None,
                   time_column: str = "time") -> FilterSpec:
    """A ``cls`` for ``model`` (module docstring). ``init``, ``P0``, ``Q``: per state,
    ``R``: per output, each a ``{name: value}`` mapping, a sequence in the model's order
    or one number for all. ``columns`` maps outputs to their data columns (default: the
    output's name; None = never measured), ``inputs`` inputs to a column name or a
    constant value (default: the input's name). ``estimate`` maps the model's parameters
    to estimate with the states to their tables (``init``, ``P0``, optional ``Q``,
    ``min``, ``max``: physical units, as a spec's ``[parameters."p"]``)."""
    states = tuple(model.state_names)
    outputs = tuple(model.output_names)
    x0 = _per_name(init, states, "state", "init")
    p0 = _per_name(P0, states, "state", "P0")
    q = _per_name(Q, states, "state", "Q")
    r = _per_name(R, outputs, "output", "R")
    columns = dict(columns or {})
    unknown = [k for k in columns if k not in outputs]
    if unknown:
        raise SpecError(f"columns: {', '.join(map(str, unknown))} are not outputs of the model; "
                        f"its outputs: {', '.join(outputs)}")
    ins = dict(inputs or {})
    unknown = [k for k in ins if k not in model.input_names]
    if unknown:
        raise SpecError(f"inputs: {', '.join(map(str, unknown))} are not inputs of the model; "
                        f"its inputs: {', '.join(model.input_names) or 'none'}")
    input_specs = []
    for n in model.input_names:
        given = ins.get(n, n)
        if isinstance(given, str):
            input_specs.append(InputSpec(n, column=given))
        elif isinstance(given, (int, float)) and not isinstance(given, bool) \
                and math.isfinite(given):
            input_specs.append(InputSpec(n, value=float(given)))
        else:
            raise SpecError(f"inputs: {n!r}: give a column name or a finite constant, got "
                            f"{given!r}")
    estimated = []
    for name, table in (estimate or {}).items():
        if not isinstance(table, Mapping) or "init" not in table or "P0" not in table:
            raise SpecError(f"estimate: {name!r}: give a table with init and P0 (optional Q, "
                            f"min, max), got {table!r}")
        bad = [k for k in table if k not in ("init", "P0", "Q", "min", "max")]
        if bad:
            raise SpecError(f"estimate: {name!r}: unknown key(s) {', '.join(map(str, bad))}; "
                            f"keys: init, P0, Q, min, max")
        estimated.append(ParameterSpec(name, **{k: float(v) for k, v in table.items()}))
    return cls(fmu=f"{PYTHON_MODEL_PREFIX}{type(model).__name__}",
               states=tuple(StateSpec(n, a, b, c) for n, a, b, c in zip(states, x0, q, p0)),
               outputs=tuple(OutputSpec(n, v, columns.get(n, n)) for n, v in zip(outputs, r)),
               inputs=tuple(input_specs), algorithm=algorithm, options=dict(options or {}),
               sample_time=sample_time, sample_factor=sample_factor,
               estimated=tuple(estimated), time_column=time_column)
