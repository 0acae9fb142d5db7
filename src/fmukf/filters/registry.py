"""Filters by name: ``make_filter("ukf-sr", model, x0, P0, Q, R, alpha=0.5)``."""

from __future__ import annotations

import warnings

from fmukf.filters.base import Filter
from fmukf.filters.threads import check_threads, use_threads
from fmukf.filters.ekf import EKF, SquareRootEKF
from fmukf.filters.ukf import UKF, SquareRootUKF

FILTERS: dict[str, type[Filter]] = {
    "ekf": EKF,
    "ekf-sr": SquareRootEKF,
    "ukf": UKF,
    "ukf-sr": SquareRootUKF,
}
"""Registered filter classes by method name."""


def make_filter(name: str | type[Filter], model, x0, P0, Q, R, *, threads: int = 1,
                **options) -> Filter:
    """Build the filter ``name`` (a key of :data:`FILTERS`, or a :class:`Filter` subclass).

    Options another registered method accepts but this one does not are dropped
    with a warning (so one spec can switch methods); options no method knows raise
    ``TypeError``. ``threads``: the FMU instances (one thread each) the compiled core
    propagates each batch on (:func:`fmukf.filters.threads.use_threads`; default 1).
    """
    if isinstance(name, str):
        key = name.strip().lower()
        if key not in FILTERS:
            raise ValueError(f"unknown filter {name!r}; valid names are {', '.join(FILTERS)}")
        cls = FILTERS[key]
    elif isinstance(name, type) and issubclass(name, Filter):
        cls = name
    else:
        raise TypeError(f"filter must be a name ({', '.join(FILTERS)}) or a Filter subclass, "
                        f"got {name!r}")
    accepted = set(cls.options) | set(cls.common_options)
    known = accepted.union(*(set(c.options) for c in FILTERS.values()))
    unknown = sorted(set(options) - known)
    if unknown:
        raise TypeError(f"unknown filter option(s) {unknown}; {cls.name or cls.__name__} accepts "
                        f"{sorted(accepted)}")
    ignored = sorted(set(options) - accepted)
    if ignored:
        warnings.warn(f"filter {cls.name or cls.__name__!r} ignores option(s) {ignored}",
                      stacklevel=2)
    kept = {k: v for k, v in options.items() if k in accepted}
    n = check_threads(threads)
    filt = cls(model, x0, P0, Q, R, **kept)
    use_threads(filt, n)
    return filt
