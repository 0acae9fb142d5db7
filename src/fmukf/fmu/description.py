"""What an FMU declares: variables, continuous states, capabilities (FMI 2.0 and 3.0).

The modelDescription.xml is read with FMPy (:func:`fmpy.read_model_description`).
Real FMUs often fail strict schema validation (OpenModelica exports, hand-edited
files); such a file is read anyway, after one :class:`FmuValidationWarning` per file
that counts the problems and lists the first :data:`MAX_LISTED_PROBLEMS`. Capability flags are read from the XML directly because FMI 3 spells
``providesDirectionalDerivatives`` (plural) and ``canGetAndSetFMUState`` differently
from FMI 2's ``providesDirectionalDerivative`` and ``canGetAndSetFMUstate``, and
inverts one: FMI 2's ``completedIntegratorStepNotNeeded`` (default false, so the
call is needed unless declared otherwise) is FMI 3's ``needsCompletedIntegratorStep``
(default false).
"""

from __future__ import annotations

import warnings
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import Any, Mapping
from xml.etree import ElementTree

from fmukf.errors import FMUError
from fmukf.fmu.limits import (
    ZIP_ERRORS, check_description_size, check_fmu_path, corrupt, open_checked,
)

REAL_TYPES = ("Real", "Float64", "Float32")


class FmuValidationWarning(UserWarning):
    """The modelDescription.xml failed strict validation and was read leniently."""


@dataclass(frozen=True)
class Variable:
    """One model variable as declared (attributes inherited from its declared type)."""

    name: str
    value_reference: int
    causality: str
    variability: str
    type_name: str
    start: Any
    nominal: float | None
    min: float | None
    max: float | None
    unit: str | None
    description: str | None
    initial: str | None

    @property
    def is_real(self) -> bool:
        return self.type_name in REAL_TYPES


@dataclass(frozen=True)
class Capabilities:
    """What one interface (Model Exchange or Co-Simulation) of the FMU can do.

    ``needs_completed_integrator_step``: the importer must call
    ``fmi2CompletedIntegratorStep`` / ``fmi3CompletedIntegratorStep`` after every
    accepted integrator step (Model Exchange only; always false for Co-Simulation).
    """

    model_exchange: bool
    co_simulation: bool
    provides_directional_derivatives: bool
    can_get_and_set_fmu_state: bool
    can_serialize_fmu_state: bool
    needs_execution_tool: bool
    can_be_instantiated_only_once_per_process: bool
    can_handle_variable_communication_step_size: bool
    needs_completed_integrator_step: bool = False


@dataclass(frozen=True)
class DefaultExperiment:
    start: float | None
    stop: float | None
    step: float | None
    tolerance: float | None


@dataclass(frozen=True)
class FmuDescription:
    """The declared interface of one FMU.

    ``states`` are the continuous states in the order of ``ModelStructure``'s
    derivatives (the order of ``fmi2GetContinuousStates``), ``derivatives`` the
    matching derivative variables. ``capabilities`` merges both interfaces (a flag
    is true if it holds for either); ``me_capabilities`` / ``cs_capabilities`` keep
    them apart (``None`` where the interface is absent).
    """

    path: Path
    fmi_version: str
    model_name: str
    instantiation_token: str
    states: tuple[Variable, ...]
    derivatives: tuple[Variable, ...]
    inputs: tuple[Variable, ...]
    outputs: tuple[Variable, ...]
    parameters: tuple[Variable, ...]
    n_event_indicators: int
    capabilities: Capabilities
    default_experiment: DefaultExperiment | None
    variables: Mapping[str, Variable]
    me_capabilities: Capabilities | None = None
    cs_capabilities: Capabilities | None = None
    me_model_identifier: str | None = None
    cs_model_identifier: str | None = None
    fmpy_description: Any = field(default=None, repr=False, compare=False)

    @property
    def state_names(self) -> tuple[str, ...]:
        return tuple(v.name for v in self.states)

    @property
    def input_names(self) -> tuple[str, ...]:
        return tuple(v.name for v in self.inputs)

    @property
    def output_names(self) -> tuple[str, ...]:
        return tuple(v.name for v in self.outputs)

    @property
    def parameter_names(self) -> tuple[str, ...]:
        return tuple(v.name for v in self.parameters)


def _float_or_none(value) -> float | None:
    if value is None or value == "":
        return None
    try:
        return float(value)
    except (TypeError, ValueError):
        return None


def _parse_start(value, type_name: str):
    if value is None:
        return None
    if type_name in REAL_TYPES:
        return _float_or_none(str(value).split()[0]) if isinstance(value, str) else float(value)
    if type_name.startswith(("Int", "UInt")) or type_name in ("Integer", "Enumeration"):
        try:
            return int(str(value).split()[0])
        except ValueError:
            return value
    if type_name == "Boolean":
        return str(value).strip() in ("true", "1")
    return value


def _variable(sv) -> Variable:
    declared = sv.declaredType

    def attr(name):
        value = getattr(sv, name, None)
        if value is None and declared is not None:
            value = getattr(declared, name, None)
        return value

    return Variable(
        name=sv.name,
        value_reference=int(sv.valueReference),
        causality=sv.causality,
        variability=sv.variability,
        type_name=sv.type,
        start=_parse_start(sv.start, sv.type),
        nominal=_float_or_none(attr("nominal")),
        min=_float_or_none(attr("min")),
        max=_float_or_none(attr("max")),
        unit=attr("unit"),
        description=sv.description,
        initial=sv.initial,
    )


def _xml_root(path: Path) -> ElementTree.Element:
    if path.is_dir():
        xml = path / "modelDescription.xml"
        check_description_size(path, xml.stat().st_size)
        return ElementTree.parse(xml).getroot()
    with open_checked(path) as zf:
        try:
            with zf.open("modelDescription.xml") as f:
                return ElementTree.parse(f).getroot()
        except ZIP_ERRORS as exc:
            raise corrupt(path, exc) from exc


def _flag(element: ElementTree.Element | None, *names: str) -> bool:
    if element is None:
        return False
    return any(element.get(n) in ("true", "1") for n in names)


def _needs_completed_step(el: ElementTree.Element, tag: str, fmi_version: str,
                          path: Path) -> bool:
    """Whether a Model Exchange FMU needs ``CompletedIntegratorStep`` after every step.

    FMI 2.0: unless ``completedIntegratorStepNotNeeded`` is true (default false);
    FMI 3.0: if ``needsCompletedIntegratorStep`` is true (default false). A value
    that is neither true/1 nor false/0 is read as its default, after a warning.
    """
    if tag != "ModelExchange":
        return False
    name = "completedIntegratorStepNotNeeded" if fmi_version == "2.0" else \
        "needsCompletedIntegratorStep"
    value = el.get(name)
    if value is not None and value.strip() not in ("true", "1", "false", "0"):
        warnings.warn(f"{path}: ModelExchange attribute {name}={value!r} is not a boolean "
                      f"(true, false, 1, 0); reading it as false", FmuValidationWarning,
                      stacklevel=4)
    flag = value is not None and value.strip() in ("true", "1")
    return not flag if fmi_version == "2.0" else flag


def _interface_capabilities(root: ElementTree.Element, tag: str, fmi_version: str,
                            path: Path) -> Capabilities | None:
    el = root.find(tag)
    if el is None:
        return None
    return Capabilities(
        model_exchange=tag == "ModelExchange",
        co_simulation=tag == "CoSimulation",
        provides_directional_derivatives=_flag(
            el, "providesDirectionalDerivative", "providesDirectionalDerivatives"),
        can_get_and_set_fmu_state=_flag(el, "canGetAndSetFMUstate", "canGetAndSetFMUState"),
        can_serialize_fmu_state=_flag(el, "canSerializeFMUstate", "canSerializeFMUState"),
        needs_execution_tool=_flag(el, "needsExecutionTool"),
        can_be_instantiated_only_once_per_process=_flag(el, "canBeInstantiatedOnlyOncePerProcess"),
        can_handle_variable_communication_step_size=_flag(
            el, "canHandleVariableCommunicationStepSize"),
        needs_completed_integrator_step=_needs_completed_step(el, tag, fmi_version, path),
    )


def _merge(me: Capabilities | None, cs: Capabilities | None) -> Capabilities:
    parts = [c for c in (me, cs) if c is not None]
    names = Capabilities.__dataclass_fields__
    return Capabilities(**{n: any(getattr(c, n) for c in parts) for n in names})


#: How many validation problems a :class:`FmuValidationWarning` lists (``None``: all;
#: ``fmukf --verbose`` sets that).
MAX_LISTED_PROBLEMS: int | None = 5

_WARNED: set[tuple] = set()


def _warn_invalid(path: Path, problems: list[str], what: str) -> None:
    """One bounded :class:`FmuValidationWarning` per FMU file and content (not per read)."""
    try:
        st = path.stat()
        key = (str(path.resolve()), st.st_mtime_ns, st.st_size, what)
    except OSError:
        key = (str(path), what)
    if key in _WARNED:
        return
    _WARNED.add(key)
    shown = problems if MAX_LISTED_PROBLEMS is None else problems[:MAX_LISTED_PROBLEMS]
    text = "; ".join(" ".join(p.split()) for p in shown)
    rest = len(problems) - len(shown)
    if rest:
        text += (f"; and {rest} more (fmukf --verbose, or "
                 f"fmpy.read_model_description(path, validate=True), lists all)")
    count = f"{len(problems)} problem{'s' if len(problems) != 1 else ''}"
    warnings.warn(f"{path}: {what} ({count}: {text}); reading it without validation",
                  FmuValidationWarning, stacklevel=4)


def _read_fmpy_description(path: Path):
    from fmpy import read_model_description
    from fmpy.model_description import ValidationError

    try:
        return read_model_description(str(path), validate=True)
    except ValidationError as exc:
        problems = list(getattr(exc, "problems", None) or [str(exc)])
        what = "modelDescription.xml failed validation"
    except Exception as exc:  # schema or parser trouble of FMPy's own: read leniently
        problems = str(exc).splitlines() or [type(exc).__name__]
        what = "strict reading of modelDescription.xml failed"
    try:
        md = read_model_description(str(path), validate=False)
    except Exception as exc:  # one error, without a warning that it would be read anyway
        raise FMUError(f"{path}: cannot read modelDescription.xml: {exc}") from exc
    _warn_invalid(path, problems, what)
    return md


def read_description(path: str | Path) -> FmuDescription:
    """Read what the FMU (``.fmu`` file or extracted folder) at ``path`` declares."""
    path = check_fmu_path(Path(path))
    if path.is_file() and not zipfile.is_zipfile(path):
        raise FMUError(f"{path} is not an FMU (not a ZIP archive)")
    try:
        root = _xml_root(path)
    except (KeyError, FileNotFoundError) as exc:
        raise FMUError(f"{path} has no modelDescription.xml") from exc
    except ElementTree.ParseError as exc:
        raise FMUError(f"{path}: modelDescription.xml is not well-formed XML: {exc}") from exc

    version = root.get("fmiVersion", "")
    if version == "2.0":
        fmi_version = "2.0"
    elif version.startswith("3."):
        fmi_version = "3.0"
    else:
        raise FMUError(f"{path}: FMI version {version!r} is not supported (valid: 2.0, 3.0)")

    md = _read_fmpy_description(path)
    variables = {sv.name: _variable(sv) for sv in md.modelVariables}

    states, derivatives = [], []
    for unknown in md.derivatives:
        der = unknown.variable
        if der.shape not in ((), None):
            raise FMUError(f"{path}: state derivative {der.name} is an array (shape {der.shape}); "
                           f"only scalar continuous states are supported")
        state = der.derivative
        if state is None or isinstance(state, (str, int)):
            raise FMUError(f"{path}: derivative {der.name} does not name the state it belongs to")
        states.append(variables[state.name])
        derivatives.append(variables[der.name])

    me = _interface_capabilities(root, "ModelExchange", fmi_version, path)
    cs = _interface_capabilities(root, "CoSimulation", fmi_version, path)
    if me is None and cs is None:
        raise FMUError(f"{path} declares neither ModelExchange nor CoSimulation")

    de = md.defaultExperiment
    default_experiment = None if de is None else DefaultExperiment(
        start=_float_or_none(de.startTime), stop=_float_or_none(de.stopTime),
        step=_float_or_none(de.stepSize), tolerance=_float_or_none(de.tolerance))

    primary = [v for v in md.modelVariables if getattr(v, "alias", None) is None]
    return FmuDescription(
        path=path,
        fmi_version=fmi_version,
        model_name=md.modelName,
        instantiation_token=md.guid,
        states=tuple(states),
        derivatives=tuple(derivatives),
        inputs=tuple(variables[v.name] for v in primary if v.causality == "input"),
        outputs=tuple(variables[u.variable.name] for u in md.outputs),
        parameters=tuple(variables[v.name] for v in primary if v.causality == "parameter"),
        n_event_indicators=int(md.numberOfEventIndicators or 0),
        capabilities=_merge(me, cs),
        default_experiment=default_experiment,
        variables=MappingProxyType(variables),
        me_capabilities=me,
        cs_capabilities=cs,
        me_model_identifier=md.modelExchange.modelIdentifier if md.modelExchange else None,
        cs_model_identifier=md.coSimulation.modelIdentifier if md.coSimulation else None,
        fmpy_description=md,
    )
