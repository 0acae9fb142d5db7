"""Validation of a spec's values that needs no FMU: every error names the offending key
(with its file, line and column where the spec came from a file)."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

from fmukf.errors import SpecError
from fmukf.spec.choices import (
    ALGORITHMS,
    FMU_MODES,
    MAX_STEPS,
    filter_option_names,
    integrator_names,
    is_kind,
    option_kinds,
)
from fmukf.spec.matrices import check_matrices
from fmukf.spec.parameters import validate_estimated
from fmukf.spec.values import check_positive, short
from fmukf.toml_document import KeyLocator

if TYPE_CHECKING:
    from fmukf.spec.filter_spec import FilterSpec


def validate(spec: FilterSpec, loc: KeyLocator) -> None:
    """Check values that do not need the FMU; raise :class:`SpecError` naming the key."""
    if not isinstance(spec.fmu, str) or not spec.fmu:
        raise SpecError(loc.at(("fmu", "path"), "must name the plant FMU file"))
    if spec.mode not in FMU_MODES:
        raise SpecError(loc.at(("fmu", "mode"), f"unknown FMU mode {spec.mode!r}; valid modes: "
                                                f"{', '.join(FMU_MODES)}"))
    if not isinstance(spec.isolate, bool):
        raise SpecError(loc.at(("fmu", "isolate"), f"must be true or false, got "
                                                   f"{spec.isolate!r}"))
    check_positive(spec.call_timeout, ("fmu", "call_timeout"), loc,
                   "a number of seconds >= 0 (0: no limit)", allow_zero=True)
    if spec.algorithm not in ALGORITHMS:
        raise SpecError(loc.at(("filter", "algorithm"),
                               f"unknown algorithm {spec.algorithm!r}; valid algorithms: "
                               f"{', '.join(ALGORITHMS)}"))
    valid_options = filter_option_names()
    for key, value in spec.options.items():
        if key not in valid_options:
            raise SpecError(loc.at(("filter", "options", key),
                                   f"unknown filter option; valid options: "
                                   f"{', '.join(valid_options)}"))
        if not isinstance(value, (bool, int, float, str)):
            raise SpecError(loc.at(("filter", "options", key),
                                   f"must be a number, boolean or string, got {short(value)}"))
        expected = option_kinds().get(key)
        if expected is not None and not is_kind(value, expected):
            raise SpecError(loc.at(("filter", "options", key),
                                   f"must be {expected}, got {short(value)}"))
    check_positive(spec.sample_time, ("filter", "sample_time"), loc,
                   "a positive finite number of seconds")
    if isinstance(spec.sample_factor, bool) or not isinstance(spec.sample_factor, int) \
            or spec.sample_factor < 1:
        raise SpecError(loc.at(("filter", "sample_factor"),
                               f"must be a whole number >= 1, got {spec.sample_factor!r}"))
    if isinstance(spec.threads, bool) or not isinstance(spec.threads, int) or spec.threads < 1:
        raise SpecError(loc.at(("filter", "threads"),
                               f"must be a whole number >= 1 (FMU instances, one thread "
                               f"each), got {spec.threads!r}"))
    integ = spec.integrator
    valid = integrator_names()
    if integ.method not in valid:
        raise SpecError(loc.at(("integrator", "method"),
                               f"unknown integrator {integ.method!r}; valid integrators: "
                               f"{', '.join(valid)}"))
    if spec.mode in ("cs", "cs-set-states") and integ.method != "fmu":
        raise SpecError(loc.at(("integrator", "method"),
                               f"mode {spec.mode!r} steps the FMU with its own solver; set "
                               f"method = \"fmu\" (or mode = \"me\" to integrate with "
                               f"{integ.method!r})"))
    if spec.mode == "me" and integ.method == "fmu":
        raise SpecError(loc.at(("integrator", "method"),
                               "method \"fmu\" (the Co-Simulation FMU's own solver) needs mode "
                               "\"auto\", \"cs\" or \"cs-set-states\", not \"me\""))
    check_positive(integ.step, ("integrator", "step"), loc, "a positive finite number of seconds")
    period = spec.filter_period
    if integ.step is not None and period is not None and period / integ.step > MAX_STEPS:
        raise SpecError(loc.at(("integrator", "step"),
                               f"step = {integ.step:g} s makes {period / integ.step:.3g} "
                               f"integrator steps per filter period ({period:g} s = "
                               f"sample_factor x sample_time), more than {MAX_STEPS:g}: a run "
                               f"would take hours; use a step near sample_time / 10 "
                               f"({period / 10:g} s)"))
    if integ.max_events is not None:
        if isinstance(integ.max_events, bool) or not isinstance(integ.max_events, int) \
                or integ.max_events < 1:
            raise SpecError(loc.at(("integrator", "max_events"),
                                   f"must be a whole number >= 1 (events in one step of one "
                                   f"member), got {integ.max_events!r}"))
        if integ.method == "fmu":
            raise SpecError(loc.at(("integrator", "max_events"),
                                   "applies to a Model Exchange plant integrated by fmukf; "
                                   "method \"fmu\" (the Co-Simulation FMU's own solver) "
                                   "handles its events itself: leave max_events out"))
    check_positive(integ.rtol, ("integrator", "rtol"), loc)
    check_positive(integ.atol, ("integrator", "atol"), loc)
    if not isinstance(spec.time_column, str) or not spec.time_column:
        raise SpecError(loc.at(("data", "time"), "must name the time column"))

    if not spec.states:
        raise SpecError(loc.at(("states",), "the spec lists no states"))
    if not spec.outputs:
        raise SpecError(loc.at(("outputs",), "the spec lists no outputs"))
    for group, items in (("states", spec.states), ("outputs", spec.outputs),
                         ("inputs", spec.inputs)):
        seen = set()
        for item in items:
            if item.name in seen:
                raise SpecError(loc.at((group, item.name), "listed twice"))
            seen.add(item.name)
    check_matrices(spec, loc)
    for s in spec.states:
        p = ("states", s.name)
        if not math.isfinite(s.init):
            raise SpecError(loc.at(p + ("init",), f"must be a finite number, got {s.init!r}"))
        check_positive(s.Q, p + ("Q",), loc, "a finite variance >= 0", allow_zero=True)
        check_positive(s.P0, p + ("P0",), loc, "a positive finite variance")
        for bound in ("min", "max"):
            b = getattr(s, bound)
            if b is not None and math.isnan(b):
                raise SpecError(loc.at(p + (bound,), "must be a number, got nan"))
        if s.min is not None and s.max is not None and not s.min < s.max:
            raise SpecError(loc.at(p + ("max",), f"max = {s.max!r} must exceed min = {s.min!r}"))
        if (s.min is not None and s.init < s.min) or (s.max is not None and s.init > s.max):
            raise SpecError(loc.at(p + ("init",), f"init = {s.init!r} lies outside "
                                                  f"[min, max] = [{s.min}, {s.max}]"))
    for o in spec.outputs:
        if o.R == 0:
            raise SpecError(loc.at(("outputs", o.name, "R"),
                                   "must be a positive finite variance, got 0 (R = 0 makes the "
                                   "innovation covariance singular once the filter is sure of "
                                   "the output; give a tiny positive variance instead)"))
        check_positive(o.R, ("outputs", o.name, "R"), loc, "a positive finite variance")
        if o.gate is not None and o.gate is not False and not (
                isinstance(o.gate, (int, float)) and 0 < o.gate < 1):
            raise SpecError(loc.at(("outputs", o.name, "gate"),
                                   f"must be a probability in (0, 1) (the chance of skipping a "
                                   f"correct measurement, e.g. 1e-9) or false, got {o.gate!r}"))
        if o.R_column is not None and not o.R_column:
            raise SpecError(loc.at(("outputs", o.name, "R_column"), "must name a data column"))
    for i in spec.inputs:
        if i.column is None and i.value is None:
            raise SpecError(loc.at(("inputs", i.name), "needs a column or a value"))
        if i.column is not None and i.value is not None:
            raise SpecError(loc.at(("inputs", i.name, "value"),
                                   "give either column or value, not both"))
        if i.value is not None and not math.isfinite(i.value):
            raise SpecError(loc.at(("inputs", i.name, "value"),
                                   f"must be a finite number, got {i.value!r}"))
    for name, value in spec.parameters.items():
        if not math.isfinite(value):
            raise SpecError(loc.at(("parameters", name), f"must be a finite number, got {value!r}"))
    validate_estimated(spec, loc)
