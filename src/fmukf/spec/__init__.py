"""The filter specification: what to estimate, from which FMU, with which filter.

A spec is the by-name form of the original Modelica block's tables: per continuous
state an initial estimate ``init``, a process-noise variance ``Q`` and an initial
variance ``P0`` (the *xData* table, plus optional bounds ``min`` / ``max``), per
measured output a measurement-noise variance ``R`` and the data column it reads (the
*yData* table), the plant's inputs and their columns, the plant parameters to
override, the algorithm and its options, the integrator, the sample time and the
sample factor. Every name is an FMU variable name. On disk it is a TOML file::

    [fmu]          path (relative to the spec file), mode, isolate (true: run the FMU in a
                   worker process, so a crash of its code is an error, not the end of
                   the caller; default false; the command line always isolates),
                   call_timeout (seconds one FMI call may run before the supervised
                   worker is stopped; default 60, 0 = no limit)
    [filter]       algorithm, sample_time, sample_factor, [filter.options]
    [integrator]   method, step / rtol / atol
    [data]         time (the time column)
    [states."x"]   init, Q, P0, min, max
    [outputs."y"]  R, column ("" = estimated but never measured), gate, R_column
    [inputs."u"]   column, or value (held constant)
    [parameters]   name = value (a fixed override), or a table [parameters."p"] with
                   init, P0, Q, optional min / max: the parameter is estimated
    [matrices.Q]   optional full matrices: one row per state ("x" = [..], columns in
    [matrices.P0]  the order of the [states] tables); [matrices.R] one row per output.
                   A matrix replaces the per-variable Q / P0 / R (give one or the other)

``gate`` is the output's innovation-gate probability (a measurement less likely
than that under the filter's own prediction is skipped and reported; default
``1e-9``, ``false`` = never gate; see :mod:`fmukf.filters.gating`). ``R_column``
names a data column holding that output's measurement variance per row
(time-varying ``R``; an empty cell falls back to ``R``).

An estimated parameter (joint state and parameter estimation,
:mod:`fmukf.models.parameters`) is appended to the filter's state: ``init`` its
initial estimate, ``P0`` its initial variance, ``Q`` the variance of its random walk
per filter period (default 0: a constant), all in physical units; ``min`` / ``max`` bound it
(``init`` strictly inside; where the FMU declares a min / max, the spec must give one inside
the FMU's range), and the filter estimates it in an unconstrained
coordinate (log with one bound, logit with both) so that the FMU never sees a value
outside ``[min, max]``. Estimates of it are reported in physical units.

``Q`` is the variance added per *filter period* (discrete-time process noise, as in
the original block), ``P0`` the variance of the initial estimate, ``R`` the variance
of one measurement; all in the squared unit of their variable.

Sample factor: the filter period is ``sample_factor x sample_time``, where
``sample_time`` is the clock period (the spacing of the data rows, or of the calls
to :meth:`fmukf.estimator.Estimator.step`). The filter uses rows / calls
0, f, 2f, ... and holds the input of the row it last used over each filter period.

Defaults of :meth:`FilterSpec.from_fmu`, with ``x0_i`` the state of the *initialized*
FMU (instantiated, parameters at their start values, initialization entered and
left, events iterated: the state ``fmukf simulate`` starts from, by the same
function :func:`fmukf.simulate.load_plant`), ``s_i = max(|x0_i|, nominal_i)`` where
the FMU declares a nominal and ``s_i = |x0_i|`` where not (1 where that is 0), and
the filter period ``T = sample_factor * sample_time``:

* ``init_i = x0_i``; the FMU's unit is written as a comment next to every number;
* ``P0_i = (0.1 s_i)^2``: a 10 % initial uncertainty;
* ``Q_i = (0.01 s_i)^2 T / 1 s``: a random walk that drifts by 1 % of the scale in
  one second, so that the default does not depend on the sample time chosen;
* ``R_j = (0.01 s_j)^2`` for output ``j`` (``s_j`` from its initial value and
  nominal): a 1 % measurement error;
* ``sample_time`` = the FMU's default-experiment step size, else 0.01 s;
* integrator ``rk4`` with ``step = sample_time / 10`` when the FMU offers Model
  Exchange, else the Co-Simulation FMU's own solver (``fmu``, communication step
  ``sample_time / 10``, mode ``cs-set-states``: a filter writes the states of its
  sigma points and perturbations into the FMU); ``cvode`` gets ``rtol = 1e-6``,
  ``atol = 1e-8`` and no step;
* ``ukf`` / ``ukf-sr`` with ``cvode``: ``alpha = 0.5`` (:data:`ADAPTIVE_ALPHA`) in
  ``[filter.options]``. The adaptive solver chooses its own steps for every sigma
  point, so each carries integration noise of the order of the tolerances, and the
  sigma-point weights, about ``1 / (n alpha^2)``, amplify it: with ``alpha = 1e-3``
  the crane's moments come out off by tens of per cent of a standard deviation, with
  ``alpha = 0.5`` by about 0.1 % (the filters' own default is ``alpha = 1``);
* every input reads the column of its own name; every output is measured from the
  column of its own name; every real parameter is listed at its start value;
* a parameter named in ``estimate``: ``init`` = its start value, ``P0 = (0.1 s)^2``
  with ``s`` its scale (as for a state), ``Q = 0`` (a constant), ``min`` / ``max``
  where the FMU declares them (none is guessed: add ``min = 0`` for a parameter that
  must stay positive).

Loading keeps the TOML document (comments, order, layout); :meth:`FilterSpec.save`
writes back only the values that changed, so load -> save reproduces the file byte
for byte and an edited spec keeps its comments (:mod:`fmukf.toml_document` does
the line lookup for messages and the in-place merge).
"""

from __future__ import annotations

import copy
import math
import os
import warnings
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import tomlkit
import tomlkit.exceptions

from fmukf.errors import FMUError, FmukfError, SpecError
from fmukf.filters import FILTERS
from fmukf.fmu import FmuDescription, read_description
from fmukf.integrators import INTEGRATORS
from fmukf.io import atomic_write_text
from fmukf.toml_document import (
    KeyLocator,
    format_key,
    merge_into,
    parse_error_message,
    same_value,
    toml_value,
)

__all__ = [
    "ALGORITHMS",
    "FMU_MODES",
    "FilterSpec",
    "InputSpec",
    "IntegratorSpec",
    "OutputSpec",
    "ParameterSpec",
    "StateSpec",
    "filter_option_names",
    "integrator_names",
]

ALGORITHMS: tuple[str, ...] = ("ekf", "ekf-sr", "ukf", "ukf-sr")
FMU_MODES: tuple[str, ...] = ("auto", "me", "cs", "cs-set-states")

DEFAULT_SAMPLE_TIME = 0.01
P0_FRACTION = 0.1
Q_FRACTION_PER_SECOND = 0.01
R_FRACTION = 0.01
ADAPTIVE_ALPHA = 0.5
"""Sigma-point spread written into generated ``ukf`` / ``ukf-sr`` specs that use ``cvode``."""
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


def _option_kinds() -> dict[str, str]:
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


def _is_kind(value, kind: str) -> bool:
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


# ---------------------------------------------------------------------------
# The spec as data
# ---------------------------------------------------------------------------
@dataclass(frozen=True)
class StateSpec:
    """One continuous state: initial estimate, its variance ``P0``, process noise ``Q``."""

    name: str
    init: float
    Q: float
    P0: float
    min: float | None = None
    max: float | None = None


@dataclass(frozen=True)
class ParameterSpec:
    """One estimated parameter: initial estimate, its variance ``P0``, random-walk
    variance ``Q`` per filter period (physical units), optional bounds."""

    name: str
    init: float
    P0: float
    Q: float = 0.0
    min: float | None = None
    max: float | None = None

    @property
    def transform(self):
        """Its :class:`~fmukf.models.parameters.ParameterTransform`."""
        from fmukf.models.parameters import ParameterTransform

        return ParameterTransform(self.min, self.max)


@dataclass(frozen=True)
class OutputSpec:
    """One output: measurement-noise variance ``R``; ``column`` None = never measured."""

    name: str
    R: float
    column: str | None
    gate: float | bool | None = None
    """innovation-gate probability, False = off, None = the filter's default"""
    R_column: str | None = None
    """data column with a per-row measurement variance (time-varying R)"""


@dataclass(frozen=True)
class InputSpec:
    """One FMU input: read from ``column``, or held at ``value`` when no column is named."""

    name: str
    column: str | None = None
    value: float | None = None


@dataclass(frozen=True)
class IntegratorSpec:
    """Integrator method name and its step (fixed-step) or tolerances (``cvode``)."""

    method: str = "rk4"
    step: float | None = None
    rtol: float | None = None
    atol: float | None = None


@dataclass(frozen=True, eq=False)
class FilterSpec:
    """A complete filter specification (see the module docstring for the file layout).

    ``fmu`` is the FMU path as written in the spec (relative to ``base_dir``, the
    folder of the spec file; absolute for a spec that was never saved).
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
        _validate(self, KeyLocator(None, None))

    def _content(self) -> tuple:
        return (self.fmu_path.resolve(), self.states, self.outputs, self.inputs,
                dict(self.parameters), self.algorithm, dict(self.options), self.sample_time,
                self.sample_factor, self.integrator, self.mode, self.time_column, self.isolate,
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
        if p.is_absolute() or self.base_dir is None:
            return p
        return self.base_dir / p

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
        """Generate a spec for any FMU with the defaults of the module docstring;
        the parameters named in ``estimate`` get ``[parameters."p"]`` tables.

        ``fmu_path`` may be a ``fmukf:examples/...`` reference; an example FMU in the
        build cache is written as its reference (never the hash-named cache file).
        """
        from fmukf.examples import is_reference, reference_for, resolve_fmu

        reference = fmu_path if is_reference(fmu_path) else reference_for(fmu_path)
        fmu_path = resolve_fmu(fmu_path).resolve()
        desc = read_description(fmu_path)
        if not desc.states:
            raise SpecError(f"{fmu_path}: the FMU declares no continuous states, so there is "
                            f"nothing to estimate")
        if sample_time is None:
            de = desc.default_experiment
            sample_time = de.step if de is not None and de.step else DEFAULT_SAMPLE_TIME
        sample_time = float(sample_time)
        if not (math.isfinite(sample_time) and sample_time > 0):
            raise SpecError(f"sample_time must be a positive finite number of seconds, "
                            f"got {sample_time!r}")
        if integrator is None:
            integrator = "rk4" if desc.me_capabilities is not None else "fmu"
        if integrator == "cvode":
            integ = IntegratorSpec("cvode", step=step, rtol=1e-6, atol=1e-8)
        else:
            integ = IntegratorSpec(integrator, step=sample_time / 10 if step is None else step)
        period = sample_time
        x_init, y_init = _initialized_values(desc)
        states = []
        for v in desc.states:
            init = x_init[v.name]
            scale = _scale(init, v)
            states.append(StateSpec(
                name=v.name, init=init, P0=_round((P0_FRACTION * scale) ** 2),
                Q=_round((Q_FRACTION_PER_SECOND * scale) ** 2 * period),
                min=v.min, max=v.max))
        outputs = [OutputSpec(v.name, R=_round((R_FRACTION * _scale(y_init.get(v.name, 0.0), v))
                                               ** 2), column=v.name)
                   for v in desc.outputs if v.is_real]
        if not outputs:
            raise SpecError(f"{fmu_path}: the FMU declares no real outputs, so a filter has "
                            f"nothing to measure")
        inputs = [InputSpec(v.name, column=v.name) for v in desc.inputs if v.is_real]
        parameters = {v.name: float(v.start) for v in desc.parameters
                      if v.is_real and isinstance(v.start, (int, float))}
        named = reference or fmu_path   # in errors, the FMU as the caller gave it
        twice = next((name for i, name in enumerate(estimate) if name in estimate[:i]), None)
        if twice is not None:
            raise SpecError(f"{named}: --estimate {twice}: given twice; name each parameter "
                            f"once")
        estimated = tuple(_estimated_default(desc, name, named) for name in estimate)
        for p in estimated:
            parameters.pop(p.name, None)
        options = ({"alpha": ADAPTIVE_ALPHA}
                   if integ.method in ADAPTIVE_INTEGRATORS and algorithm in ("ukf", "ukf-sr")
                   else {})
        spec = cls(fmu=reference or str(fmu_path), states=tuple(states), outputs=tuple(outputs),
                   inputs=tuple(inputs), parameters=parameters, estimated=estimated,
                   algorithm=algorithm, options=options, sample_time=sample_time, integrator=integ,
                   mode="cs-set-states" if integ.method == "fmu" else "auto")
        spec.check_fmu(desc)
        return replace(spec, _document=_new_document(spec, desc))

    # ---- files ----------------------------------------------------------------
    @classmethod
    def load(cls, path: str | os.PathLike, *, check_fmu: bool = True) -> FilterSpec:
        """Read and validate a spec file; with ``check_fmu`` also compare it to its FMU."""
        path = Path(path)
        if not path.is_file():
            raise SpecError(f"spec file {path} does not exist")
        text = path.read_text(encoding="utf-8")
        return cls.from_toml(text, base_dir=path.resolve().parent, source=path,
                             check_fmu=check_fmu)

    @classmethod
    def from_toml(cls, text: str, *, base_dir: str | os.PathLike | None = None,
                  source: str | os.PathLike | None = None, check_fmu: bool = False) -> FilterSpec:
        """Parse a spec from TOML text (``source`` names it in messages)."""
        where = str(source) if source is not None else "<spec>"
        try:
            doc = tomlkit.parse(text)
        except tomlkit.exceptions.ParseError as exc:
            raise SpecError(f"{where}, line {exc.line}, column {exc.col}: malformed TOML: "
                            f"{parse_error_message(exc)}") from None
        loc = KeyLocator(text, where)
        spec = _from_mapping(doc.unwrap(), loc, base_dir=None if base_dir is None
                             else Path(base_dir), source=None if source is None else Path(source),
                             document=doc)
        if check_fmu:
            spec.check_fmu(locator=loc)
        return spec

    def to_toml(self, base_dir: str | os.PathLike | None = None) -> str:
        """TOML text of the spec; the FMU path is written relative to ``base_dir``."""
        return tomlkit.dumps(self._synced_document(base_dir))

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
        loc = locator or KeyLocator(None, str(self.source) if self.source else None)
        if description is None:
            try:
                fmu_path = self.fmu_path
            except FmukfError as exc:
                raise SpecError(loc.at(("fmu", "path"), str(exc))) from exc
            if not fmu_path.exists():
                raise SpecError(loc.at(("fmu", "path"),
                                       f"the FMU {self.fmu!r} (resolved to {self.fmu_path}) "
                                       f"does not exist"))
            try:
                description = read_description(self.fmu_path)
            except FMUError as exc:
                raise SpecError(loc.at(("fmu", "path"), str(exc))) from exc
        fmu = self.fmu_path.name
        have, want = list(self.state_names), list(description.state_names)
        removed = [n for n in have if n not in want]
        added = [n for n in want if n not in have]
        if removed:
            raise SpecError(loc.at(("states", removed[0]),
                                   f"{_names(removed)} "
                                   f"{'is not a state' if len(removed) == 1 else 'are not states'}"
                                   f" of {fmu}; its states are: {_names(want)}. Fix the name or "
                                   f"delete the table (or regenerate the spec with `fmukf init`)"))
        if added:
            raise SpecError(loc.at(("states",),
                                   f"{fmu} has state(s) {_names(added)} that the spec lacks; a "
                                   f"filter estimates every state: add [states.\"{added[0]}\"] "
                                   f"with init, Q, P0 (or regenerate the spec with `fmukf init`)"))
        for o in self.outputs:
            if o.name not in description.output_names:
                raise SpecError(loc.at(("outputs", o.name),
                                       f"{o.name!r} is not an output of {fmu}; valid outputs: "
                                       f"{_names(description.output_names)}"))
        for i in self.inputs:
            if i.name not in description.input_names:
                raise SpecError(loc.at(("inputs", i.name),
                                       f"{i.name!r} is not an input of {fmu}; valid inputs: "
                                       f"{_names(description.input_names)}"))
        missing = [n for n in description.input_names if n not in self.input_names]
        if missing:
            raise SpecError(loc.at(("inputs",),
                                   f"the FMU {fmu} has input(s) {_names(missing)} that the spec "
                                   f"does not feed; add [inputs.\"NAME\"] with column = ... or "
                                   f"value = ..."))
        for name in self.parameters:
            if name not in description.parameter_names:
                raise SpecError(loc.at(("parameters", name),
                                       f"{name!r} is not a parameter of {fmu}; valid "
                                       f"parameters: {_names(description.parameter_names)}"))
        for p in self.estimated:
            v = description.variables.get(p.name)
            estimable = [q.name for q in description.parameters
                         if q.is_real and q.variability in ("fixed", "tunable")]
            if v is None or p.name not in estimable:
                raise SpecError(loc.at(("parameters", p.name),
                                       f"{p.name!r} is not a real fixed or tunable parameter of "
                                       f"{fmu}, so it cannot be estimated; estimable: "
                                       f"{_names(estimable)}"))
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
        if self.integrator.method != "fmu" and self.mode in ("auto", "me") \
                and description.me_capabilities is None:
            raise SpecError(loc.at(("integrator", "method"),
                                   f"{fmu} offers no Model Exchange, so fmukf cannot integrate "
                                   f"it with {self.integrator.method!r}; use method = \"fmu\" "
                                   f"(the Co-Simulation FMU's own solver)"))
        if self.integrator.method == "fmu" and description.cs_capabilities is None:
            raise SpecError(loc.at(("integrator", "method"),
                                   f"{fmu} offers no Co-Simulation, so it has no solver of its "
                                   f"own; choose one of {', '.join(integrator_names()[:-1])}"))

    # ---- TOML document -------------------------------------------------------
    def _synced_document(self, base_dir) -> tomlkit.TOMLDocument:
        data = _to_mapping(self, None if base_dir is None else Path(base_dir))
        if self._document is None:
            return _new_document(self, None, data)
        doc = copy.deepcopy(self._document)
        merge_into(doc, data, _is_default, _SUPER_TABLES)
        return doc


# ---------------------------------------------------------------------------
# helpers: names, defaults
# ---------------------------------------------------------------------------
def _names(names) -> str:
    names = list(names)
    return ", ".join(repr(n) for n in names) if names else "(none)"


def _by_name(items, name: str, what: str):
    for item in items:
        if item.name == name:
            return item
    raise SpecError(f"the spec has no {what} {name!r}; its {what}s are: "
                    f"{_names(i.name for i in items)}")


def _changed(items, changes: Mapping[str, Mapping[str, Any]], what: str) -> tuple:
    """``items`` with the fields ``changes[name]`` replaced; every name must be listed."""
    for name in changes:
        _by_name(items, name, what)
    return tuple(replace(i, **changes[i.name]) if i.name in changes else i for i in items)


def _round(x: float) -> float:
    """``x`` to 3 significant digits, so that generated files read ``1e-06``."""
    return float(f"{x:.3g}")


def _initialized_values(desc: FmuDescription) -> tuple[dict[str, float], dict[str, float]]:
    """States and outputs of the initialized FMU by name (see
    :func:`fmukf.simulate.load_plant`, which gives ``fmukf simulate`` the same state)."""
    from fmukf.errors import FmukfError
    from fmukf.simulate import load_plant

    try:
        model, u_start, x0 = load_plant(desc.path)
    except FmukfError as exc:   # e.g. no binary for this platform: the declared starts
        warnings.warn(f"{desc.path.name}: cannot initialize the FMU here ({exc}); the "
                      f"spec's init values are the modelDescription's start values (0 "
                      f"where absent)", RuntimeWarning, stacklevel=3)
        starts = {v.name: float(v.start) if isinstance(v.start, (int, float)) else 0.0
                  for v in (*desc.states, *desc.outputs)}
        return ({v.name: starts[v.name] for v in desc.states},
                {v.name: starts[v.name] for v in desc.outputs})
    try:
        u0 = [u_start.get(n, 0.0) for n in model.input_names]
        y0 = model.output(x0, u0, getattr(model, "start_time", 0.0)) if model.ny else []
        return (dict(zip(model.state_names, map(float, x0))),
                dict(zip(model.output_names, map(float, y0))))
    finally:
        model.close()


def _estimated_default(desc: FmuDescription, name: str, fmu_path) -> ParameterSpec:
    """``[parameters."name"]`` of a generated spec (module docstring)."""
    v = desc.variables.get(name)
    if v is None or v not in desc.parameters or not v.is_real \
            or not isinstance(v.start, (int, float)):
        valid = [q.name for q in desc.parameters if q.is_real]
        raise SpecError(f"{fmu_path}: --estimate {name}: not a real parameter with a start "
                        f"value; real parameters: {_names(valid)}")
    init = float(v.start)
    lo, hi = v.min, v.max
    if (lo is not None and init <= lo) or (hi is not None and init >= hi):
        raise SpecError(f"{fmu_path}: --estimate {name}: its start value {init!r} lies on or "
                        f"outside its declared range [{lo}, {hi}]; an estimated parameter "
                        f"starts strictly inside it (write the table by hand with such an "
                        f"init)")
    return ParameterSpec(name, init=init, P0=_round((P0_FRACTION * _scale(init, v)) ** 2),
                         Q=0.0, min=lo, max=hi)


def _scale(value: float, v) -> float:
    """``max(|value|, nominal)`` where the FMU declares a nominal, else ``|value|``; 1 for 0."""
    s = abs(value) if v.nominal is None else max(abs(value), abs(v.nominal))
    return s if s > 0 and math.isfinite(s) else 1.0


# ---------------------------------------------------------------------------
# mapping <-> spec, with validation
# ---------------------------------------------------------------------------
_TOP_KEYS = ("fmu", "filter", "integrator", "data", "states", "outputs", "inputs", "parameters",
             "matrices")
MATRICES = {"Q": ("states", "state"), "P0": ("states", "state"), "R": ("outputs", "output")}
"""The full matrices a spec may give, and the table whose names index their rows."""
_KEYS = {
    ("fmu",): ("path", "mode", "isolate", "call_timeout"),
    ("filter",): ("algorithm", "sample_time", "sample_factor", "options"),
    ("integrator",): ("method", "step", "rtol", "atol"),
    ("data",): ("time",),
    ("states", "*"): ("init", "Q", "P0", "min", "max"),
    ("outputs", "*"): ("R", "column", "gate", "R_column"),
    ("matrices",): tuple(MATRICES),
    ("inputs", "*"): ("column", "value"),
    ("parameters", "*"): ("init", "P0", "Q", "min", "max"),
}
_DEFAULTS = {
    ("fmu", "mode"): "auto",
    ("filter", "sample_factor"): 1,
    ("filter", "options"): {},
    ("data",): {"time": "time"},
    ("data", "time"): "time",
    ("inputs",): {},
    ("parameters",): {},
    ("matrices",): {},
}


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
                                              f"{_short(value)}"))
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
        raise SpecError(loc.at(path + (key,), f"must be a {kind}, got {_short(value)}"))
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


def _from_mapping(d: Mapping, loc: KeyLocator, *, base_dir: Path | None, source: Path | None,
                  document) -> FilterSpec:
    _check_keys(d, (), _TOP_KEYS, loc)
    fmu = _table(d, "fmu", (), loc, True)
    _check_keys(fmu, ("fmu",), _KEYS[("fmu",)], loc)
    flt = _table(d, "filter", (), loc, True)
    _check_keys(flt, ("filter",), _KEYS[("filter",)], loc)
    integ = _table(d, "integrator", (), loc, False)
    _check_keys(integ, ("integrator",), _KEYS[("integrator",)], loc)
    data = _table(d, "data", (), loc, False)
    _check_keys(data, ("data",), _KEYS[("data",)], loc)

    options = _table(flt, "options", ("filter",), loc, False)
    factor = flt.get("sample_factor", 1)
    if isinstance(factor, bool) or not isinstance(factor, int):
        raise SpecError(loc.at(("filter", "sample_factor"),
                               f"must be a whole number >= 1, got {_short(factor)}"))

    mats = _table(d, "matrices", (), loc, False)
    _check_keys(mats, ("matrices",), _KEYS[("matrices",)], loc)
    states_table = _table(d, "states", (), loc, True)
    outputs_table = _table(d, "outputs", (), loc, True)
    matrices = {key: _matrix_rows(mats, key, {"states": states_table,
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
            raise SpecError(loc.at(p, f"must be a table with init, Q, P0, got {_short(t)}"))
        _check_keys(t, p, _KEYS[("states", "*")], loc)
        states.append(StateSpec(name, init=_number(t, "init", p, loc),
                                Q=diagonal(t, name, "Q", p), P0=diagonal(t, name, "P0", p),
                                min=_number(t, "min", p, loc, required=False),
                                max=_number(t, "max", p, loc, required=False)))
    outputs = []
    for name, t in outputs_table.items():
        p = ("outputs", name)
        if not isinstance(t, Mapping):
            raise SpecError(loc.at(p, f"must be a table with R and column, got {_short(t)}"))
        _check_keys(t, p, _KEYS[("outputs", "*")], loc)
        column = _string(t, "column", p, loc, required=False, default=name)
        gate = t.get("gate")
        if gate is not None and gate is not False and (isinstance(gate, bool)
                                                       or not isinstance(gate, (int, float))):
            raise SpecError(loc.at(p + ("gate",), f"must be a probability in (0, 1) or false, "
                                                  f"got {_short(gate)}"))
        outputs.append(OutputSpec(name, R=diagonal(t, name, "R", p), column=column or None,
                                  gate=gate if gate is None or gate is False else float(gate),
                                  R_column=_string(t, "R_column", p, loc, required=False)))
    inputs = []
    for name, t in _table(d, "inputs", (), loc, False).items():
        p = ("inputs", name)
        if not isinstance(t, Mapping):
            raise SpecError(loc.at(p, f"must be a table with column or value, got {_short(t)}"))
        _check_keys(t, p, _KEYS[("inputs", "*")], loc)
        value = _number(t, "value", p, loc, required=False)
        column = _string(t, "column", p, loc, required=False,
                         default=None if value is not None else name)
        inputs.append(InputSpec(name, column=column or None, value=value))
    parameters = {}
    estimated = []
    for name, value in _table(d, "parameters", (), loc, False).items():
        p = ("parameters", name)
        if isinstance(value, Mapping):
            _check_keys(value, p, _KEYS[("parameters", "*")], loc)
            estimated.append(ParameterSpec(
                name, init=_number(value, "init", p, loc), P0=_number(value, "P0", p, loc),
                Q=_number(value, "Q", p, loc, required=False, default=0.0),
                min=_number(value, "min", p, loc, required=False),
                max=_number(value, "max", p, loc, required=False)))
            continue
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise SpecError(loc.at(p, f"must be a number (a fixed value) or a table with init, "
                                      f"P0, Q, min, max (estimated), got {_short(value)}"))
        parameters[name] = float(value)

    spec = FilterSpec.__new__(FilterSpec)
    fields = dict(
        fmu=_string(fmu, "path", ("fmu",), loc),
        states=tuple(states), outputs=tuple(outputs), inputs=tuple(inputs),
        parameters=parameters, estimated=tuple(estimated),
        algorithm=_string(flt, "algorithm", ("filter",), loc),
        options=dict(options),
        sample_time=_number(flt, "sample_time", ("filter",), loc, required=False),
        sample_factor=factor,
        integrator=IntegratorSpec(
            method=_string(integ, "method", ("integrator",), loc, required=False, default="rk4"),
            step=_number(integ, "step", ("integrator",), loc, required=False),
            rtol=_number(integ, "rtol", ("integrator",), loc, required=False),
            atol=_number(integ, "atol", ("integrator",), loc, required=False)),
        mode=_string(fmu, "mode", ("fmu",), loc, required=False, default="auto"),
        isolate=_flag(fmu, "isolate", ("fmu",), loc),
        call_timeout=_number(fmu, "call_timeout", ("fmu",), loc, required=False),
        time_column=_string(data, "time", ("data",), loc, required=False, default="time"),
        matrices=matrices, base_dir=base_dir, source=source, _document=document,
    )
    for k, v in fields.items():
        object.__setattr__(spec, k, v)
    _validate(spec, loc)
    return spec


def _short(value, limit: int = 60) -> str:
    """``repr(value)``, cut to ``limit`` characters."""
    text = repr(value)
    return text if len(text) <= limit else text[:limit - 4] + " ..."


def _matrix_rows(mats: Mapping, key: str, table: Mapping, loc: KeyLocator
                 ) -> tuple[tuple[float, ...], ...]:
    """``[matrices.KEY]``: one row per name of ``table``, each a list of numbers."""
    p = ("matrices", key)
    rows = mats[key]
    what = MATRICES[key][1]
    names = list(table)
    if not isinstance(rows, Mapping):
        raise SpecError(loc.at(p, f"must be a table with one row per {what} "
                                  f"(\"name\" = [..]), got {_short(rows)}"))
    unknown = [r for r in rows if r not in names]
    missing = [n for n in names if n not in rows]
    if unknown or missing:
        raise SpecError(loc.at(p, f"needs one row per {what} listed in [{MATRICES[key][0]}] "
                                  f"({_names(names)}); unknown {_names(unknown)}, missing "
                                  f"{_names(missing)}"))
    out = []
    for name in names:
        row = rows[name]
        if not isinstance(row, list) or len(row) != len(names) or any(
                isinstance(v, bool) or not isinstance(v, (int, float)) for v in row):
            raise SpecError(loc.at(p + (name,), f"must be a list of {len(names)} numbers "
                                                f"(columns in the order {_names(names)}), got "
                                                f"{_short(row)}"))
        out.append(tuple(float(v) for v in row))
    return tuple(out)


def _check_matrices(spec: FilterSpec, loc: KeyLocator) -> None:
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


def _positive(value, path, loc, what="a positive finite number", allow_zero=False):
    if value is None:
        return
    ok = math.isfinite(value) and (value >= 0 if allow_zero else value > 0)
    if not ok:
        raise SpecError(loc.at(path, f"must be {what}, got {value!r}"))


def _validate(spec: FilterSpec, loc: KeyLocator) -> None:
    """Check values that do not need the FMU; raise :class:`SpecError` naming the key."""
    if not isinstance(spec.fmu, str) or not spec.fmu:
        raise SpecError(loc.at(("fmu", "path"), "must name the plant FMU file"))
    if spec.mode not in FMU_MODES:
        raise SpecError(loc.at(("fmu", "mode"), f"unknown FMU mode {spec.mode!r}; valid modes: "
                                                f"{', '.join(FMU_MODES)}"))
    if not isinstance(spec.isolate, bool):
        raise SpecError(loc.at(("fmu", "isolate"), f"must be true or false, got "
                                                   f"{spec.isolate!r}"))
    _positive(spec.call_timeout, ("fmu", "call_timeout"), loc,
              "a number of seconds >= 0 (0: no limit)", allow_zero=True)
    if spec.algorithm not in ALGORITHMS:
        raise SpecError(loc.at(("filter", "algorithm"),
                               f"unknown algorithm {spec.algorithm!r}; valid algorithms: "
                               f"{', '.join(ALGORITHMS)}"))
    valid_options = filter_option_names()
    for key, value in spec.options.items():
        if key not in valid_options:
            raise SpecError(loc.at(("filter", "options", key),
                                   f"unknown filter option; valid options: "
                                   f"{', '.join(valid_options)}"))
        if not isinstance(value, (bool, int, float, str)):
            raise SpecError(loc.at(("filter", "options", key),
                                   f"must be a number, boolean or string, got {_short(value)}"))
        expected = _option_kinds().get(key)
        if expected is not None and not _is_kind(value, expected):
            raise SpecError(loc.at(("filter", "options", key),
                                   f"must be {expected}, got {_short(value)}"))
    _positive(spec.sample_time, ("filter", "sample_time"), loc,
              "a positive finite number of seconds")
    if isinstance(spec.sample_factor, bool) or not isinstance(spec.sample_factor, int) \
            or spec.sample_factor < 1:
        raise SpecError(loc.at(("filter", "sample_factor"),
                               f"must be a whole number >= 1, got {spec.sample_factor!r}"))
    integ = spec.integrator
    valid = integrator_names()
    if integ.method not in valid:
        raise SpecError(loc.at(("integrator", "method"),
                               f"unknown integrator {integ.method!r}; valid integrators: "
                               f"{', '.join(valid)}"))
    if spec.mode in ("cs", "cs-set-states") and integ.method != "fmu":
        raise SpecError(loc.at(("integrator", "method"),
                               f"mode {spec.mode!r} steps the FMU with its own solver; set "
                               f"method = \"fmu\" (or mode = \"me\" to integrate with "
                               f"{integ.method!r})"))
    if spec.mode == "me" and integ.method == "fmu":
        raise SpecError(loc.at(("integrator", "method"),
                               "method \"fmu\" (the Co-Simulation FMU's own solver) needs mode "
                               "\"auto\", \"cs\" or \"cs-set-states\", not \"me\""))
    _positive(integ.step, ("integrator", "step"), loc, "a positive finite number of seconds")
    period = spec.filter_period
    if integ.step is not None and period is not None and period / integ.step > MAX_STEPS:
        raise SpecError(loc.at(("integrator", "step"),
                               f"step = {integ.step:g} s makes {period / integ.step:.3g} "
                               f"integrator steps per filter period ({period:g} s = "
                               f"sample_factor x sample_time), more than {MAX_STEPS:g}: a run "
                               f"would take hours; use a step near sample_time / 10 "
                               f"({period / 10:g} s)"))
    _positive(integ.rtol, ("integrator", "rtol"), loc)
    _positive(integ.atol, ("integrator", "atol"), loc)
    if not isinstance(spec.time_column, str) or not spec.time_column:
        raise SpecError(loc.at(("data", "time"), "must name the time column"))

    if not spec.states:
        raise SpecError(loc.at(("states",), "the spec lists no states"))
    if not spec.outputs:
        raise SpecError(loc.at(("outputs",), "the spec lists no outputs"))
    for group, items in (("states", spec.states), ("outputs", spec.outputs),
                         ("inputs", spec.inputs)):
        seen = set()
        for item in items:
            if item.name in seen:
                raise SpecError(loc.at((group, item.name), "listed twice"))
            seen.add(item.name)
    _check_matrices(spec, loc)
    for s in spec.states:
        p = ("states", s.name)
        if not math.isfinite(s.init):
            raise SpecError(loc.at(p + ("init",), f"must be a finite number, got {s.init!r}"))
        _positive(s.Q, p + ("Q",), loc, "a finite variance >= 0", allow_zero=True)
        _positive(s.P0, p + ("P0",), loc, "a positive finite variance")
        for bound in ("min", "max"):
            b = getattr(s, bound)
            if b is not None and math.isnan(b):
                raise SpecError(loc.at(p + (bound,), "must be a number, got nan"))
        if s.min is not None and s.max is not None and not s.min < s.max:
            raise SpecError(loc.at(p + ("max",), f"max = {s.max!r} must exceed min = {s.min!r}"))
        if (s.min is not None and s.init < s.min) or (s.max is not None and s.init > s.max):
            raise SpecError(loc.at(p + ("init",), f"init = {s.init!r} lies outside "
                                                  f"[min, max] = [{s.min}, {s.max}]"))
    for o in spec.outputs:
        if o.R == 0:
            raise SpecError(loc.at(("outputs", o.name, "R"),
                                   "must be a positive finite variance, got 0 (R = 0 makes the "
                                   "innovation covariance singular once the filter is sure of "
                                   "the output; give a tiny positive variance instead)"))
        _positive(o.R, ("outputs", o.name, "R"), loc, "a positive finite variance")
        if o.gate is not None and o.gate is not False and not (
                isinstance(o.gate, (int, float)) and 0 < o.gate < 1):
            raise SpecError(loc.at(("outputs", o.name, "gate"),
                                   f"must be a probability in (0, 1) (the chance of skipping a "
                                   f"correct measurement, e.g. 1e-9) or false, got {o.gate!r}"))
        if o.R_column is not None and not o.R_column:
            raise SpecError(loc.at(("outputs", o.name, "R_column"), "must name a data column"))
    for i in spec.inputs:
        if i.column is None and i.value is None:
            raise SpecError(loc.at(("inputs", i.name), "needs a column or a value"))
        if i.column is not None and i.value is not None:
            raise SpecError(loc.at(("inputs", i.name, "value"),
                                   "give either column or value, not both"))
        if i.value is not None and not math.isfinite(i.value):
            raise SpecError(loc.at(("inputs", i.name, "value"),
                                   f"must be a finite number, got {i.value!r}"))
    for name, value in spec.parameters.items():
        if not math.isfinite(value):
            raise SpecError(loc.at(("parameters", name), f"must be a finite number, got {value!r}"))
    _validate_estimated(spec, loc)


def _validate_estimated(spec: FilterSpec, loc: KeyLocator) -> None:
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
        _positive(p.P0, path + ("P0",), loc, "a positive finite variance (physical units)")
        _positive(p.Q, path + ("Q",), loc, "a finite random-walk variance >= 0 per filter "
                                            "period (0: a constant)", allow_zero=True)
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


def _relative_fmu(spec: FilterSpec, base_dir: Path | None) -> str:
    if base_dir is None or spec.fmu.startswith("fmukf:"):
        return spec.fmu
    target = spec.fmu_path.resolve()
    if spec.base_dir is not None and not Path(spec.fmu).is_absolute() \
            and spec.base_dir.resolve() == base_dir.resolve():
        return spec.fmu
    try:
        return Path(os.path.relpath(target, base_dir.resolve())).as_posix()
    except ValueError:
        return str(target)


def _to_mapping(spec: FilterSpec, base_dir: Path | None) -> dict:
    """The spec as plain TOML data; None marks a key to leave out."""
    integ = spec.integrator
    return {
        "fmu": {"path": _relative_fmu(spec, base_dir), "mode": spec.mode,
                "isolate": True if spec.isolate else None, "call_timeout": spec.call_timeout},
        "filter": {"algorithm": spec.algorithm, "sample_time": spec.sample_time,
                   "sample_factor": spec.sample_factor, "options": dict(spec.options)},
        "integrator": {"method": integ.method, "step": integ.step, "rtol": integ.rtol,
                       "atol": integ.atol},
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


_SUPER_TABLES = (("states",), ("outputs",), ("inputs",), ("matrices",))
"""Tables holding only one sub-table per variable."""


def _is_default(path: tuple[str, ...], value) -> bool:
    """True for a value the loader would assume for a key that is absent."""
    generic = path if len(path) < 2 or path[0] not in ("states", "outputs", "inputs") \
        else (path[0], "*") + path[2:]
    if generic in _DEFAULTS:
        return same_value(_DEFAULTS[generic], value)
    if len(path) == 3 and path[0] in ("outputs", "inputs") and path[2] == "column":
        return value == path[1]
    return False


# ---------------------------------------------------------------------------
# generated document with explanatory comments
# ---------------------------------------------------------------------------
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


def _new_document(spec: FilterSpec, desc, data: dict | None = None) -> tomlkit.TOMLDocument:
    data = data if data is not None else _to_mapping(spec, None)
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
        doc.add("matrices", toml_value(data["matrices"], ("matrices",), _SUPER_TABLES))
    return doc
