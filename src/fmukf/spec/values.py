"""Values in the spec's error messages: quoting a list of names or a value, and the check of
a positive number that names its key."""

from __future__ import annotations

import math
from collections.abc import Iterable

from fmukf.errors import SpecError
from fmukf.toml_document import KeyLocator


def quote_names(names: Iterable[str]) -> str:
    """``'a', 'b'``: the names quoted and comma-separated, ``(none)`` for none."""
    names = list(names)
    return ", ".join(repr(n) for n in names) if names else "(none)"


def short(value: object, limit: int = 60) -> str:
    """``repr(value)``, cut to ``limit`` characters."""
    text = repr(value)
    return text if len(text) <= limit else text[:limit - 4] + " ..."


def check_positive(value: float | None, path: tuple[str, ...], loc: KeyLocator,
                   what: str = "a positive finite number", allow_zero: bool = False) -> None:
    """Raise :class:`SpecError` at ``path`` unless ``value`` is None or positive and finite
    (``>= 0`` with ``allow_zero``)."""
    if value is None:
        return
    ok = math.isfinite(value) and (value >= 0 if allow_zero else value > 0)
    if not ok:
        raise SpecError(loc.at(path, f"must be {what}, got {value!r}"))
