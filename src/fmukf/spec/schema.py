"""The tables and keys of a spec file, and the values the reader assumes for absent keys."""

from __future__ import annotations

from typing import Any

from fmukf.spec.matrices import MATRICES
from fmukf.toml_document import same_value

TOP_KEYS = ("fmu", "filter", "integrator", "data", "states", "outputs", "inputs", "parameters",
            "matrices")
"""The top-level tables."""
KEYS = {
    ("fmu",): ("path", "mode", "isolate", "call_timeout"),
    ("filter",): ("algorithm", "sample_time", "sample_factor", "threads", "options"),
    ("integrator",): ("method", "step", "rtol", "atol", "max_events"),
    ("data",): ("time",),
    ("states", "*"): ("init", "Q", "P0", "min", "max"),
    ("outputs", "*"): ("R", "column", "gate", "R_column"),
    ("matrices",): tuple(MATRICES),
    ("inputs", "*"): ("column", "value"),
    ("parameters", "*"): ("init", "P0", "Q", "min", "max"),
}
"""The keys each table may hold (``*``: any variable's table)."""
DEFAULTS = {
    ("fmu", "mode"): "auto",
    ("filter", "sample_factor"): 1,
    ("filter", "threads"): 1,
    ("filter", "options"): {},
    ("data",): {"time": "time"},
    ("data", "time"): "time",
    ("inputs",): {},
    ("parameters",): {},
    ("matrices",): {},
}
"""Values assumed for absent keys and tables (besides an output's or input's column,
which defaults to the variable's own name)."""
SUPER_TABLES = (("states",), ("outputs",), ("inputs",), ("matrices",))
"""Tables holding only one sub-table per variable."""


def is_default(path: tuple[str, ...], value: Any) -> bool:
    """True for a value the loader would assume for a key that is absent."""
    generic = path if len(path) < 2 or path[0] not in ("states", "outputs", "inputs") \
        else (path[0], "*") + path[2:]
    if generic in DEFAULTS:
        return same_value(DEFAULTS[generic], value)
    if len(path) == 3 and path[0] in ("outputs", "inputs") and path[2] == "column":
        return value == path[1]
    return False
