"""``fmukf export``: a filter spec as an FMI 2.0 or 3.0 Co-Simulation FMU, with no Python at
run time.

The FMU holds the plant FMU (whole, under ``resources/plant/``; FMI 2 or FMI 3, in
Model Exchange, with or without events: a plant with events or discrete state runs the
compiled core's event protocol from its reference FMU state, as ``fmukf run`` does), the
spec's numbers (``resources/filter.cfg``, :func:`filter_config`)
and one binary compiled from the FMI wrapper ``cs_fmi2.c`` or ``cs_fmi3.c`` over the
shared estimator's units (``estimator.c`` and those it calls) and the compiled core's
(the same C code behind ``fmukf run``). At instantiate the binary loads the plant's Model Exchange binary with
``dlopen``; ``doStep`` runs the filter at each filter sample inside the step.
Interface (value references in this order):

* inputs: every plant input (``u``, start = the spec's held value or 0), then one
  measurement per output, ``m_<output>`` (start NaN; NaN = not measured);
* outputs: ``x_<state>`` / ``sd_<state>`` (estimate and standard deviation of
  every state, then of every estimated parameter in physical units, as ``fmukf run``
  writes them), ``x_<output>`` / ``sd_<output>`` (the output of the estimate and its
  first-order standard deviation), ``nis`` (0 without an update), ``updated`` (the
  measurements the last update used), ``xp_<state>`` (the estimate predicted to the end of
  the communication step); all finite from initialization on;
* parameters: ``init_<state>``, ``Q_<state>``, ``P0_<state>`` (states, then estimated
  parameters, whose values are physical as in the spec) and ``R_<output>`` (a
  value reference each, skipped where the spec gives a full matrix);
* FMI 3 only: the independent variable ``time`` (the last communication point).

Names are the FMU names with every character outside ``[A-Za-z0-9_]`` written
as ``_``, the estimates named after ``fmukf run``'s columns (:mod:`fmukf.columns`: an
output that shares a state's name is ``x_<output>_output`` / ``sd_<output>_output``); a
name still taken (by an earlier variable, or the FMU's own ``nis`` and FMI 3's
``time``) gets the first free ``_2``, ``_3``, ...; the descriptions hold the original
names.
"""

from __future__ import annotations

import dataclasses
import os
import re
import tempfile
import uuid
import zipfile
from pathlib import Path
from urllib.parse import quote
from xml.etree import ElementTree
from xml.sax.saxutils import quoteattr

import numpy as np

from fmukf.columns import estimate_columns
from fmukf.errors import FmukfError, SpecError

__all__ = ["ExportError", "export_fmu"]


class ExportError(FmukfError):
    """A spec the exported FMU cannot carry (names what is missing)."""


def _fmi_name(prefix: str, name: str) -> str:
    return prefix + re.sub(r"[^A-Za-z0-9_]", "_", name)


def free_name(name: str, taken: set[str]) -> str:
    """``name``, or where it is ``taken`` the first free ``<name>_2``, ``<name>_3``, ..."""
    base, k = name, 2
    while name in taken:
        name, k = f"{base}_{k}", k + 1
    return name


def _flag(value: bool) -> str:
    return "true" if value else "false"


def _numbers(values) -> str:
    return " ".join(repr(float(v)) for v in np.asarray(values, dtype=float).reshape(-1))


def _check_supported(spec, model, filt) -> None:
    """:class:`ExportError` naming what the C core lacks for this spec, else nothing."""
    from fmukf.filters.ekf import EKF, SquareRootEKF
    from fmukf.filters.sigma_points import MerweScaledSigmaPoints
    from fmukf.filters.ukf import UKF, SquareRootUKF
    from fmukf.integrators.explicit import ExplicitRungeKutta

    where = spec.source or "spec"
    model = getattr(model, "base", model)   # the plant under estimated parameters
    inst = getattr(model, "_inst", None)
    if inst is None or inst.interface != "me":
        raise ExportError(f"{where}: the exported FMU needs the plant in Model Exchange, but "
                          f"{spec.fmu_path} runs as Co-Simulation (mode {spec.mode!r}); use a plant "
                          f"FMU that offers Model Exchange")
    integ = model.integrator
    if not isinstance(integ, ExplicitRungeKutta) or type(integ)._step is not ExplicitRungeKutta._step:
        raise ExportError(f"{where}: [integrator] method = {spec.integrator.method!r} is not in "
                          f"the C core, which integrates with fixed-step explicit Runge-Kutta "
                          f"methods only (e.g. 'rk4')")
    if model.nx == 0:
        raise ExportError(f"{where}: {spec.fmu_path} has no continuous states, and the exported "
                          f"FMU's C core integrates continuous states; `fmukf run` estimates it "
                          f"on the Python path")
    if model.has_discrete_state and model._snapshot is None:
        raise ExportError(f"{where}: {spec.fmu_path} " + "; and ".join(_event_reasons(model))
                          + f", so the exported FMU's C core starts every filter member from "
                          f"the plant's reference FMU state, but the plant "
                          f"{_fmu_state_failure(model)}; `fmukf run` estimates it on the Python "
                          f"path (each member from the discrete state the one before left); a "
                          f"plant whose FMU state can be got and set would export")
    if type(filt) not in (UKF, SquareRootUKF, EKF, SquareRootEKF) or (
            isinstance(filt, UKF) and type(filt.points) is not MerweScaledSigmaPoints):
        raise ExportError(f"{where}: [filter] algorithm = {spec.algorithm!r} is not in the C "
                          f"core (it has 'ukf', 'ukf-sr', 'ekf', 'ekf-sr')")
    per_row = [o.name for o in spec.outputs if o.R_column]
    if per_row:
        raise ExportError(f"{where}: [outputs] R_column for {per_row}: a per-row measurement "
                          f"variance is not an input of the exported FMU; remove R_column")
    fixed = [v.name for v in getattr(model, "_estimated", ()) if v.variability == "fixed"]
    if fixed:
        raise ExportError(f"{where}: [parameters] estimates the fixed parameter(s) "
                          f"{', '.join(fixed)}, which need a re-initialized plant per "
                          f"value; the C core writes tunable parameters only (in event mode): "
                          f"use a plant that declares them tunable, or fixed values to export")


def _event_reasons(model) -> list[str]:
    """What makes the plant ``model`` (an :class:`~fmukf.models.fmu_me.FmuMEModel`) one with
    events or discrete state: the declared attributes or the variables by name."""
    d = model.description
    fmi3 = d.fmi_version.startswith("3")
    out = []
    if d.n_event_indicators:
        out.append(f'declares numberOfEventIndicators="{d.n_event_indicators}" (state events)')
    if model.needs_completed_integrator_step:
        out.append('declares needsCompletedIntegratorStep="true" in <ModelExchange>' if fmi3 else
                   'does not declare completedIntegratorStepNotNeeded="true" in <ModelExchange>, '
                   'so FMI 2 requires fmi2CompletedIntegratorStep after every integrator step')
    if model.has_events and not d.n_event_indicators and not model.needs_completed_integrator_step:
        out.append("announces a time event at initialization (nextEventTimeDefined after its "
                   "event iteration)")
    discrete = [v.name for v in d.variables.values()
                if v.variability == "discrete" and v.causality in ("local", "output")]
    if discrete:
        out.append(f'has the discrete local or output variables {", ".join(discrete)} '
                   f'(variability="discrete", state carried between samples)')
    return out


def _fmu_state_failure(model) -> str:
    """Why the plant ``model`` has no working FMU state: the attribute it declares, or the
    round trip that failed at load."""
    fmi3 = model.description.fmi_version.startswith("3")
    attribute = "canGetAndSetFMUState" if fmi3 else "canGetAndSetFMUstate"
    if not model.description.me_capabilities.can_get_and_set_fmu_state:
        return f'declares {attribute}="false"'
    return (f'declares {attribute}="true" but its FMU state round trip (Get, then Set) failed '
            f'when it was loaded (the FmuCapabilityWarning names the call and its status)')


def _binary_member(fmi_version: int, model_identifier: str) -> str:
    """Where an FMU of ``fmi_version`` keeps its binary for this platform."""
    import fmpy

    folder = fmpy.platform if fmi_version == 2 else fmpy.platform_tuple
    return f"binaries/{folder}/{model_identifier}{fmpy.sharedLibraryExtension}"


def _plant_binary(archive: zipfile.ZipFile, fmi_version: int, model_identifier: str) -> str:
    member = _binary_member(fmi_version, model_identifier)
    if member not in archive.namelist():
        have = sorted({n.split("/")[1] for n in archive.namelist()
                       if n.startswith("binaries/") and n.count("/") >= 2})
        raise ExportError(f"{archive.filename}: the plant FMU has no binary {member} for this platform "
                          f"({member.split('/')[1]}); it has binaries for {have or 'no platform'}")
    return member


def filter_config(spec, estimator, filt, plant_binary: str) -> str:
    """The text of ``resources/filter.cfg``: one ``key numbers...`` line per item
    (``plant_binary``: the plant's binary inside the plant FMU)."""
    model = estimator.model           # the filter's: with estimated parameters, augmented
    plant = getattr(model, "base", model)
    d = plant.description
    plant_fmi = 3 if d.fmi_version.startswith("3") else 2
    real_types = ("Float64",) if plant_fmi == 3 else ("Real",)
    int_types = ("Int32",) if plant_fmi == 3 else ("Integer", "Enumeration")
    tab = plant.integrator.tableau
    directional = bool(plant.uses_directional_derivatives)
    events = bool(plant.has_discrete_state)   # the core's event protocol (engine/kernel.py)
    sqrt_form = filt.name.endswith("-sr")
    unscented = filt.name.startswith("ukf")
    gate, joint = filt.gate.table()
    est = filt._est
    inputs = {i.name: i for i in spec.inputs}
    u0 = [inputs[n].value if inputs[n].value is not None else 0.0 for n in model.input_names]
    params_real, params_int = [], []
    estimated = spec.estimated
    # the plant is initialized with each estimated parameter at its init (Estimator)
    overrides = {**dict(spec.parameters), **{p.name: p.init for p in estimated}}
    for name, value in overrides.items():
        var = d.variables[name]
        if var.type_name in real_types:
            params_real.append((var.value_reference, float(value)))
        elif var.type_name in int_types:
            params_int.append((var.value_reference, int(value)))
        else:
            raise ExportError(f"{spec.source or 'spec'}: [parameters] {name} is of type "
                              f"{var.type_name}, which the exported FMU does not set (it sets "
                              f"{', '.join(real_types + int_types)})")
    step = plant.integrator.step
    kinds = [0 if p.min is None and p.max is None else 1 if p.max is None else
             2 if p.min is None else 3 for p in estimated]   # engine.h FE_P_*
    lines = {
        "plant_id": d.me_model_identifier,
        "plant_guid": d.instantiation_token,
        "plant_binary": plant_binary,
        "plant_fmi": plant_fmi,
        "nx": model.nx, "nu": model.nu, "ny": model.ny, "np": len(estimated),
        "kind": 0 if unscented else 1,
        "sqrt_form": int(sqrt_form),
        "joseph": int(bool(getattr(filt, "joseph", True))),
        "jac_route": {"sensitivity": 0, "central": 1, "forward": 2}[plant.jacobian_method],
        "out_route": 0 if directional and model.ny > 0 else 1,
        "stages": tab.stages,
        **{f"par_{k}": int(k == "init" or k not in spec.matrices) for k in ("init", "Q", "P0", "R")},
        "joint": int(joint), "has_gate": int(gate is not None), "gate_limit": filt.gate.limit,
        "has_bounds": int(bool(filt._has_bounds)),
        "npr": len(params_real), "npi": len(params_int),
        "period": spec.filter_period,
        "step": -1.0 if step is None else float(step),
        "gamma": float(filt.points.gamma) if unscented else 0.0,
        "A": tab.A, "b": tab.b, "c": tab.c,
        "Q": filt.Q, "Qs": filt.Q_sqrt, "R": filt.R,
        "Wm": filt.points.Wm if unscented else [0.0],
        "Wc": filt.points.Wc if unscented else [0.0],
        "lower": filt.lower, "upper": filt.upper,
        "nominals": model.state_nominals,
        "P0d": np.diag(estimator.P0) if np.ndim(estimator.P0) == 2 else estimator.P0,
        "x0": est.mean, "PL0": est.chol if sqrt_form else est.cov,
        "gate": gate if gate is not None else [0.0],
        "u0": u0 or [0.0],
        "u_vr": [v.value_reference for v in plant._inputs] or [0],
        "y_vr": [v.value_reference for v in plant._outputs] or [0],
        "x_vr": [v.value_reference for v in d.states],
        "dx_vr": [v.value_reference for v in d.derivatives],
        "pr_vr": [r for r, _ in params_real] or [0], "pr_val": [v for _, v in params_real] or [0.0],
        "pi_vr": [r for r, _ in params_int] or [0], "pi_val": [v for _, v in params_int] or [0.0],
        "p_vr": [d.variables[p.name].value_reference for p in estimated] or [0],
        "p_kind": kinds or [0],
        "p_min": [0.0 if p.min is None else p.min for p in estimated] or [0.0],
        "p_max": [0.0 if p.max is None else p.max for p in estimated] or [0.0],
        "p_init": [p.init for p in estimated] or [0.0],
        "p_P0": [p.P0 for p in estimated] or [0.0],
        "p_Q": [p.Q for p in estimated] or [0.0],
        "events": int(events),
        "nz": d.n_event_indicators if events else 0,
        "needs_completed": int(events and plant.needs_completed_integrator_step
                               and plant._completed_step_works),
        "follow": int(events and plant.follow_estimate),
        "max_events": plant.max_events,
        "plant_serialize": int(d.me_capabilities.can_serialize_fmu_state),
    }
    out = []
    for key, value in lines.items():
        if isinstance(value, str):
            out.append(f"{key} {value}")
        elif isinstance(value, (int, np.integer)) and not isinstance(value, bool):
            out.append(f"{key} {int(value)}")
        elif isinstance(value, float):
            out.append(f"{key} {value!r}")
        elif key.endswith("_vr") or key == "p_kind":
            out.append(f"{key} " + " ".join(str(int(v)) for v in value))
        else:
            out.append(f"{key} {_numbers(value)}")
    return "\n".join(out) + "\n"


@dataclasses.dataclass(frozen=True)
class _Variable:
    name: str
    value_reference: int
    causality: str
    description: str
    start: str | None
    #: after initialization, the output follows these parameters (their names): the
    #: ModelStructure's InitialUnknown dependencies
    initial_dependencies: tuple[str, ...] = ()


def _variables(estimator, spec, fmi_version: int) -> tuple[list[_Variable], int]:
    """The exported FMU's variables, value references in the wrapper's layout
    (``estimator.c``, ``slot()``), and the value reference after them, that of FMI 3's
    independent variable ``time``."""
    model = estimator.model
    inputs = {i.name: i for i in spec.inputs}
    out: list[_Variable] = []
    next_vr = [0]
    names: set[str] = {"nis", "updated", "time"} if fmi_version == 3 else {"nis", "updated"}

    def var(name, causality, description, start=None, depends=(), own=False):
        name = name if own else free_name(name, names)
        names.add(name)
        out.append(_Variable(name, next_vr[0], causality, description, start, tuple(depends)))
        next_vr[0] += 1

    # the parameters each output follows after initialization: x and xp of a state its
    # init, its sd its P0 (an estimated parameter's also its init: the slope of its
    # transform), an output and its sd every init and P0 (H at x0, H P0 H^T)
    estimated = {p.name: p for p in spec.estimated}
    per_state = {key: key == "init" or key not in spec.matrices for key in ("init", "P0")}

    def params(key, members):
        return [_fmi_name(key + "_", n) for n in members] if per_state[key] else []

    for n in model.input_names:
        value = inputs[n].value if inputs[n].value is not None else 0.0
        var(_fmi_name("", n), "input", f"plant input {n}", repr(float(value)))
    for n in model.output_names:
        var(_fmi_name("m_", n), "input", f"measurement of {n} (NaN = not measured)", "NaN")
    # the columns of 'fmukf run': an output named like a state is '<name>:output'
    state_columns, output_columns = estimate_columns(model.state_names, model.output_names,
                                                     tuple(estimated))

    def what(n):
        return f"parameter {n}" if n in estimated else f"state {n}"

    every = params("init", model.state_names) + params("P0", model.state_names)
    for n, c in zip(model.state_names, state_columns):
        var(_fmi_name("x_", c), "output", f"estimate of {what(n)}",
            depends=params("init", [n]))
    for n, c in zip(model.state_names, state_columns):
        var(_fmi_name("sd_", c), "output", f"standard deviation of the estimate of {what(n)}",
            depends=params("init", [n] if n in estimated else []) + params("P0", [n]))
    for n, c in zip(model.output_names, output_columns):
        var(_fmi_name("x_", c), "output", f"output {n} of the estimate",
            depends=params("init", model.state_names))
    for n, c in zip(model.output_names, output_columns):
        var(_fmi_name("sd_", c), "output", f"standard deviation of output {n} (first "
                                           f"order, sqrt(diag(H P H^T)))", depends=every)
    var("nis", "output", "normalized innovation squared of the last sample's update (0: no "
                         "update, see updated)", own=True)
    var("updated", "output", "number of measurements the last sample's update used (0: "
                             "none, the estimate is the prediction)", own=True)
    for n, c in zip(model.state_names, state_columns):
        var(_fmi_name("xp_", c), "output", f"estimate of {what(n)} predicted to the end of "
                                           f"the last communication step",
            depends=params("init", [n]))
    states = {**{x.name: x for x in spec.states}, **estimated}   # init, Q, P0 alike
    outs = {o.name: o for o in spec.outputs}
    groups = [("init", "initial estimate of", model.state_names, lambda n: states[n].init),
              ("Q", "process-noise variance per filter period of", model.state_names,
               lambda n: states[n].Q),
              ("P0", "variance of the initial estimate of", model.state_names,
               lambda n: states[n].P0),
              ("R", "measurement-noise variance of", model.output_names, lambda n: outs[n].R)]
    for key, text, members, value in groups:
        for n in members:
            if key == "init" or key not in spec.matrices:
                var(_fmi_name(key + "_", n), "parameter", f"{text} {n}", repr(float(value(n))))
            else:   # a full matrix in the spec: not per-variable parameters
                next_vr[0] += 1
    return out, next_vr[0]


#: the log categories the estimator's own messages use (messages.c, est_log)
_OWN_CATEGORIES = (("logStatusDiscard", None), ("logStatusError", None))


def plant_log_categories(archive: zipfile.ZipFile) -> list[tuple[str, str | None]]:
    """(name, description) of each log category the plant FMU in ``archive`` declares: the
    estimator passes the plant's messages on under the plant's own categories."""
    root = ElementTree.fromstring(archive.read("modelDescription.xml"))
    return [(c.get("name"), c.get("description"))
            for c in root.findall("LogCategories/Category") if c.get("name")]


def _declared_categories(plant: list[tuple[str, str | None]]) -> list[tuple[str, str | None]]:
    """The exported FMU's log categories: the estimator's own, then the plant's not among
    them, once each."""
    out: dict[str, str | None] = {}
    for name, description in [*_OWN_CATEGORIES, *plant]:
        out.setdefault(name, description)
    return list(out.items())


def categories_config(plant: list[tuple[str, str | None]]) -> str:
    """The ``log_categories`` line of ``filter.cfg``: the declared category names (which
    fmi2SetDebugLogging / fmi3SetDebugLogging may name), each percent-escaped."""
    return "log_categories " + " ".join(quote(name, safe="")
                                         for name, _ in _declared_categories(plant)) + "\n"


def _log_categories(plant: list[tuple[str, str | None]]) -> list[str]:
    """The ``<Category>`` rows of the model description."""
    return [f"    <Category name={quoteattr(name)}"
            + ("" if description is None else f" description={quoteattr(description)}") + "/>"
            for name, description in _declared_categories(plant)]


def _refs(v: _Variable, ref) -> str:
    """The InitialUnknown dependencies of output ``v``, each named by ``ref(name)``."""
    return " ".join(str(ref(n)) for n in v.initial_dependencies)


def model_description(identifier: str, guid: str, estimator, spec, start: float,
                      fmi_version: int = 2,
                      plant_categories: list[tuple[str, str | None]] = ()) -> str:
    """``modelDescription.xml`` of the exported FMU (FMI 2.0 or 3.0 Co-Simulation);
    ``plant_categories``: the nested plant's log categories (:func:`plant_log_categories`),
    declared too, after the estimator's own."""
    variables, time_vr = _variables(estimator, spec, fmi_version)
    by_name = {v.name: v for v in variables}
    index = {v.name: i + 1 for i, v in enumerate(variables)}   # FMI 2: ScalarVariable index
    plant = getattr(estimator.model, "base", estimator.model)
    d = plant.description
    text = f"{spec.algorithm} estimator of {d.model_name}, exported by fmukf"
    # the estimator's FMU state carries a plant with events' reference FMU state, which
    # serializes only where the plant's does (fmu_state.c); one plant instance per estimator
    serialize = _flag(not plant.has_discrete_state or d.me_capabilities.can_serialize_fmu_state)
    once = (' canBeInstantiatedOnlyOncePerProcess="true"'
            if d.me_capabilities.can_be_instantiated_only_once_per_process else "")

    def attrs(v: _Variable) -> str:
        variability = ('variability="fixed" initial="exact"' if v.causality == "parameter"
                       else 'variability="continuous"')
        return (f'name={quoteattr(v.name)} valueReference="{v.value_reference}" '
                f'causality="{v.causality}" {variability} description={quoteattr(v.description)}')

    if fmi_version == 3:
        root = f'fmiVersion="3.0" modelName={quoteattr(identifier)} instantiationToken="{guid}"'
        capabilities = (f'canGetAndSetFMUState="true" canSerializeFMUState="{serialize}" '
                        f'hasEventMode="false"{once}')
        rows = [f'    <Float64 name="time" valueReference="{time_vr}" causality="independent" '
                f'variability="continuous" description="time (the last communication point)"/>']
        rows += [f"    <Float64 {attrs(v)}" + ("" if v.start is None else f' start="{v.start}"')
                 + "/>" for v in variables]
        outputs = [v for v in variables if v.causality == "output"]
        structure = ([f'    <Output valueReference="{v.value_reference}" dependencies=""/>'
                      for v in outputs]
                     + [f'    <InitialUnknown valueReference="{v.value_reference}" '
                        f'dependencies="{_refs(v, lambda n: by_name[n].value_reference)}"/>'
                        for v in outputs])
    else:
        root = (f'fmiVersion="2.0" modelName={quoteattr(identifier)} guid="{guid}" '
                f'numberOfEventIndicators="0"')
        capabilities = (f'canGetAndSetFMUstate="true" canSerializeFMUstate="{serialize}" '
                        f'canNotUseMemoryManagementFunctions="true"{once}')
        rows = [f"    <ScalarVariable {attrs(v)}>"
                + ("<Real/>" if v.start is None else f'<Real start="{v.start}"/>')
                + "</ScalarVariable>" for v in variables]
        outputs = [v for v in variables if v.causality == "output"]
        listed = [f'      <Unknown index="{index[v.name]}" dependencies=""/>' for v in outputs]
        initial = [f'      <Unknown index="{index[v.name]}" '
                   f'dependencies="{_refs(v, index.get)}"/>'
                   for v in outputs]
        structure = ["    <Outputs>", *listed, "    </Outputs>",
                     "    <InitialUnknowns>", *initial, "    </InitialUnknowns>"]
    return f"""<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription {root}
    description={quoteattr(text)} generationTool="fmukf" variableNamingConvention="structured">
  <CoSimulation modelIdentifier={quoteattr(identifier)} canHandleVariableCommunicationStepSize="true"
      {capabilities}/>
  <LogCategories>
{chr(10).join(_log_categories(list(plant_categories)))}
  </LogCategories>
  <DefaultExperiment startTime="{start!r}" stepSize="{spec.sample_time!r}"/>
  <ModelVariables>
{chr(10).join(rows)}
  </ModelVariables>
  <ModelStructure>
{chr(10).join(structure)}
  </ModelStructure>
</fmiModelDescription>
"""


def export_fmu(spec_path: str | os.PathLike, output: str | os.PathLike,
               fmi_version: int = 2) -> Path:
    """Write the estimator FMU of the spec at ``spec_path`` to ``output``; return its path.

    Raises :class:`ExportError` for a spec the C core cannot carry (naming what is
    missing), :class:`~fmukf.errors.SpecError` for a bad spec, and
    :class:`~fmukf.errors.BuildError` when the binary cannot be compiled. Nothing
    is written unless the whole FMU is (atomic move).
    """
    from fmukf.estimator import Estimator
    from fmukf.export.build import build_estimator_binary
    from fmukf.fmu.description import read_description
    from fmukf.spec import FilterSpec

    if fmi_version not in (2, 3):
        raise ExportError(f"--fmi-version {fmi_version}: the exported FMU is FMI 2.0 or 3.0 "
                          f"Co-Simulation; use --fmi-version 2 or 3")
    out = Path(output)
    identifier = re.sub(r"[^A-Za-z0-9_]", "_", out.stem) or "estimator"
    if identifier[0].isdigit():
        identifier = "_" + identifier
    spec = FilterSpec.load(spec_path)
    where = spec.source or str(spec_path)
    method = spec.integrator.method
    if spec.mode in ("cs", "cs-set-states") or method == "fmu":
        raise ExportError(f"{where}: the exported FMU runs the plant in Model Exchange, but the "
                          f"spec runs it as Co-Simulation ([fmu] mode = {spec.mode!r}, "
                          f"[integrator] method = {method!r}); use mode = 'me' and 'rk4'")
    if method == "cvode":
        raise ExportError(f"{where}: [integrator] method = 'cvode' is not in the C core, which "
                          f"integrates with fixed-step explicit Runge-Kutta methods only "
                          f"(e.g. 'rk4')")
    if spec.sample_time is None:
        raise SpecError(f"{where}: [filter] sample_time is needed for export")
    d = read_description(spec.fmu_path)
    if d.me_model_identifier is None:
        raise ExportError(f"{where}: {spec.fmu_path} offers no Model Exchange interface, which "
                          f"the exported FMU needs to integrate the plant itself")
    plant_fmi = 3 if d.fmi_version.startswith("3") else 2
    with zipfile.ZipFile(spec.fmu_path) as zf:
        plant_binary = _plant_binary(zf, plant_fmi, d.me_model_identifier)
        # in this process: the export reads the live model's instance (the command line
        # already runs in a supervised worker)
        estimator = Estimator.from_spec(dataclasses.replace(spec, isolate=False))
        try:
            model = estimator.model
            start = 0.0
            filt = estimator.new_filter(t0=start)
            _check_supported(spec, model, filt)
            categories = plant_log_categories(zf)
            config = filter_config(spec, estimator, filt, plant_binary)
            config += categories_config(categories)
            guid = "{" + str(uuid.uuid5(uuid.NAMESPACE_URL,
                                        f"{config}{identifier}{fmi_version}")) + "}"
            config += f"token {guid}\n"   # the binary checks the host's copy against it
            xml = model_description(identifier, guid, estimator, spec, start, fmi_version,
                                    categories)
        finally:
            close = getattr(estimator.model, "close", None)
            if close:
                close()
        binary = build_estimator_binary(fmi_version)
        out.parent.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryDirectory(dir=out.parent, prefix=".export-") as tmp:
            staged = Path(tmp) / "out.fmu"
            with zipfile.ZipFile(staged, "w", zipfile.ZIP_DEFLATED) as fmu:
                fmu.writestr("modelDescription.xml", xml)
                fmu.write(binary, _binary_member(fmi_version, identifier))
                fmu.writestr("resources/filter.cfg", config)
                for item in zf.infolist():
                    if not item.is_dir():
                        fmu.writestr(f"resources/plant/{item.filename}", zf.read(item))
            os.replace(staged, out)
    return out
