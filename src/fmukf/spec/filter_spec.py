"""The filter spec as data: :class:`FilterSpec`, its names and derived quantities, copies with
changed fields, and the entry points that read, write, generate and check it."""

from __future__ import annotations

import os
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from fmukf.errors import SpecError
from fmukf.fmu import FmuDescription
from fmukf.io import atomic_write_text
from fmukf.spec.fmu_check import check_against_fmu
from fmukf.spec.generate import spec_from_fmu
from fmukf.spec.model_spec import is_python_model, spec_for_model
from fmukf.spec.parts import InputSpec, IntegratorSpec, OutputSpec, ParameterSpec, StateSpec
from fmukf.spec.reading import read_toml
from fmukf.spec.validation import validate
from fmukf.spec.values import quote_names
from fmukf.spec.writing import toml_text
from fmukf.toml_document import KeyLocator


@dataclass(frozen=True, eq=False)
class FilterSpec:
    """A complete filter specification (see :mod:`fmukf.spec` for the file layout).

    ``fmu`` is the FMU path as written in the spec (relative to ``base_dir``, the
    folder of the spec file; absolute for a spec that was never saved), or
    ``python:<name>`` for a plant given as a Python model (:meth:`for_model`).
    Equality compares the content, not the file it came from.
    """

    fmu: str
    states: tuple[StateSpec, ...]
    outputs: tuple[OutputSpec, ...]
    inputs: tuple[InputSpec, ...] = ()
    parameters: Mapping[str, float] = field(default_factory=dict)
    algorithm: str = "ukf"
    options: Mapping[str, Any] = field(default_factory=dict)
    sample_time: float | None = None
    sample_factor: int = 1
    threads: int = 1
    """FMU instances, one thread each, the compiled core propagates a batch on
    (:mod:`fmukf.filters.threads`)"""
    integrator: IntegratorSpec = field(default_factory=IntegratorSpec)
    mode: str = "auto"
    time_column: str = "time"
    isolate: bool = False
    call_timeout: float | None = None
    estimated: tuple[ParameterSpec, ...] = ()
    """parameters estimated with the states (``[parameters."p"]`` tables)"""
    matrices: Mapping[str, tuple[tuple[float, ...], ...]] = field(default_factory=dict)
    """full ``Q`` / ``P0`` (rows and columns in :attr:`state_names` order) and ``R``
    (in :attr:`output_names` order); the diagonal equals the per-variable values"""
    base_dir: Path | None = None
    source: Path | None = field(default=None, repr=False)
    _document: Any = field(default=None, repr=False)

    def __post_init__(self):
        validate(self, KeyLocator(None, None))

    def _content(self) -> tuple:
        return (self.fmu_path.resolve(), self.states, self.outputs, self.inputs,
                dict(self.parameters), self.algorithm, dict(self.options), self.sample_time,
                self.sample_factor, self.threads, self.integrator, self.mode, self.time_column, self.isolate,
                self.call_timeout, dict(self.matrices), self.estimated)

    def __eq__(self, other) -> bool:
        """Same content; the FMU compared by its resolved path."""
        if not isinstance(other, FilterSpec):
            return NotImplemented
        return self._content() == other._content()

    __hash__ = None

    # ---- names and derived quantities --------------------------------------
    @property
    def fmu_path(self) -> Path:
        """The FMU path resolved against the spec's folder (a ``fmukf:examples/...``
        reference resolved to the built example, see :mod:`fmukf.examples`)."""
        if self.fmu.startswith("fmukf:"):
            from fmukf.examples import resolve_fmu

            return resolve_fmu(self.fmu)
        p = Path(self.fmu)
        if self.python_model:
            return p
        if p.is_absolute() or self.base_dir is None:
            return p
        return self.base_dir / p

    @property
    def python_model(self) -> bool:
        """Whether the plant is a Python model (``python:<name>``), given to the
        :class:`~fmukf.Estimator` with the spec, rather than an FMU file."""
        return is_python_model(self.fmu)

    @property
    def state_names(self) -> tuple[str, ...]:
        return tuple(s.name for s in self.states)

    @property
    def output_names(self) -> tuple[str, ...]:
        return tuple(o.name for o in self.outputs)

    @property
    def input_names(self) -> tuple[str, ...]:
        return tuple(i.name for i in self.inputs)

    @property
    def estimated_names(self) -> tuple[str, ...]:
        """Names of the estimated parameters, in the spec's order."""
        return tuple(p.name for p in self.estimated)

    @property
    def filter_period(self) -> float | None:
        """``sample_factor * sample_time`` (None without a sample time)."""
        return None if self.sample_time is None else self.sample_factor * self.sample_time

    def state(self, name: str) -> StateSpec:
        return _by_name(self.states, name, "state")

    def output(self, name: str) -> OutputSpec:
        return _by_name(self.outputs, name, "output")

    def input(self, name: str) -> InputSpec:
        return _by_name(self.inputs, name, "input")

    def estimated_parameter(self, name: str) -> ParameterSpec:
        """The ``[parameters."name"]`` table of an estimated parameter."""
        return _by_name(self.estimated, name, "estimated parameter")

    def with_states(self, **changes: Mapping[str, Any]) -> FilterSpec:
        """Copy with some state fields changed.

        ``spec.with_states(**{"rev.phi": {"init": 0.3, "P0": 0.01}})``
        """
        return replace(self, states=_changed(self.states, changes, "state"))

    def with_outputs(self, **changes: Mapping[str, Any]) -> FilterSpec:
        """Copy with some output fields changed: ``spec.with_outputs(s={"R": 1e-4})``."""
        return replace(self, outputs=_changed(self.outputs, changes, "output"))

    def with_estimated(self, **changes: Mapping[str, Any]) -> FilterSpec:
        """Copy with some estimated parameters' fields changed:
        ``spec.with_estimated(m_load={"Q": 1e-4})``."""
        return replace(self, estimated=_changed(self.estimated, changes, "estimated parameter"))

    # ---- construction from an FMU -------------------------------------------
    @classmethod
    def from_fmu(cls, fmu_path: str | os.PathLike, *, algorithm: str = "ukf",
                 sample_time: float | None = None, integrator: str | None = None,
                 step: float | None = None, estimate: tuple[str, ...] = ()) -> FilterSpec:
        """Generate a spec for any FMU with the defaults of :mod:`fmukf.spec.generate`;
        the parameters named in ``estimate`` get ``[parameters."p"]`` tables.

        ``fmu_path`` may be a ``fmukf:examples/...`` reference; an example FMU in the
        build cache is written as its reference (never the hash-named cache file).
        """
        return spec_from_fmu(cls, fmu_path, algorithm=algorithm, sample_time=sample_time,
                             integrator=integrator, step=step, estimate=estimate)

    @classmethod
    def for_model(cls, model, *, init, P0, Q, R, algorithm: str = "ukf",
                  sample_time: float | None = None, sample_factor: int = 1,
                  options: Mapping[str, Any] | None = None,
                  columns: Mapping[str, str | None] | None = None,
                  inputs: Mapping[str, str | float] | None = None,
                  estimate: Mapping[str, Mapping[str, float]] | None = None,
                  time_column: str = "time") -> FilterSpec:
        """A spec for a plant given as a Python model (a
        :class:`~fmukf.models.PythonModel`, :class:`~fmukf.models.LinearModel`):
        ``init``, ``P0``, ``Q`` per state and ``R`` per output (mappings by name,
        sequences or one number), the data ``columns`` of the outputs and ``inputs``
        (default: their names), and the parameters to ``estimate`` with their
        ``init``, ``P0``, ``Q``, ``min``, ``max`` (see :mod:`fmukf.spec.model_spec`).
        Make it live with ``Estimator(spec, model=model)``."""
        return spec_for_model(cls, model, init=init, P0=P0, Q=Q, R=R, algorithm=algorithm,
                              sample_time=sample_time, sample_factor=sample_factor,
                              options=options, columns=columns, inputs=inputs,
                              estimate=estimate, time_column=time_column)

    # ---- files ----------------------------------------------------------------
    @classmethod
    def load(cls, path: str | os.PathLike, *, check_fmu: bool = True) -> FilterSpec:
        """Read and validate a spec file; with ``check_fmu`` also compare it to its FMU."""
        path = Path(path)
        if not path.is_file():
            raise SpecError(f"spec file {path} does not exist")
        data = path.read_bytes()
        try:
            text = data.decode("utf-8")
        except UnicodeDecodeError as exc:  # TOML is UTF-8
            line = data.count(b"\n", 0, exc.start) + 1
            raise SpecError(f"{path}, line {line}: byte {data[exc.start]:#04x} is not UTF-8 "
                            f"text (a TOML spec is UTF-8; save it as UTF-8)") from None
        return cls.from_toml(text, base_dir=path.resolve().parent, source=path,
                             check_fmu=check_fmu)

    @classmethod
    def from_toml(cls, text: str, *, base_dir: str | os.PathLike | None = None,
                  source: str | os.PathLike | None = None, check_fmu: bool = False) -> FilterSpec:
        """Parse a spec from TOML text (``source`` names it in messages)."""
        return read_toml(cls, text, base_dir=base_dir, source=source, check_fmu=check_fmu)

    def to_toml(self, base_dir: str | os.PathLike | None = None) -> str:
        """TOML text of the spec; the FMU path is written relative to ``base_dir``."""
        return toml_text(self, base_dir)

    def save(self, path: str | os.PathLike) -> Path:
        """Write the spec to ``path`` atomically (FMU path made relative to its folder)."""
        path = Path(path)
        atomic_write_text(path, self.to_toml(path.resolve().parent))
        return path

    # ---- consistency with the FMU ---------------------------------------------
    def check_fmu(self, description: FmuDescription | None = None, *,
                  locator: KeyLocator | None = None) -> None:
        """Raise :class:`SpecError` unless every name matches the FMU's declarations.

        Reports unknown outputs / inputs / parameters with the valid names, and a
        changed FMU (its states differ from the spec's) with the states added and
        removed.
        """
        check_against_fmu(self, description, locator=locator)


def _by_name(items, name: str, what: str):
    for item in items:
        if item.name == name:
            return item
    raise SpecError(f"the spec has no {what} {name!r}; its {what}s are: "
                    f"{quote_names(i.name for i in items)}")


def _changed(items, changes: Mapping[str, Mapping[str, Any]], what: str) -> tuple:
    """``items`` with the fields ``changes[name]`` replaced; every name must be listed."""
    for name in changes:
        _by_name(items, name, what)
    return tuple(replace(i, **changes[i.name]) if i.name in changes else i for i in items)
