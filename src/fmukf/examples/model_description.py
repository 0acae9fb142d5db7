"""The XML of a plant's source FMU: ``modelDescription.xml`` (FMI 2.0 and 3.0) and FMI 3's
``sources/buildDescription.xml``."""

from __future__ import annotations

from fmukf.examples.plant import Plant, Variable
from fmukf.examples.units import unit_exponents

__all__ = ["build_description_fmi3", "model_description_fmi2", "model_description_fmi3"]


def quoteattr(text: str) -> str:
    """:func:`xml.sax.saxutils.quoteattr`, imported when an FMU is built (it imports
    :mod:`urllib.request`, about 40 ms, which loading the compiled core does not need)."""
    from xml.sax.saxutils import quoteattr as quote

    return quote(text)


def _fmt(x: float) -> str:
    return repr(float(x))


def _units_xml(plant: Plant, indent: str) -> list[str]:
    units = sorted({v.unit for v in plant.variables if v.unit is not None})
    if not units:
        return []
    out = [f"{indent}<UnitDefinitions>"]
    for u in units:
        exps = unit_exponents(u)
        attrs = "".join(f' {k}="{e}"' for k, e in exps.items())
        out.append(f'{indent}  <Unit name={quoteattr(u)}><BaseUnit{attrs}/></Unit>')
    out.append(f"{indent}</UnitDefinitions>")
    return out


def _experiment_xml(plant: Plant, indent: str) -> list[str]:
    if not plant.experiment:
        return []
    names = {"start_time": "startTime", "stop_time": "stopTime", "step_size": "stepSize",
             "tolerance": "tolerance"}
    attrs = "".join(f' {names[k]}="{_fmt(v)}"' for k, v in plant.experiment.items())
    return [f"{indent}<DefaultExperiment{attrs}/>"]


def _causality(v: Variable) -> tuple[str, str, str | None]:
    """(causality, variability, initial) of a variable."""
    if v.kind == "independent":
        return "independent", "continuous", None
    if v.kind == "state":
        return ("output" if v.is_output else "local"), "continuous", v.initial or "exact"
    if v.kind == "derivative":
        return "local", "continuous", "calculated"
    if v.kind == "input":
        return "input", "continuous", None
    if v.kind == "output":
        return "output", "continuous", "calculated"
    if v.kind == "parameter":
        return "parameter", v.variability or "tunable", "exact"
    if v.kind == "discrete":
        return "local", "discrete", "exact"
    return "local", "continuous", "calculated"


def _common_attrs(v: Variable) -> str:
    causality, variability, initial = _causality(v)
    s = f'name={quoteattr(v.name)} valueReference="{v.vr}"'
    if v.description:
        s += f" description={quoteattr(v.description)}"
    s += f' causality="{causality}" variability="{variability}"'
    if initial is not None:
        s += f' initial="{initial}"'
    return s


def _type_attrs(v: Variable, derivative_ref: int | None) -> str:
    s = ""
    if v.unit is not None:
        s += f" unit={quoteattr(v.unit)}"
    for key in ("min", "max", "nominal"):
        val = getattr(v, key)
        if val is not None:
            s += f' {key}="{_fmt(val)}"'
    if v.start is not None and v.kind != "independent" and v.initial != "calculated":
        s += f' start="{_fmt(v.start)}"'
    if derivative_ref is not None:
        s += f' derivative="{derivative_ref}"'
    if v.reinit:
        s += ' reinit="true"'
    return s


def _output_dependencies(v: Variable) -> tuple[str, ...] | None:
    """Dependencies in ModelStructure: a state that is an output depends on itself only."""
    return (v.name,) if v.kind == "state" else v.dependencies


#: log categories the wrappers log under: FMI 2's fmi2DoStep and fmi2Get*Status also
#: answer fmi2Discard with a message
_LOG_CATEGORIES = {
    2: (("logStatusDiscard", "discarded FMI calls"), ("logStatusError", "errors of FMI calls")),
    3: (("logStatusError", "errors of FMI calls"),),
}


def _log_categories_xml(indent: str, fmi_version: int) -> list[str]:
    return ([f"{indent}<LogCategories>"]
            + [f'{indent}  <Category name="{name}" description="{text}"/>'
               for name, text in _LOG_CATEGORIES[fmi_version]]
            + [f"{indent}</LogCategories>"])


def _flag(b: bool) -> str:
    return "true" if b else "false"


def model_description_fmi2(plant: Plant, source_files: list[str]) -> str:
    """``modelDescription.xml`` for FMI 2.0 (ScalarVariable indices are 1-based)."""
    caps = plant.capabilities
    index = {v.name: i + 1 for i, v in enumerate(plant.variables)}
    files = "".join(f'<File name="{f}"/>' for f in source_files)
    common = (f' canGetAndSetFMUstate="{_flag(caps["can_get_and_set_fmu_state"])}"'
              f' canSerializeFMUstate="{_flag(caps["can_serialize_fmu_state"])}"'
              f' providesDirectionalDerivative="{_flag(caps["provides_directional_derivative"])}"')
    out = ['<?xml version="1.0" encoding="UTF-8"?>',
           f'<fmiModelDescription fmiVersion="2.0" modelName="{plant.name}" guid="{plant.token(2)}"'
           f" description={quoteattr(plant.description)} generationTool=\"fmukf\""
           f' variableNamingConvention="structured"'
           f' numberOfEventIndicators="{len(plant.event_indicators)}">']
    if caps["model_exchange"]:
        not_needed = _flag(not caps["needs_completed_integrator_step"])
        out += [f'  <ModelExchange modelIdentifier="{plant.name}"'
                f' completedIntegratorStepNotNeeded="{not_needed}"{common}>',
                f"    <SourceFiles>{files}</SourceFiles>", "  </ModelExchange>"]
    if caps["co_simulation"]:
        out += [f'  <CoSimulation modelIdentifier="{plant.name}"'
                f' canHandleVariableCommunicationStepSize="true"{common}>',
                f"    <SourceFiles>{files}</SourceFiles>", "  </CoSimulation>"]
    out += _units_xml(plant, "  ")
    out += _log_categories_xml("  ", 2)
    out += _experiment_xml(plant, "  ")
    out.append("  <ModelVariables>")
    for v in plant.variables:
        dref = index[v.derivative_of] if v.derivative_of else None
        out.append(f"    <ScalarVariable {_common_attrs(v)}><Real{_type_attrs(v, dref)}/></ScalarVariable>")
    out.append("  </ModelVariables>")

    def unknown(v: Variable, with_deps: bool = True) -> str:
        s = f'<Unknown index="{index[v.name]}"'
        deps = _output_dependencies(v)
        if with_deps and deps is not None:
            s += f' dependencies="{" ".join(str(index[d]) for d in deps)}"'
        return s + "/>"

    out.append("  <ModelStructure>")
    if plant.outputs:
        out.append("    <Outputs>" + "".join(unknown(v) for v in plant.outputs)
                   + "</Outputs>")
    if plant.states:
        out.append("    <Derivatives>" + "".join(unknown(v) for v in plant.derivatives) + "</Derivatives>")
    initial = sorted([v for v in plant.outputs if v.kind == "output"] + plant.derivatives
                     + [v for v in plant.states if v.initial == "calculated"], key=lambda v: v.vr)
    if initial:
        out.append("    <InitialUnknowns>" + "".join(unknown(v, False) for v in initial)
                   + "</InitialUnknowns>")
    out += ["  </ModelStructure>", "</fmiModelDescription>", ""]
    return "\n".join(out)


def model_description_fmi3(plant: Plant) -> str:
    """``modelDescription.xml`` for FMI 3.0 (structure refers to value references)."""
    caps = plant.capabilities
    common = (f' canGetAndSetFMUState="{_flag(caps["can_get_and_set_fmu_state"])}"'
              f' canSerializeFMUState="{_flag(caps["can_serialize_fmu_state"])}"'
              f' providesDirectionalDerivatives="{_flag(caps["provides_directional_derivative"])}"'
              f' providesAdjointDerivatives="{_flag(caps["provides_directional_derivative"])}"')
    out = ['<?xml version="1.0" encoding="UTF-8"?>',
           f'<fmiModelDescription fmiVersion="3.0" modelName="{plant.name}"'
           f' instantiationToken="{plant.token(3)}" description={quoteattr(plant.description)}'
           f' generationTool="fmukf" variableNamingConvention="structured">']
    if caps["model_exchange"]:
        needs = _flag(caps["needs_completed_integrator_step"])
        out.append(f'  <ModelExchange modelIdentifier="{plant.name}"'
                   f' needsCompletedIntegratorStep="{needs}"{common}/>')
    if caps["co_simulation"]:
        out.append(f'  <CoSimulation modelIdentifier="{plant.name}" canHandleVariableCommunicationStepSize="true"'
                   f' hasEventMode="false"{common}/>')
    out += _units_xml(plant, "  ")
    out += _log_categories_xml("  ", 3)
    out += _experiment_xml(plant, "  ")
    out.append("  <ModelVariables>")
    vr = {v.name: v.vr for v in plant.variables}
    for v in plant.variables:
        dref = vr[v.derivative_of] if v.derivative_of else None
        out.append(f"    <Float64 {_common_attrs(v)}{_type_attrs(v, dref)}/>")
    out.append("  </ModelVariables>")

    def unknown(tag: str, v: Variable, with_deps: bool = True) -> str:
        s = f'    <{tag} valueReference="{v.vr}"'
        deps = _output_dependencies(v)
        if with_deps and deps is not None:
            s += f' dependencies="{" ".join(str(vr[d]) for d in deps)}"'
        return s + "/>"

    out.append("  <ModelStructure>")
    out += [unknown("Output", v) for v in plant.outputs]
    out += [unknown("ContinuousStateDerivative", v) for v in plant.derivatives]
    initial = sorted([v for v in plant.outputs if v.kind == "output"] + plant.derivatives
                     + [v for v in plant.states if v.initial == "calculated"], key=lambda v: v.vr)
    out += [unknown("InitialUnknown", v, False) for v in initial]
    out += [unknown("EventIndicator", v, False) for v in plant.event_indicators]
    out += ["  </ModelStructure>", "</fmiModelDescription>", ""]
    return "\n".join(out)


def build_description_fmi3(plant: Plant, source_files: list[str]) -> str:
    """``sources/buildDescription.xml`` of an FMI 3.0 source FMU."""
    files = "\n".join(f'      <SourceFile name="{f}"/>' for f in source_files)
    return ('<?xml version="1.0" encoding="UTF-8"?>\n'
            '<fmiBuildDescription fmiVersion="3.0">\n'
            f'  <BuildConfiguration modelIdentifier="{plant.name}">\n'
            '    <SourceFileSet language="C99">\n'
            f"{files}\n"
            "    </SourceFileSet>\n"
            "  </BuildConfiguration>\n"
            "</fmiBuildDescription>\n")
