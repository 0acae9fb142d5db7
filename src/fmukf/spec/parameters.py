"""Estimated parameters (``[parameters."p"]`` tables): their values and bounds, and their
agreement with the FMU's declarations."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

from fmukf.errors import SpecError
from fmukf.fmu import FmuDescription
from fmukf.spec.values import check_positive, quote_names
from fmukf.toml_document import KeyLocator

if TYPE_CHECKING:
    from fmukf.spec.filter_spec import FilterSpec


def validate_estimated(spec: FilterSpec, loc: KeyLocator) -> None:
    """The ``[parameters."p"]`` tables: numbers, bounds, no clash with states or overrides."""
    seen = set()
    for p in spec.estimated:
        path = ("parameters", p.name)
        if p.name in seen:
            raise SpecError(loc.at(path, "listed twice"))
        seen.add(p.name)
        if p.name in spec.parameters:
            raise SpecError(loc.at(path, "given as a fixed value and as estimated; keep one"))
        if p.name in spec.state_names:
            raise SpecError(loc.at(path, f"{p.name!r} is also a state; only parameters can "
                                         f"be estimated here"))
        if not math.isfinite(p.init):
            raise SpecError(loc.at(path + ("init",), f"must be a finite number, got {p.init!r}"))
        check_positive(p.P0, path + ("P0",), loc, "a positive finite variance (physical units)")
        check_positive(p.Q, path + ("Q",), loc, "a finite random-walk variance >= 0 per "
                                                "filter period (0: a constant)", allow_zero=True)
        for bound in ("min", "max"):
            b = getattr(p, bound)
            if b is not None and not math.isfinite(b):
                raise SpecError(loc.at(path + (bound,), f"must be a finite number, got {b!r}"))
        if p.min is not None and p.max is not None and not p.min < p.max:
            raise SpecError(loc.at(path + ("max",), f"max = {p.max!r} must exceed "
                                                    f"min = {p.min!r}"))
        if (p.min is not None and not p.init > p.min) or (p.max is not None
                                                           and not p.init < p.max):
            where = (f"inside (min, max) = ({p.min!r}, {p.max!r}): the estimate's logit "
                     if p.min is not None and p.max is not None else
                     f"above min = {p.min!r}: the estimate's log " if p.min is not None else
                     f"below max = {p.max!r}: the estimate's log ")
            raise SpecError(loc.at(path + ("init",), f"init = {p.init!r} must lie strictly "
                                                     f"{where}transform is infinite on the "
                                                     f"bound"))


def check_estimated(spec: FilterSpec, description: FmuDescription, fmu: str,
                    loc: KeyLocator) -> None:
    """Raise :class:`SpecError` unless every estimated parameter is a real fixed or tunable
    parameter of the FMU (named ``fmu`` in messages) with bounds inside its declared ones."""
    for p in spec.estimated:
        v = description.variables.get(p.name)
        estimable = [q.name for q in description.parameters
                     if q.is_real and q.variability in ("fixed", "tunable")]
        if v is None or p.name not in estimable:
            raise SpecError(loc.at(("parameters", p.name),
                                   f"{p.name!r} is not a real fixed or tunable parameter of "
                                   f"{fmu}, so it cannot be estimated; estimable: "
                                   f"{quote_names(estimable)}"))
        for bound in ("min", "max"):
            declared, given = getattr(v, bound), getattr(p, bound)
            if declared is not None and given is None:
                # unbounded, a sigma point or difference column could leave the range
                raise SpecError(loc.at(("parameters", p.name),
                                       f"{fmu} declares {bound} = {declared!r} for "
                                       f"{p.name!r}; give {bound} = {declared!r} (or a "
                                       f"bound inside the FMU's range) so that the "
                                       f"estimate never leaves it"))
            outside = declared is not None and given is not None and (
                given < declared if bound == "min" else given > declared)
            if outside:
                raise SpecError(loc.at(("parameters", p.name, bound),
                                       f"{given!r} lies outside the FMU's declared "
                                       f"{bound} = {declared!r} for {p.name!r}"))
