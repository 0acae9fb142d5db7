"""Generating a spec from an FMU (``fmukf init``, :meth:`~fmukf.spec.FilterSpec.from_fmu`).

The defaults, with ``x0_i`` the state of the *initialized* FMU (instantiated, parameters
at their start values, initialization entered and left, events iterated: the state
``fmukf simulate`` starts from, by the same function :func:`fmukf.simulate.load_plant`),
``s_i = max(|x0_i|, nominal_i)`` where the FMU declares a nominal and ``s_i = |x0_i|``
where not (1 where that is 0), and the filter period ``T = sample_factor * sample_time``:

* ``init_i = x0_i``; the FMU's unit is written as a comment next to every number;
* ``P0_i = (0.1 s_i)^2``: a 10 % initial uncertainty;
* ``Q_i = (0.01 s_i)^2 T / 1 s``: a random walk that drifts by 1 % of the scale in
  one second, so that the default does not depend on the sample time chosen;
* ``R_j = (0.01 s_j)^2`` for output ``j`` (``s_j`` from its initial value and
  nominal): a 1 % measurement error;
* ``sample_time`` = the FMU's default-experiment step size, else 0.01 s;
* integrator ``rk4`` with ``step = sample_time / 10`` when the FMU offers Model
  Exchange, else the Co-Simulation FMU's own solver (``fmu``, communication step
  ``sample_time / 10``, mode ``cs-set-states``: a filter writes the states of its
  sigma points and perturbations into the FMU); ``cvode`` gets ``rtol = 1e-6``,
  ``atol = 1e-8`` and no step;
* ``ukf`` / ``ukf-sr`` with ``cvode``: ``alpha = 0.5`` (:data:`ADAPTIVE_ALPHA`) in
  ``[filter.options]``. The adaptive solver chooses its own steps for every sigma
  point, so each carries integration noise of the order of the tolerances, and the
  sigma-point weights, about ``1 / (n alpha^2)``, amplify it: with ``alpha = 1e-3``
  the crane's moments come out off by tens of per cent of a standard deviation, with
  ``alpha = 0.5`` by about 0.1 % (the filters' own default is ``alpha = 1``);
* every input reads the column of its own name (``<name>:input`` where an output or
  ``time`` has that name, :func:`fmukf.columns.data_input_columns`); every output is
  measured from the column of its own name; every real parameter is listed at its start
  value;
* a parameter named in ``estimate``: ``init`` = its start value, ``P0 = (0.1 s)^2``
  with ``s`` its scale (as for a state), ``Q = 0`` (a constant), ``min`` / ``max``
  where the FMU declares them (none is guessed: add ``min = 0`` for a parameter that
  must stay positive).
"""

from __future__ import annotations

import math
import os
import warnings
from dataclasses import replace
from typing import TYPE_CHECKING

from fmukf.columns import data_input_columns
from fmukf.errors import FmukfError, SpecError
from fmukf.fmu import FmuDescription, read_description
from fmukf.spec.choices import ADAPTIVE_INTEGRATORS
from fmukf.spec.parts import InputSpec, IntegratorSpec, OutputSpec, ParameterSpec, StateSpec
from fmukf.spec.values import quote_names
from fmukf.spec.writing import new_document, to_mapping

if TYPE_CHECKING:
    from fmukf.spec.filter_spec import FilterSpec

DEFAULT_SAMPLE_TIME = 0.01
P0_FRACTION = 0.1
Q_FRACTION_PER_SECOND = 0.01
R_FRACTION = 0.01
ADAPTIVE_ALPHA = 0.5
"""Sigma-point spread written into generated ``ukf`` / ``ukf-sr`` specs that use ``cvode``."""


def spec_from_fmu(cls: type[FilterSpec], fmu_path: str | os.PathLike, *, algorithm: str = "ukf",
                  sample_time: float | None = None, integrator: str | None = None,
                  step: float | None = None, estimate: tuple[str, ...] = ()) -> FilterSpec:
    """A ``cls`` for the FMU at ``fmu_path`` (or a ``fmukf:examples/...`` reference) with the
    defaults of the module docstring; the parameters named in ``estimate`` are estimated."""
    from fmukf.examples import is_reference, reference_for, resolve_fmu

    reference = fmu_path if is_reference(fmu_path) else reference_for(fmu_path)
    fmu_path = resolve_fmu(fmu_path).resolve()
    desc = read_description(fmu_path)
    if not desc.states:
        raise SpecError(f"{fmu_path}: the FMU declares no continuous states, so there is "
                        f"nothing to estimate")
    if sample_time is None:
        de = desc.default_experiment
        sample_time = de.step if de is not None and de.step else DEFAULT_SAMPLE_TIME
    sample_time = float(sample_time)
    if not (math.isfinite(sample_time) and sample_time > 0):
        raise SpecError(f"sample_time must be a positive finite number of seconds, "
                        f"got {sample_time!r}")
    if integrator is None:
        integrator = "rk4" if desc.me_capabilities is not None else "fmu"
    if integrator == "cvode":
        integ = IntegratorSpec("cvode", step=step, rtol=1e-6, atol=1e-8)
    else:
        integ = IntegratorSpec(integrator, step=sample_time / 10 if step is None else step)
    period = sample_time
    x_init, y_init = _initialized_values(desc)
    states = []
    for v in desc.states:
        init = x_init[v.name]
        scale = _scale(init, v)
        states.append(StateSpec(
            name=v.name, init=init, P0=_round((P0_FRACTION * scale) ** 2),
            Q=_round((Q_FRACTION_PER_SECOND * scale) ** 2 * period),
            min=v.min, max=v.max))
    outputs = [OutputSpec(v.name, R=_round((R_FRACTION * _scale(y_init.get(v.name, 0.0), v))
                                           ** 2), column=v.name)
               for v in desc.outputs if v.is_real]
    if not outputs:
        raise SpecError(f"{fmu_path}: the FMU declares no real outputs, so a filter has "
                        f"nothing to measure")
    real_inputs = [v.name for v in desc.inputs if v.is_real]
    inputs = [InputSpec(n, column=c) for n, c in
              zip(real_inputs, data_input_columns(real_inputs, [o.name for o in outputs]))]
    parameters = {v.name: float(v.start) for v in desc.parameters
                  if v.is_real and isinstance(v.start, (int, float))}
    named = reference or fmu_path   # in errors, the FMU as the caller gave it
    twice = next((name for i, name in enumerate(estimate) if name in estimate[:i]), None)
    if twice is not None:
        raise SpecError(f"{named}: --estimate {twice}: given twice; name each parameter "
                        f"once")
    estimated = tuple(_estimated_default(desc, name, named) for name in estimate)
    for p in estimated:
        parameters.pop(p.name, None)
    options = ({"alpha": ADAPTIVE_ALPHA}
               if integ.method in ADAPTIVE_INTEGRATORS and algorithm in ("ukf", "ukf-sr")
               else {})
    spec = cls(fmu=reference or str(fmu_path), states=tuple(states), outputs=tuple(outputs),
               inputs=tuple(inputs), parameters=parameters, estimated=estimated,
               algorithm=algorithm, options=options, sample_time=sample_time, integrator=integ,
               mode="cs-set-states" if integ.method == "fmu" else "auto")
    spec.check_fmu(desc)
    return replace(spec, _document=new_document(spec, desc, to_mapping(spec, None)))


def _round(x: float) -> float:
    """``x`` to 3 significant digits, so that generated files read ``1e-06``."""
    return float(f"{x:.3g}")


def _initialized_values(desc: FmuDescription) -> tuple[dict[str, float], dict[str, float]]:
    """States and outputs of the initialized FMU by name (see
    :func:`fmukf.simulate.load_plant`, which gives ``fmukf simulate`` the same state)."""
    from fmukf.simulate import load_plant

    from fmukf.fmu.archive import has_platform_binary

    try:
        model, u_start, x0 = load_plant(desc.path)
    except FmukfError as exc:
        if has_platform_binary(desc.path, desc.fmi_version):
            raise   # a damaged archive or binary: the spec's run would fail the same way
        # no binary for this platform (an FMU for another machine): the declared starts
        warnings.warn(f"{desc.path.name}: cannot initialize the FMU here ({exc}); the "
                      f"spec's init values are the modelDescription's start values (0 "
                      f"where absent)", RuntimeWarning, stacklevel=4)
        starts = {v.name: float(v.start) if isinstance(v.start, (int, float)) else 0.0
                  for v in (*desc.states, *desc.outputs)}
        return ({v.name: starts[v.name] for v in desc.states},
                {v.name: starts[v.name] for v in desc.outputs})
    try:
        u0 = [u_start.get(n, 0.0) for n in model.input_names]
        y0 = model.output(x0, u0, getattr(model, "start_time", 0.0)) if model.ny else []
        return (dict(zip(model.state_names, map(float, x0))),
                dict(zip(model.output_names, map(float, y0))))
    finally:
        model.close()


def _estimated_default(desc: FmuDescription, name: str, fmu_path) -> ParameterSpec:
    """``[parameters."name"]`` of a generated spec (module docstring)."""
    v = desc.variables.get(name)
    if v is None or v not in desc.parameters or not v.is_real \
            or not isinstance(v.start, (int, float)):
        valid = [q.name for q in desc.parameters if q.is_real]
        raise SpecError(f"{fmu_path}: --estimate {name}: not a real parameter with a start "
                        f"value; real parameters: {quote_names(valid)}")
    init = float(v.start)
    lo, hi = v.min, v.max
    if (lo is not None and init <= lo) or (hi is not None and init >= hi):
        raise SpecError(f"{fmu_path}: --estimate {name}: its start value {init!r} lies on or "
                        f"outside its declared range [{lo}, {hi}]; an estimated parameter "
                        f"starts strictly inside it (write the table by hand with such an "
                        f"init)")
    return ParameterSpec(name, init=init, P0=_round((P0_FRACTION * _scale(init, v)) ** 2),
                         Q=0.0, min=lo, max=hi)


def _scale(value: float, v) -> float:
    """``max(|value|, nominal)`` where the FMU declares a nominal, else ``|value|``; 1 for 0."""
    s = abs(value) if v.nominal is None else max(abs(value), abs(v.nominal))
    return s if s > 0 and math.isfinite(s) else 1.0
