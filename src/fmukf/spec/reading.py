"""Reading a spec: TOML text to a :class:`~fmukf.spec.FilterSpec`, with errors that name the
file, line, column and key (the parsed document is kept for writing back)."""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING

import tomlkit
import tomlkit.exceptions

from fmukf.errors import SpecError
from fmukf.spec.matrices import MATRICES, matrix_rows
from fmukf.spec.parts import InputSpec, IntegratorSpec, OutputSpec, ParameterSpec, StateSpec
from fmukf.spec.schema import KEYS, TOP_KEYS
from fmukf.spec.validation import validate
from fmukf.spec.values import short
from fmukf.toml_document import KeyLocator, format_key, huge_integer, parse_error_message

if TYPE_CHECKING:
    from fmukf.spec.filter_spec import FilterSpec


def read_toml(cls: type[FilterSpec], text: str, *, base_dir: str | os.PathLike | None = None,
              source: str | os.PathLike | None = None, check_fmu: bool = False) -> FilterSpec:
    """A ``cls`` parsed from TOML text (``source`` names it in messages); with ``check_fmu``
    also compared to its FMU."""
    where = str(source) if source is not None else "<spec>"
    try:
        doc = tomlkit.parse(text)
    except tomlkit.exceptions.ParseError as exc:
        raise SpecError(f"{where}, line {exc.line}, column {exc.col}: malformed TOML: "
                        f"{parse_error_message(exc)}") from None
    except tomlkit.exceptions.TOMLKitError as exc:  # a key twice in an inline table
        raise SpecError(f"{where}: malformed TOML: {exc}") from None
    loc = KeyLocator(text, where)
    data = doc.unwrap()
    if huge := huge_integer(data):  # float() of it would raise OverflowError
        raise SpecError(loc.at(huge[0], f"an integer of {huge[1].bit_length()} bits is beyond "
                                        f"what a number may be (a float, of magnitude below "
                                        f"about 1.8e308)"))
    spec = from_mapping(cls, data, loc,
                        base_dir=None if base_dir is None else Path(base_dir),
                        source=None if source is None else Path(source), document=doc)
    if check_fmu:
        spec.check_fmu(locator=loc)
    return spec


def from_mapping(cls: type[FilterSpec], d: Mapping, loc: KeyLocator, *, base_dir: Path | None,
                 source: Path | None, document) -> FilterSpec:
    """A validated ``cls`` from the parsed TOML data ``d``; ``loc`` places errors in the file."""
    _check_keys(d, (), TOP_KEYS, loc)
    fmu = _table(d, "fmu", (), loc, True)
    _check_keys(fmu, ("fmu",), KEYS[("fmu",)], loc)
    flt = _table(d, "filter", (), loc, True)
    _check_keys(flt, ("filter",), KEYS[("filter",)], loc)
    integ = _table(d, "integrator", (), loc, False)
    _check_keys(integ, ("integrator",), KEYS[("integrator",)], loc)
    data = _table(d, "data", (), loc, False)
    _check_keys(data, ("data",), KEYS[("data",)], loc)

    options = _table(flt, "options", ("filter",), loc, False)
    factor = flt.get("sample_factor", 1)
    threads = flt.get("threads", 1)
    if isinstance(threads, bool) or not isinstance(threads, int):
        raise SpecError(loc.at(("filter", "threads"),
                               f"must be a whole number >= 1 (FMU instances, one thread "
                               f"each), got {short(threads)}"))
    if isinstance(factor, bool) or not isinstance(factor, int):
        raise SpecError(loc.at(("filter", "sample_factor"),
                               f"must be a whole number >= 1, got {short(factor)}"))

    mats = _table(d, "matrices", (), loc, False)
    _check_keys(mats, ("matrices",), KEYS[("matrices",)], loc)
    states_table = _table(d, "states", (), loc, True)
    outputs_table = _table(d, "outputs", (), loc, True)
    matrices = {key: matrix_rows(mats, key, {"states": states_table,
                                             "outputs": outputs_table}[MATRICES[key][0]], loc)
                for key in MATRICES if key in mats}

    def diagonal(table, name, key, p):
        if key not in matrices:
            return _number(table, key, p, loc)
        if key in table:
            raise SpecError(loc.at(p + (key,), f"given here and in [matrices.{key}]; keep one "
                                               f"(the matrix's diagonal is the variance)"))
        names = list({"Q": states_table, "P0": states_table, "R": outputs_table}[key])
        return matrices[key][names.index(name)][names.index(name)]

    states = []
    for name, t in states_table.items():
        p = ("states", name)
        if not isinstance(t, Mapping):
            raise SpecError(loc.at(p, f"must be a table with init, Q, P0, got {short(t)}"))
        _check_keys(t, p, KEYS[("states", "*")], loc)
        states.append(StateSpec(name, init=_number(t, "init", p, loc),
                                Q=diagonal(t, name, "Q", p), P0=diagonal(t, name, "P0", p),
                                min=_number(t, "min", p, loc, required=False),
                                max=_number(t, "max", p, loc, required=False)))
    outputs = []
    for name, t in outputs_table.items():
        p = ("outputs", name)
        if not isinstance(t, Mapping):
            raise SpecError(loc.at(p, f"must be a table with R and column, got {short(t)}"))
        _check_keys(t, p, KEYS[("outputs", "*")], loc)
        column = _string(t, "column", p, loc, required=False, default=name)
        gate = t.get("gate")
        if gate is not None and gate is not False and (isinstance(gate, bool)
                                                       or not isinstance(gate, (int, float))):
            raise SpecError(loc.at(p + ("gate",), f"must be a probability in (0, 1) or false, "
                                                  f"got {short(gate)}"))
        outputs.append(OutputSpec(name, R=diagonal(t, name, "R", p), column=column or None,
                                  gate=gate if gate is None or gate is False else float(gate),
                                  R_column=_string(t, "R_column", p, loc, required=False)))
    inputs = []
    for name, t in _table(d, "inputs", (), loc, False).items():
        p = ("inputs", name)
        if not isinstance(t, Mapping):
            raise SpecError(loc.at(p, f"must be a table with column or value, got {short(t)}"))
        _check_keys(t, p, KEYS[("inputs", "*")], loc)
        value = _number(t, "value", p, loc, required=False)
        column = _string(t, "column", p, loc, required=False,
                         default=None if value is not None else name)
        inputs.append(InputSpec(name, column=column or None, value=value))
    parameters = {}
    estimated = []
    for name, value in _table(d, "parameters", (), loc, False).items():
        p = ("parameters", name)
        if isinstance(value, Mapping):
            _check_keys(value, p, KEYS[("parameters", "*")], loc)
            estimated.append(ParameterSpec(
                name, init=_number(value, "init", p, loc), P0=_number(value, "P0", p, loc),
                Q=_number(value, "Q", p, loc, required=False, default=0.0),
                min=_number(value, "min", p, loc, required=False),
                max=_number(value, "max", p, loc, required=False)))
            continue
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise SpecError(loc.at(p, f"must be a number (a fixed value) or a table with init, "
                                      f"P0, Q, min, max (estimated), got {short(value)}"))
        parameters[name] = float(value)

    spec = cls.__new__(cls)
    fields = dict(
        fmu=_string(fmu, "path", ("fmu",), loc),
        states=tuple(states), outputs=tuple(outputs), inputs=tuple(inputs),
        parameters=parameters, estimated=tuple(estimated),
        algorithm=_string(flt, "algorithm", ("filter",), loc),
        options=dict(options),
        sample_time=_number(flt, "sample_time", ("filter",), loc, required=False),
        sample_factor=factor, threads=threads,
        integrator=IntegratorSpec(
            method=_string(integ, "method", ("integrator",), loc, required=False, default="rk4"),
            step=_number(integ, "step", ("integrator",), loc, required=False),
            rtol=_number(integ, "rtol", ("integrator",), loc, required=False),
            atol=_number(integ, "atol", ("integrator",), loc, required=False),
            max_events=integ.get("max_events")),
        mode=_string(fmu, "mode", ("fmu",), loc, required=False, default="auto"),
        isolate=_flag(fmu, "isolate", ("fmu",), loc),
        call_timeout=_number(fmu, "call_timeout", ("fmu",), loc, required=False),
        time_column=_string(data, "time", ("data",), loc, required=False, default="time"),
        matrices=matrices, base_dir=base_dir, source=source, _document=document,
    )
    for k, v in fields.items():
        object.__setattr__(spec, k, v)
    validate(spec, loc)
    return spec


def _check_keys(table: Mapping, path: tuple[str, ...], valid: tuple[str, ...],
                loc: KeyLocator) -> None:
    for key in table:
        if key not in valid:
            raise SpecError(loc.at(path + (key,), f"unknown key; valid keys here: "
                                                  f"{', '.join(valid)}"))


def _table(d: Mapping, key: str, path: tuple[str, ...], loc: KeyLocator, required: bool) -> Mapping:
    if key not in d:
        if required:
            raise SpecError(loc.at(path, f"missing required table [{format_key(path + (key,))}]"))
        return {}
    value = d[key]
    if not isinstance(value, Mapping):
        raise SpecError(loc.at(path + (key,), f"must be a table, got {type(value).__name__} "
                                              f"{short(value)}"))
    return value


def _scalar(d: Mapping, key: str, path: tuple[str, ...], loc: KeyLocator, kind: str,
            required: bool, default):
    """``d[key]`` if it is a ``kind`` ("number" or "string"), ``default`` if absent."""
    if key not in d:
        if required:
            raise SpecError(loc.at(path, f"missing required key {key!r}"))
        return default
    value = d[key]
    ok = (not isinstance(value, bool) and isinstance(value, (int, float))) if kind == "number" \
        else isinstance(value, str)
    if not ok:
        raise SpecError(loc.at(path + (key,), f"must be a {kind}, got {short(value)}"))
    return float(value) if kind == "number" else value


def _number(d: Mapping, key: str, path: tuple[str, ...], loc: KeyLocator, *,
            required: bool = True, default: float | None = None) -> float | None:
    return _scalar(d, key, path, loc, "number", required, default)


def _string(d: Mapping, key: str, path: tuple[str, ...], loc: KeyLocator, *,
            required: bool = True, default: str | None = None) -> str | None:
    return _scalar(d, key, path, loc, "string", required, default)


def _flag(d: Mapping, key: str, path: tuple[str, ...], loc: KeyLocator) -> bool:
    """``d[key]`` if it is true or false, False if absent."""
    value = d.get(key, False)
    if not isinstance(value, bool):
        raise SpecError(loc.at(path + (key,), f"must be true or false, got {value!r}"))
    return value
