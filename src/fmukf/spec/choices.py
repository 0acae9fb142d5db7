"""What a spec may choose: algorithms, FMU modes, integrators, filter options and their kinds,
and the limits on integrating a filter's sigma points."""

from __future__ import annotations

from fmukf.filters import FILTERS
from fmukf.integrators import INTEGRATORS

ALGORITHMS: tuple[str, ...] = ("ekf", "ekf-sr", "ukf", "ukf-sr")
FMU_MODES: tuple[str, ...] = ("auto", "me", "cs", "cs-set-states")
MIN_ADAPTIVE_ALPHA = 0.1
"""Smallest ``alpha`` that :class:`fmukf.estimator.Estimator` accepts without a warning
for an unscented filter on an adaptive integrator."""
MAX_STEPS = 1e5
"""Most fixed integrator steps per filter period a spec may ask for."""
ADAPTIVE_INTEGRATORS: tuple[str, ...] = ("cvode",)
"""Integrators whose step sequence depends on the state (noise in each sigma point)."""


def integrator_names() -> tuple[str, ...]:
    """Valid integrator method names: the registry of :mod:`fmukf.integrators` plus ``fmu``."""
    return tuple(INTEGRATORS) + ("fmu",)


_NOT_SPEC_OPTIONS = ("bounds", "t0", "points")
"""Filter arguments the spec sets itself (bounds from min / max) or that are not plain data."""


def option_kinds() -> dict[str, str]:
    """Option name -> "a number" / "true or false" / "a string", from the filters' defaults."""
    import inspect

    from fmukf.filters.base import Filter

    kinds = {"gate": "a probability in (0, 1) or false"}
    for cls in (Filter, *FILTERS.values()):
        for name, p in inspect.signature(cls.__init__).parameters.items():
            d = p.default
            if name in kinds or d is inspect.Parameter.empty or d is None:
                continue
            kinds[name] = ("true or false" if isinstance(d, bool) else
                           "a number" if isinstance(d, (int, float)) else
                           "a string" if isinstance(d, str) else None)
    return {k: v for k, v in kinds.items() if v is not None}


def is_kind(value, kind: str) -> bool:
    if kind == "true or false":
        return isinstance(value, bool)
    if kind == "a number":
        return isinstance(value, (int, float)) and not isinstance(value, bool)
    if kind == "a string":
        return isinstance(value, str)
    return value is False or (isinstance(value, (int, float)) and not isinstance(value, bool))


def filter_option_names() -> tuple[str, ...]:
    """Options a spec's ``[filter.options]`` may set: those of :mod:`fmukf.filters`' methods."""
    names: list[str] = []
    for cls in FILTERS.values():
        for name in tuple(cls.options) + tuple(cls.common_options):
            if name not in names and name not in _NOT_SPEC_OPTIONS:
                names.append(name)
    return tuple(names)

