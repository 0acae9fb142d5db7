"""The parts of a filter spec: one state, estimated parameter, output, input, and the
integrator."""

from __future__ import annotations

from dataclasses import dataclass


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
    """Integrator method name and its step (fixed-step) or tolerances (``cvode``);
    ``max_events``: the most events one member's step may hold on a Model Exchange plant
    (None: the model's default, 1000)."""

    method: str = "rk4"
    step: float | None = None
    rtol: float | None = None
    atol: float | None = None
    max_events: int | None = None
