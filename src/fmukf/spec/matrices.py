"""Full matrices: ``[matrices.Q]`` / ``[matrices.P0]`` (one row per state) and
``[matrices.R]`` (one row per output), read from their tables and checked against the
per-variable variances on their diagonal."""

from __future__ import annotations

from collections.abc import Mapping
from typing import TYPE_CHECKING

from fmukf.errors import SpecError
from fmukf.spec.values import quote_names, short
from fmukf.toml_document import KeyLocator

if TYPE_CHECKING:
    from fmukf.spec.filter_spec import FilterSpec

MATRICES = {"Q": ("states", "state"), "P0": ("states", "state"), "R": ("outputs", "output")}
"""The full matrices a spec may give, and the table whose names index their rows."""


def matrix_rows(mats: Mapping, key: str, table: Mapping, loc: KeyLocator
                ) -> tuple[tuple[float, ...], ...]:
    """``[matrices.KEY]``: one row per name of ``table``, each a list of numbers."""
    p = ("matrices", key)
    rows = mats[key]
    what = MATRICES[key][1]
    names = list(table)
    if not isinstance(rows, Mapping):
        raise SpecError(loc.at(p, f"must be a table with one row per {what} "
                                  f"(\"name\" = [..]), got {short(rows)}"))
    unknown = [r for r in rows if r not in names]
    missing = [n for n in names if n not in rows]
    if unknown or missing:
        raise SpecError(loc.at(p, f"needs one row per {what} listed in [{MATRICES[key][0]}] "
                                  f"({quote_names(names)}); unknown {quote_names(unknown)}, "
                                  f"missing {quote_names(missing)}"))
    out = []
    for name in names:
        row = rows[name]
        if not isinstance(row, list) or len(row) != len(names) or any(
                isinstance(v, bool) or not isinstance(v, (int, float)) for v in row):
            raise SpecError(loc.at(p + (name,), f"must be a list of {len(names)} numbers "
                                                f"(columns in the order {quote_names(names)}), got "
                                                f"{short(row)}"))
        out.append(tuple(float(v) for v in row))
    return tuple(out)


def check_matrices(spec: FilterSpec, loc: KeyLocator) -> None:
    """Shapes, symmetry and definiteness of ``spec.matrices``, naming the offending variables."""
    from fmukf.filters.noise import as_covariance

    for key, rows in spec.matrices.items():
        if key not in MATRICES:
            raise SpecError(loc.at(("matrices", key), f"unknown matrix; valid: "
                                                      f"{', '.join(MATRICES)}"))
        group, what = MATRICES[key]
        items = spec.states if group == "states" else spec.outputs
        names = [i.name for i in items]
        try:
            M = as_covariance(rows, names, f"[matrices.{key}]", what=what,
                              positive=key != "Q")
        except ValueError as exc:
            raise SpecError(loc.at(("matrices", key), str(exc))) from None
        field_name = "R" if key == "R" else key
        for i, item in enumerate(items):
            if getattr(item, field_name) != M[i, i]:
                raise SpecError(loc.at((group, item.name, field_name),
                                       f"{getattr(item, field_name)!r} differs from the "
                                       f"diagonal of [matrices.{key}] ({M[i, i]!r})"))
