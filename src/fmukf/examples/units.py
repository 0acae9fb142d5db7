"""Units of a plant's variables: SI base-unit exponents of unit strings such as ``"N.m/s2"``."""

from __future__ import annotations

import re

from fmukf.errors import BuildError

__all__ = ["per_second", "unit_exponents"]

#: SI base-unit exponents of the unit symbols a plant may combine.
_UNIT_SYMBOLS: dict[str, dict[str, int]] = {
    "m": {"m": 1}, "s": {"s": 1}, "kg": {"kg": 1}, "rad": {"rad": 1}, "K": {"K": 1},
    "N": {"kg": 1, "m": 1, "s": -2}, "J": {"kg": 1, "m": 2, "s": -2},
    "W": {"kg": 1, "m": 2, "s": -3},
}


def unit_exponents(unit: str, where: str = "unit") -> dict[str, int]:
    """SI base-unit exponents of a unit string such as ``"N.m.s/rad"`` or ``"m/s2"``."""
    if unit == "1":
        return {}
    num, _, den = unit.partition("/")
    exps: dict[str, int] = {}
    for sign, part in ((1, num), (-1, den)):
        if not part:
            continue
        for token in part.split("."):
            if token == "1":
                continue
            m = re.fullmatch(r"([A-Za-z]+)(-?\d+)?", token)
            if not m or m.group(1) not in _UNIT_SYMBOLS:
                raise BuildError(f"{where}: unit {unit!r} has the unknown factor {token!r}; "
                                 f"use {sorted(_UNIT_SYMBOLS)} with integer powers, e.g. 'm/s2'")
            power = sign * int(m.group(2) or 1)
            for base, e in _UNIT_SYMBOLS[m.group(1)].items():
                exps[base] = exps.get(base, 0) + power * e
    return {k: v for k, v in exps.items() if v}


def per_second(unit: str | None) -> str:
    """Unit of a time derivative: ``m`` -> ``m/s``, ``m/s`` -> ``m/s2``, ``m/s2`` -> ``m/s3``."""
    if unit is None or unit == "1":
        return "1/s"
    if "/" not in unit:
        return unit + "/s"
    num, den = unit.split("/", 1)
    m = re.fullmatch(r"s(\d*)", den)
    if m:
        return f"{num}/s{int(m.group(1) or 1) + 1}"
    return f"{num}/{den}.s"
