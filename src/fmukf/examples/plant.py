"""One plant description (``plant.toml``): its keys, and reading and checking it.

A plant folder holds ``plant.toml`` and the C sources of its model (see
``fmi/model.h``). :func:`load_plant` reads the description into a :class:`Plant`;
from it :mod:`fmukf.examples.model_description` generates, for FMI 2.0 and 3.0
alike, ``modelDescription.xml`` (variables, units, ModelStructure, capability
flags, FMI 2 ``SourceFiles``) and FMI 3's ``sources/buildDescription.xml``, and
:mod:`fmukf.examples.plant_config` the C header ``plant_config.h`` holding value
references, start values and capability switches for the wrappers.

``plant.toml`` keys::

    name = "DoublePendulumCrane"          # model name and model identifier
    description = "..."
    sources = ["model.c"]                 # C files next to plant.toml
    resources = ["gain.txt"]              # optional: files next to plant.toml, shipped
                                          # in the FMU's resources/ folder
    cs_step = 1e-3                        # optional: default of parameter cs_step
    [capabilities]                        # all optional; defaults shown
    model_exchange = true
    co_simulation = true
    can_get_and_set_fmu_state = true
    can_serialize_fmu_state = true        # forced false without get/set state
    provides_directional_derivative = true
    partials_by_column = false            # model.c defines model_partials_column
    has_event_update = false              # model.c defines model_event_update
    needs_completed_integrator_step = false   # model.c defines model_completed_step;
                                          # the XML asks for CompletedIntegratorStep
    cs_ignores_state_writes = false       # test double: CS drops state writes
    has_fault_hook = false                # test double: model.c defines model_fault_hook,
                                          # called on entry of instantiate, get FMU
                                          # state and get derivatives
    directional_derivative_fails = false  # test double: declared, but every call is an Error
    fmu_state_fails = false               # test double: declared, but GetFMUstate is an Error
    completed_step_fails = false          # test double: CompletedIntegratorStep is an Error
    reads_resources = false               # model.c defines model_read_resources, called
                                          # at instantiate with the resource folder
    [experiment]                          # optional DefaultExperiment
    start_time = 0.0
    stop_time = 10.0
    step_size = 0.01
    [[variable]]
    name = "prismatic.s"
    kind = "state"        # state | input | output | parameter | discrete | local
    start = 0.0           # required for state, input, parameter, discrete
    unit = "m"            # optional; built from m, s, kg, rad, K, N, J, W
    nominal = 1.0         # optional; min, max likewise
    description = "..."
    output = false        # state only: the state is also an output
    reinit = false        # state only: events may re-initialize it
    initial = "exact"     # state only: "calculated" = set during initialization (the
                          # XML then has no start; C starts it from start, default 0)
    variability = "tunable"           # parameter only: "fixed" or "tunable"
    dependencies = [...]  # output / local: states and inputs it depends on
    derivative_dependencies = [...]   # state: what der(state) depends on
    derivative_unit = "m/s"           # state: default <unit>/s
    event_indicator = false           # local only: an event indicator

Every state ``x`` gets a derivative variable ``der(x)`` right after it; value
reference 0 is ``time``; plants with Co-Simulation get the parameter
``cs_step`` (internal RK4 step, default 1e-3 s).
"""

from __future__ import annotations

import hashlib
import re
import tomllib
import uuid
from dataclasses import dataclass, field
from pathlib import Path

from fmukf.errors import BuildError
from fmukf.examples.units import per_second, unit_exponents

__all__ = ["DEFAULT_CS_STEP", "KINDS", "Plant", "Variable", "c_identifier", "load_plant"]

KINDS = ("state", "input", "output", "parameter", "discrete", "local")

_VARIABLE_KEYS = {"name", "kind", "start", "unit", "nominal", "min", "max", "description",
                  "output", "reinit", "dependencies", "derivative_dependencies",
                  "derivative_unit", "event_indicator", "variability", "initial"}

_CAPABILITY_DEFAULTS = {
    "model_exchange": True,
    "co_simulation": True,
    "can_get_and_set_fmu_state": True,
    "can_serialize_fmu_state": True,
    "provides_directional_derivative": True,
    "partials_by_column": False,
    "has_event_update": False,
    "needs_completed_integrator_step": False,
    "cs_ignores_state_writes": False,
    "has_fault_hook": False,
    "directional_derivative_fails": False,
    "fmu_state_fails": False,
    "completed_step_fails": False,
    "reads_resources": False,
}

DEFAULT_CS_STEP = 1e-3


def c_identifier(name: str) -> str:
    """``'der(rev.w)'`` -> ``'der_rev_w'``: the name used in ``VR_<name>`` macros."""
    ident = name.replace("der(", "der_").replace(")", "")
    ident = re.sub(r"[^0-9A-Za-z_]", "_", ident)
    return ident


@dataclass(frozen=True)
class Variable:
    """One Real variable of the plant, with its value reference."""

    name: str
    vr: int
    kind: str                      # the KINDS, plus "independent" and "derivative"
    start: float | None = None
    unit: str | None = None
    nominal: float | None = None
    min: float | None = None
    max: float | None = None
    description: str = ""
    is_output: bool = False
    reinit: bool = False
    variability: str | None = None
    dependencies: tuple[str, ...] | None = None
    derivative_of: str | None = None
    event_indicator: bool = False
    initial: str | None = None


@dataclass
class Plant:
    """A parsed ``plant.toml``: variables with value references and capability flags."""

    folder: Path
    name: str
    description: str
    sources: tuple[str, ...]
    capabilities: dict[str, bool]
    experiment: dict[str, float]
    variables: list[Variable] = field(default_factory=list)
    resources: tuple[str, ...] = ()

    # ---- views ---------------------------------------------------------------
    def by_name(self, name: str) -> Variable:
        for v in self.variables:
            if v.name == name:
                return v
        raise KeyError(name)

    @property
    def states(self) -> list[Variable]:
        return [v for v in self.variables if v.kind == "state"]

    @property
    def derivatives(self) -> list[Variable]:
        return [self.by_name(f"der({s.name})") for s in self.states]

    @property
    def inputs(self) -> list[Variable]:
        return [v for v in self.variables if v.kind == "input"]

    @property
    def outputs(self) -> list[Variable]:
        return [v for v in self.variables if v.kind == "output" or v.is_output]

    @property
    def event_indicators(self) -> list[Variable]:
        return [v for v in self.variables if v.event_indicator]

    def digest(self) -> str:
        """Hash of the description and the plant's sources."""
        h = hashlib.sha256()
        h.update((self.folder / "plant.toml").read_bytes())
        for src in self.sources:
            h.update(src.encode())
            h.update((self.folder / src).read_bytes())
        for name in self.resources:
            h.update(b"resource:" + name.encode())
            h.update((self.folder / name).read_bytes())
        return h.hexdigest()

    def token(self, fmi_version: int) -> str:
        """GUID / instantiation token derived from the plant's content."""
        h = hashlib.sha256(f"{self.digest()}-fmi{fmi_version}".encode()).digest()
        return "{" + str(uuid.UUID(bytes=h[:16])) + "}"


def load_plant(folder: str | Path) -> Plant:
    """Read and check ``folder/plant.toml``; raise :class:`BuildError` naming the key at fault."""
    folder = Path(folder)
    path = folder / "plant.toml"
    if not path.is_file():
        raise BuildError(f"plant folder {folder} has no plant.toml (a plant folder holds plant.toml "
                         f"and the model's C sources)")
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as e:
        raise BuildError(f"{path}: not valid TOML: {e}") from e

    def need(key: str, typ: type, table=data, where: str = str(path)):
        if key not in table:
            raise BuildError(f"{where}: missing key {key!r}")
        if not isinstance(table[key], typ):
            raise BuildError(f"{where}: key {key!r} must be {typ.__name__}, got {table[key]!r}")
        return table[key]

    name = need("name", str)
    if not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*", name):
        raise BuildError(f"{path}: name {name!r} must be a C identifier (it is the model identifier)")
    sources = tuple(need("sources", list))
    for src in sources:
        if not (folder / src).is_file():
            raise BuildError(f"{path}: source file {src!r} listed in 'sources' does not exist in {folder}")
    resources = data.get("resources", [])
    if not isinstance(resources, list):
        raise BuildError(f"{path}: key 'resources' must be a list of file names, got {resources!r}")
    resources = tuple(resources)
    shipped: dict[str, str] = {}
    for res in resources:
        if not isinstance(res, str):
            raise BuildError(f"{path}: key 'resources' must be a list of file names, got "
                             f"{res!r} in it")
        if not (folder / res).is_file():
            raise BuildError(f"{path}: resource file {res!r} listed in 'resources' does not exist "
                             f"in {folder}")
        other = shipped.setdefault(Path(res).name, res)
        if other != res:   # both would be resources/<name>
            raise BuildError(f"{path}: resource files {other!r} and {res!r} listed in "
                             f"'resources' have the same name; the FMU's resources/ folder "
                             f"holds each file by its name")
    caps = dict(_CAPABILITY_DEFAULTS)
    for key, value in data.get("capabilities", {}).items():
        if key not in caps:
            raise BuildError(f"{path}: unknown capability {key!r}; valid: {sorted(caps)}")
        if not isinstance(value, bool):
            raise BuildError(f"{path}: capability {key!r} must be true or false, got {value!r}")
        caps[key] = value
    if not (caps["model_exchange"] or caps["co_simulation"]):
        raise BuildError(f"{path}: at least one of model_exchange and co_simulation must be true")
    if not caps["can_get_and_set_fmu_state"]:
        caps["can_serialize_fmu_state"] = False
    experiment = {k: float(v) for k, v in data.get("experiment", {}).items()}
    for k in experiment:
        if k not in ("start_time", "stop_time", "step_size", "tolerance"):
            raise BuildError(f"{path}: unknown [experiment] key {k!r}; valid: start_time, stop_time, "
                             f"step_size, tolerance")

    plant = Plant(folder, name, str(data.get("description", "")), sources, caps, experiment,
                  resources=resources)
    variables: list[Variable] = [Variable("time", 0, "independent", unit="s",
                                          description="Simulation time")]
    raw_vars = data.get("variable", [])
    if not isinstance(raw_vars, list):
        raise BuildError(f"{path}: 'variable' must be an array of tables ([[variable]])")
    for i, raw in enumerate(raw_vars):
        where = f"{path}: [[variable]] #{i + 1}"
        vname = need("name", str, raw, where)
        where = f"{path}: variable {vname!r}"
        unknown = set(raw) - _VARIABLE_KEYS
        if unknown:
            raise BuildError(f"{where}: unknown keys {sorted(unknown)}; valid: {sorted(_VARIABLE_KEYS)}")
        kind = need("kind", str, raw, where)
        if kind not in KINDS:
            raise BuildError(f"{where}: kind {kind!r} is not one of {KINDS}")
        start = raw.get("start")
        initial = raw.get("initial")
        if initial is not None and (kind != "state" or initial not in ("exact", "calculated")):
            raise BuildError(f"{where}: 'initial' applies only to states and is 'exact' or "
                             f"'calculated'")
        if initial == "calculated" and start is None:
            start = 0.0
        if kind in ("state", "input", "parameter", "discrete"):
            if not isinstance(start, (int, float)) or isinstance(start, bool):
                raise BuildError(f"{where}: a {kind} needs a numeric 'start'")
            start = float(start)
        elif start is not None:
            raise BuildError(f"{where}: a {kind} is calculated and must not have 'start'")
        unit = raw.get("unit")
        if unit is not None:
            unit_exponents(unit, where)
        for flag, allowed in (("output", "state"), ("reinit", "state"),
                              ("derivative_dependencies", "state"), ("derivative_unit", "state"),
                              ("event_indicator", "local")):
            if flag in raw and kind != allowed:
                raise BuildError(f"{where}: key {flag!r} applies only to kind = {allowed!r}")
        variability = raw.get("variability")
        if variability is not None and (kind != "parameter" or variability not in ("fixed", "tunable")):
            raise BuildError(f"{where}: 'variability' applies only to parameters and is 'fixed' or 'tunable'")
        for key in ("nominal", "min", "max"):
            val = raw.get(key)
            if val is not None and (isinstance(val, bool) or not isinstance(val, (int, float))):
                raise BuildError(f"{where}: {key!r} must be a number, got {val!r}")
        if raw.get("nominal") is not None and not raw["nominal"] > 0:
            raise BuildError(f"{where}: 'nominal' must be positive, got {raw['nominal']!r}")
        deps = raw.get("dependencies")
        common = dict(unit=unit, nominal=raw.get("nominal"), min=raw.get("min"), max=raw.get("max"),
                      description=str(raw.get("description", "")))
        variables.append(Variable(vname, len(variables), kind, start=start,
                                  is_output=bool(raw.get("output", False)),
                                  reinit=bool(raw.get("reinit", False)),
                                  variability=variability,
                                  dependencies=tuple(deps) if deps is not None else None,
                                  event_indicator=bool(raw.get("event_indicator", False)),
                                  initial=initial, **common))
        if kind == "state":
            dunit = raw.get("derivative_unit", per_second(unit))
            unit_exponents(dunit, where)
            dd = raw.get("derivative_dependencies")
            variables.append(Variable(f"der({vname})", len(variables), "derivative", unit=dunit,
                                      description=f"time derivative of {vname}",
                                      dependencies=tuple(dd) if dd is not None else None,
                                      derivative_of=vname))
    cs_step = data.get("cs_step", DEFAULT_CS_STEP)
    if not isinstance(cs_step, (int, float)) or isinstance(cs_step, bool) or not cs_step > 0:
        raise BuildError(f"{path}: cs_step must be a positive number, got {cs_step!r}")
    if caps["co_simulation"]:
        variables.append(Variable("cs_step", len(variables), "parameter", start=float(cs_step),
                                  unit="s", variability="tunable",
                                  description="internal fixed RK4 step of Co-Simulation doStep"))
    plant.variables = variables

    names = [v.name for v in variables]
    dup = {n for n in names if names.count(n) > 1}
    if dup:
        raise BuildError(f"{path}: variable names {sorted(dup)} are declared more than once")
    idents: dict[str, str] = {}
    for v in variables:
        other = idents.setdefault(c_identifier(v.name), v.name)
        if other != v.name:
            raise BuildError(f"{path}: variables {other!r} and {v.name!r} map to the same C macro "
                             f"VR_{c_identifier(v.name)}; rename one")
    knowns = {v.name for v in variables if v.kind in ("state", "input")}
    for v in variables:
        for dep in v.dependencies or ():
            if dep not in knowns:
                raise BuildError(f"{path}: variable {v.name!r} depends on {dep!r}, which is not a "
                                 f"state or input; valid: {sorted(knowns)}")
    if caps["has_event_update"] is False and any(v.reinit for v in variables):
        raise BuildError(f"{path}: a state has reinit = true but capabilities.has_event_update is false")
    return plant
