"""Writing a spec as TOML: its values merged into the document it was read from, so that only
the changed values are rewritten (comments, order and layout kept), or a new document with
comments that explain each table's keys and give the FMU's unit next to every number."""

from __future__ import annotations

import copy
import os
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING

import tomlkit

from fmukf.fmu import FmuDescription
from fmukf.spec.choices import ALGORITHMS, FMU_MODES, MIN_ADAPTIVE_ALPHA, integrator_names
from fmukf.spec.matrices import MATRICES
from fmukf.spec.schema import SUPER_TABLES, is_default
from fmukf.toml_document import merge_into, toml_value

if TYPE_CHECKING:
    from fmukf.spec.filter_spec import FilterSpec


def toml_text(spec: FilterSpec, base_dir: str | os.PathLike | None = None) -> str:
    """TOML text of the spec; the FMU path is written relative to ``base_dir``."""
    return tomlkit.dumps(synced_document(spec, base_dir))


def synced_document(spec: FilterSpec, base_dir: str | os.PathLike | None
                    ) -> tomlkit.TOMLDocument:
    """The spec's TOML document holding its current values: the document it was read from
    with the changes merged in, or a new commented one."""
    data = to_mapping(spec, None if base_dir is None else Path(base_dir))
    if spec._document is None:
        return new_document(spec, None, data)
    doc = copy.deepcopy(spec._document)
    merge_into(doc, data, is_default, SUPER_TABLES)
    return doc


def _relative_fmu(spec: FilterSpec, base_dir: Path | None) -> str:
    """The FMU path to write for a file in ``base_dir``: as given without a ``base_dir``, for a
    ``fmukf:`` reference or a ``python:`` model, or where the spec was read from that folder,
    else relative to it
    (absolute where no relative path leads there)."""
    if base_dir is None or spec.fmu.startswith("fmukf:") or spec.python_model:
        return spec.fmu
    target = spec.fmu_path.resolve()
    if spec.base_dir is not None and not Path(spec.fmu).is_absolute() \
            and spec.base_dir.resolve() == base_dir.resolve():
        return spec.fmu
    try:
        return Path(os.path.relpath(target, base_dir.resolve())).as_posix()
    except ValueError:
        return str(target)


def to_mapping(spec: FilterSpec, base_dir: Path | None) -> dict:
    """The spec as plain TOML data; None marks a key to leave out."""
    integ = spec.integrator
    return {
        "fmu": {"path": _relative_fmu(spec, base_dir), "mode": spec.mode,
                "isolate": True if spec.isolate else None, "call_timeout": spec.call_timeout},
        "filter": {"algorithm": spec.algorithm, "sample_time": spec.sample_time,
                   "sample_factor": spec.sample_factor,
                   "threads": None if spec.threads == 1 else spec.threads,
                   "options": dict(spec.options)},
        "integrator": {"method": integ.method, "step": integ.step, "rtol": integ.rtol,
                       "atol": integ.atol, "max_events": integ.max_events},
        "data": {"time": spec.time_column},
        "states": {s.name: {"init": s.init, "Q": None if "Q" in spec.matrices else s.Q,
                            "P0": None if "P0" in spec.matrices else s.P0, "min": s.min,
                            "max": s.max}
                   for s in spec.states},
        "outputs": {o.name: {"R": None if "R" in spec.matrices else o.R,
                             "column": o.column or "", "gate": o.gate, "R_column": o.R_column}
                    for o in spec.outputs},
        "inputs": {i.name: {"column": i.column, "value": i.value} for i in spec.inputs},
        "parameters": {**dict(spec.parameters),
                       **{p.name: {"init": p.init, "P0": p.P0, "Q": p.Q, "min": p.min,
                                   "max": p.max} for p in spec.estimated}},
        "matrices": {key: {name: list(row) for name, row in zip(
            spec.state_names if MATRICES[key][0] == "states" else spec.output_names, rows)}
            for key, rows in spec.matrices.items()},
    }


def new_document(spec: FilterSpec, desc: FmuDescription | None, data: dict
                 ) -> tomlkit.TOMLDocument:
    """The commented document of ``spec`` holding ``data`` (its TOML data, None for a key to
    leave out); ``desc``, the FMU's description, adds its units, descriptions and name."""
    variables = desc.variables if desc is not None else {}
    doc = tomlkit.document()
    doc.add(tomlkit.comment("fmukf filter specification."))
    if desc is not None:
        source = spec.fmu if spec.fmu.startswith("fmukf:") else Path(desc.path).name
        doc.add(tomlkit.comment(f"Generated from {source} (model "
                                f"{desc.model_name!r}, FMI {desc.fmi_version})."))
    doc.add(tomlkit.comment("Every name is an FMU variable name. Variances are in the squared "
                            "unit of their variable."))
    doc.add(tomlkit.nl())

    t = tomlkit.table()
    t.add(tomlkit.comment("Plant FMU, relative to this file; mode: "
                          + ", ".join(FMU_MODES) + " (auto = Model Exchange if offered)."))
    t.add(tomlkit.comment("isolate = true: run the FMU in a worker process, so that a crash of "
                          "its code raises FMUCrashError in Python instead of ending the "
                          "process (the command line always does this)."))
    for k, v in data["fmu"].items():
        if v is not None:
            t.add(k, v)
    doc.add("fmu", t)

    t = tomlkit.table()
    t.add(tomlkit.comment("algorithm: " + ", ".join(ALGORITHMS) + "."))
    t.add(tomlkit.comment("sample_time: clock period in s (spacing of the data rows / of "
                          "Estimator.step calls)."))
    t.add(tomlkit.comment("sample_factor: the filter runs on every sample_factor-th sample; "
                          "filter period = sample_factor x sample_time."))
    for k, v in data["filter"].items():
        if v is not None and k != "options":
            t.add(k, v)
    opts = tomlkit.table()
    opts.add(tomlkit.comment("Options of the algorithm (defaults shown), e.g."))
    opts.add(tomlkit.comment("  ukf, ukf-sr: alpha = 1.0, beta = 2.0, kappa = 0.0 (spread of the "
                             "sigma points);"))
    opts.add(tomlkit.comment(f"    with cvode use alpha >= {MIN_ADAPTIVE_ALPHA:g}: its adaptive "
                             f"steps add tolerance-level noise to"))
    opts.add(tomlkit.comment("    each sigma point, and weights of about 1 / (n alpha^2) amplify "
                             "it"))
    opts.add(tomlkit.comment("  ekf: joseph = true (Joseph-form covariance update)"))
    opts.add(tomlkit.comment("  all: repair = \"raise\" (or \"clip\": repair a covariance that "
                             "loses positive definiteness, with a warning)"))
    opts.add(tomlkit.comment("  all: gate = 1e-9 (innovation gate: skip a measurement less likely "
                             "than that; false = off;"))
    opts.add(tomlkit.comment("    per output in [outputs.\"y\"] gate = ...), gate_mode = "
                             "\"element\" (or \"joint\")"))
    for k, v in data["filter"]["options"].items():
        opts.add(k, v)
    t.add("options", opts)
    doc.add("filter", t)

    t = tomlkit.table()
    t.add(tomlkit.comment("method: " + ", ".join(integrator_names())
                          + " (fmu = the Co-Simulation FMU's own solver)."))
    t.add(tomlkit.comment("step: fixed step in s; rtol / atol: tolerances of cvode."))
    for k, v in data["integrator"].items():
        if v is not None:
            t.add(k, v)
    doc.add("integrator", t)

    t = tomlkit.table()
    t.add(tomlkit.comment("Name of the time column (s) in measurement tables."))
    t.add("time", data["data"]["time"])
    doc.add("data", t)

    doc.add("states", _variable_tables(
        data["states"], variables,
        ("Per continuous state: init = initial estimate, Q = process-noise variance per "
         "filter period,", "P0 = variance of the initial estimate, optional min / max bounds.")))
    doc.add("outputs", _variable_tables(
        data["outputs"], variables,
        ("Per output: R = measurement-noise variance, column = the data column measuring it "
         "(\"\" = not measured),",
         "optional gate = innovation-gate probability (default 1e-9, false = off) and "
         "R_column = a data column of per-row variances.",
         "Full matrices: [matrices.Q] / [matrices.P0] / [matrices.R] with one row per variable "
         "(\"name\" = [..]) replace Q / P0 / R.")))
    if data["inputs"]:
        doc.add("inputs", _variable_tables(
            data["inputs"], variables,
            ("Per input: column = the data column feeding it, or value = a constant.",)))

    t = tomlkit.table()
    t.add(tomlkit.comment("Plant parameters set before initialization (start values of the "
                          "FMU; edit or delete)."))
    t.add(tomlkit.comment("A table [parameters.\"p\"] with init, P0, Q (random-walk variance "
                          "per filter period, 0 = constant)"))
    t.add(tomlkit.comment("and optional min / max estimates p with the states (physical "
                          "units; add min = 0 for a positive parameter)."))
    estimated = {}
    for k, v in data["parameters"].items():
        if isinstance(v, Mapping):
            estimated[k] = v
            continue
        t.add(k, v)
        note = _unit_note(variables.get(k))
        if note:
            t[k].comment(note)
    for k, row in _variable_tables(estimated, variables, ()).items():
        t.add(k, row)
    doc.add("parameters", t)
    if data.get("matrices"):
        doc.add("matrices", toml_value(data["matrices"], ("matrices",), SUPER_TABLES))
    return doc


def _unit_note(v) -> str:
    bits = []
    if v is not None and v.unit:
        bits.append(f"unit {v.unit}")
    if v is not None and v.description:
        bits.append(v.description)
    return "; ".join(bits)


#: Unit comments written next to each generated number (``{unit}`` = the FMU's unit,
#: ``{squared}`` its square).
_VALUE_UNITS = {"init": "{unit}", "min": "{unit}", "max": "{unit}", "value": "{unit}",
                "P0": "{squared}", "R": "{squared}", "Q": "{squared} per filter period"}


def _variable_tables(rows: Mapping[str, Mapping], variables: Mapping, intro: tuple[str, ...]):
    """A super-table of one table per variable; ``intro`` comments open the first, and each
    table's header carries the variable's unit and description from the FMU."""
    group = tomlkit.table(is_super_table=True)
    for i, (name, values) in enumerate(rows.items()):
        t = tomlkit.table()
        for line in intro if i == 0 else ():
            t.add(tomlkit.comment(line))
        note = _unit_note(variables.get(name))
        if note:
            t.comment(note)
        unit = getattr(variables.get(name), "unit", None)
        for k, v in values.items():
            if v is not None:
                t.add(k, v)
                if unit and k in _VALUE_UNITS:
                    t[k].comment(_VALUE_UNITS[k].format(
                        unit=unit, squared=f"({unit})^2" if "/" in unit or "." in unit
                        else f"{unit}^2"))
        group.add(name, t)
    return group
