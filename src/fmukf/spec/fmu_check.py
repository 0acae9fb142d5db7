"""A spec against its FMU: every state, output, input and parameter it names must be one the
FMU declares, every state and input of the FMU must be in it, and the integrator must suit
the FMU's interfaces."""

from __future__ import annotations

from typing import TYPE_CHECKING

from fmukf.errors import FMUError, FmukfError, SpecError
from fmukf.fmu import FmuDescription, read_description
from fmukf.spec.choices import integrator_names
from fmukf.spec.parameters import check_estimated
from fmukf.spec.values import quote_names
from fmukf.toml_document import KeyLocator

if TYPE_CHECKING:
    from fmukf.spec.filter_spec import FilterSpec


def check_against_fmu(spec: FilterSpec, description: FmuDescription | None = None, *,
                      locator: KeyLocator | None = None) -> None:
    """Raise :class:`SpecError` unless every name of ``spec`` matches the FMU's declarations
    (``description``; read from the spec's FMU when None; nothing to check for a spec of a
    Python model, ``python:<name>``)."""
    loc = locator or KeyLocator(None, str(spec.source) if spec.source else None)
    if description is None and spec.python_model:
        return   # no FMU: the Estimator compares the names with the model it is given
    if description is None:
        try:
            fmu_path = spec.fmu_path
        except FmukfError as exc:
            raise SpecError(loc.at(("fmu", "path"), str(exc))) from exc
        if not fmu_path.exists():
            raise SpecError(loc.at(("fmu", "path"),
                                   f"the FMU {spec.fmu!r} (resolved to {spec.fmu_path}) "
                                   f"does not exist"))
        try:
            description = read_description(spec.fmu_path)
        except FMUError as exc:
            raise SpecError(loc.at(("fmu", "path"), str(exc))) from exc
    fmu = spec.fmu_path.name
    have, want = list(spec.state_names), list(description.state_names)
    removed = [n for n in have if n not in want]
    added = [n for n in want if n not in have]
    if removed:
        raise SpecError(loc.at(("states", removed[0]),
                               f"{quote_names(removed)} "
                               f"{'is not a state' if len(removed) == 1 else 'are not states'}"
                               f" of {fmu}; its states are: {quote_names(want)}. Fix the name or "
                               f"delete the table (or regenerate the spec with `fmukf init`)"))
    if added:
        raise SpecError(loc.at(("states",),
                               f"{fmu} has state(s) {quote_names(added)} that the spec lacks; a "
                               f"filter estimates every state: add [states.\"{added[0]}\"] "
                               f"with init, Q, P0 (or regenerate the spec with `fmukf init`)"))
    for o in spec.outputs:
        if o.name not in description.output_names:
            raise SpecError(loc.at(("outputs", o.name),
                                   f"{o.name!r} is not an output of {fmu}; valid outputs: "
                                   f"{quote_names(description.output_names)}"))
    for i in spec.inputs:
        if i.name not in description.input_names:
            raise SpecError(loc.at(("inputs", i.name),
                                   f"{i.name!r} is not an input of {fmu}; valid inputs: "
                                   f"{quote_names(description.input_names)}"))
    missing = [n for n in description.input_names if n not in spec.input_names]
    if missing:
        raise SpecError(loc.at(("inputs",),
                               f"the FMU {fmu} has input(s) {quote_names(missing)} that the spec "
                               f"does not feed; add [inputs.\"NAME\"] with column = ... or "
                               f"value = ..."))
    for name in spec.parameters:
        if name not in description.parameter_names:
            raise SpecError(loc.at(("parameters", name),
                                   f"{name!r} is not a parameter of {fmu}; valid "
                                   f"parameters: {quote_names(description.parameter_names)}"))
    check_estimated(spec, description, fmu, loc)
    if spec.integrator.method != "fmu" and spec.mode in ("auto", "me") \
            and description.me_capabilities is None:
        raise SpecError(loc.at(("integrator", "method"),
                               f"{fmu} offers no Model Exchange, so fmukf cannot integrate "
                               f"it with {spec.integrator.method!r}; use method = \"fmu\" "
                               f"(the Co-Simulation FMU's own solver)"))
    if spec.integrator.method == "fmu" and description.cs_capabilities is None:
        raise SpecError(loc.at(("integrator", "method"),
                               f"{fmu} offers no Co-Simulation, so it has no solver of its "
                               f"own; choose one of {', '.join(integrator_names()[:-1])}"))
