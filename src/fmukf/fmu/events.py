"""What an event iteration step reports."""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["EventInfo"]


@dataclass(frozen=True)
class EventInfo:
    """Outcome of ``fmi2NewDiscreteStates`` / ``fmi3UpdateDiscreteStates``."""

    new_discrete_states_needed: bool
    terminate_simulation: bool
    nominals_changed: bool
    values_changed: bool
    next_event_time_defined: bool
    next_event_time: float
