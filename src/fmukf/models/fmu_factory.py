"""Any FMU as a :class:`~fmukf.models.base.Model`: pick the backend from what it declares."""

from __future__ import annotations

import warnings
from pathlib import Path
from typing import Literal, Mapping, Sequence

from fmukf.errors import FMUError
from fmukf.fmu.description import FmuDescription, read_description
from fmukf.models.base import Model

Mode = Literal["auto", "me", "cs", "cs-set-states"]
MODES = ("auto", "me", "cs", "cs-set-states")


def load_fmu_model(path: str | Path | FmuDescription, *, mode: Mode = "auto", integrator=None,
                   step: float | None = None, rtol: float | None = None,
                   atol: float | None = None, parameters: Mapping[str, object] | None = None,
                   inputs: Sequence[str] | None = None,
                   outputs: Sequence[str] | None = None, isolate: bool = False,
                   call_timeout: float | None = None, jacobian: str | None = None,
                   max_events: int | None = None) -> Model:
    """Load the FMU at ``path`` (or the one an :class:`FmuDescription` describes) as a
    discrete-time plant.

    ``mode``: ``"me"`` integrates a Model Exchange FMU with ``integrator`` (name or
    instance, default ``"rk4"``); ``"cs"`` steps a Co-Simulation FMU with its own
    solver, restoring remembered FMU states; ``"cs-set-states"`` writes the states
    into a Co-Simulation FMU at each communication point (opt-in, checked by
    read-back); ``"auto"`` takes Model Exchange when the FMU provides it, else
    ``"cs"``. For the Co-Simulation modes the integrator is the FMU's (``"fmu"``)
    and ``step`` is the communication step.

    ``isolate=True`` runs the FMU in a worker process
    (:class:`~fmukf.models.isolated.IsolatedModel`, same contract and numbers): a
    crash of the FMU's code then raises :class:`~fmukf.errors.FMUCrashError` here
    instead of ending this process. ``integrator`` must then be a name.
    ``call_timeout``: seconds one FMI call may run before the supervisor stops the
    worker (:class:`~fmukf.errors.FMUTimeoutError`; default 60, 0: no limit). It
    applies where a supervisor watches: with ``isolate=True``, and inside the command
    line's worker (where it is the spec's ``[fmu] call_timeout``; ``--call-timeout``
    wins); a model loaded in this process without isolation has nobody to stop it.
    ``jacobian``: the EKF's ``F`` route of a Model Exchange plant, ``"sensitivity"``,
    ``"forward"`` or ``"central"`` (default ``None``: the cheaper for the plant; see
    :class:`~fmukf.models.fmu_me.FmuMEModel`, whose ``jacobian_method`` says which).
    ``max_events``: the most events one member's step may hold on a Model Exchange plant
    before the run stops as chattering (default ``None``: FmuMEModel's 1000; the spec's
    ``[integrator] max_events``).
    """
    if mode not in MODES:
        raise ValueError(f"mode must be one of {', '.join(MODES)}, got {mode!r}")
    if call_timeout is not None:
        from fmukf.isolation import breadcrumb, process

        call_timeout = process.check_call_timeout(call_timeout)
        if not isolate and process.in_worker():
            breadcrumb.current().set_limit(call_timeout)
    if isolate:
        import sys

        from fmukf.models.isolated import IsolatedModel

        if sys.platform == "win32":
            raise FMUError("isolate=True needs Linux or macOS (its worker talks through a "
                           "POSIX socket); load the FMU without it")

        if integrator is not None and not isinstance(integrator, str):
            raise ValueError("isolate=True needs the integrator by name (it is made in the "
                             f"worker process), got {integrator!r}")
        from fmukf.isolation.breadcrumb import DEFAULT_CALL_TIMEOUT

        return IsolatedModel(load_in_process,
                             path.path if isinstance(path, FmuDescription) else path,
                             call_timeout=DEFAULT_CALL_TIMEOUT if call_timeout is None
                             else call_timeout, mode=mode, integrator=integrator, step=step,
                             rtol=rtol, atol=atol,
                             parameters=None if parameters is None else dict(parameters),
                             inputs=None if inputs is None else list(inputs),
                             outputs=None if outputs is None else list(outputs),
                             jacobian=jacobian, max_events=max_events)
    return load_in_process(path, mode=mode, integrator=integrator, step=step, rtol=rtol,
                           atol=atol, parameters=parameters, inputs=inputs, outputs=outputs,
                           jacobian=jacobian, max_events=max_events)


def load_in_process(path: str | Path | FmuDescription, *, mode: Mode = "auto", integrator=None,
                    step: float | None = None, rtol: float | None = None,
                    atol: float | None = None, parameters: Mapping[str, object] | None = None,
                    inputs: Sequence[str] | None = None,
                    outputs: Sequence[str] | None = None, jacobian: str | None = None,
                    max_events: int | None = None) -> Model:
    """:func:`load_fmu_model` in this process (what an isolated model's worker runs)."""
    d = path if isinstance(path, FmuDescription) else read_description(path)
    if mode == "auto":
        mode = "me" if d.me_capabilities is not None else "cs"
    if mode == "me":
        from fmukf.models.fmu_me import FmuMEModel

        if d.me_capabilities is None:
            raise FMUError(f"{d.path.name} does not provide Model Exchange (mode='me'); "
                           f"it provides Co-Simulation: use mode='cs' or 'cs-set-states'")
        events = {} if max_events is None else {"max_events": max_events}
        return _loaded(FmuMEModel(d, integrator="rk4" if integrator is None else integrator,
                                  step=step, rtol=rtol, atol=atol, parameters=parameters,
                                  inputs=inputs, outputs=outputs, jacobian=jacobian, **events))
    from fmukf.models.fmu_cs import FmuCSModel

    if jacobian is not None:
        raise ValueError(f"jacobian={jacobian!r} applies to Model Exchange plants (mode='me'); "
                         f"a Co-Simulation plant takes central differences of its steps")
    if max_events is not None:
        raise ValueError(f"max_events={max_events!r} applies to Model Exchange plants "
                         f"(mode='me'); a Co-Simulation plant handles its events in its own "
                         f"solver")
    if d.cs_capabilities is None:
        raise FMUError(f"{d.path.name} does not provide Co-Simulation (mode={mode!r}); "
                       f"use mode='me'")
    if integrator not in (None, "fmu"):
        warnings.warn(f"mode={mode!r} steps the FMU with its own solver; "
                      f"integrator={integrator!r} is ignored", stacklevel=3)
    if rtol is not None or atol is not None:
        warnings.warn(f"mode={mode!r}: rtol/atol are ignored (the FMU's solver has its own)",
                      stacklevel=3)
    return _loaded(FmuCSModel(d, write_states=(mode == "cs-set-states"), step=step,
                              parameters=parameters, inputs=inputs, outputs=outputs))


def _loaded(model: Model) -> Model:
    """``model``, its loading's FMI calls marked as returned in the isolation breadcrumb
    (:func:`fmukf.isolation.breadcrumb.leave`): what the caller does next (reading a large
    data file) is not one FMI call to a supervisor's watchdog."""
    from fmukf.isolation import breadcrumb

    breadcrumb.leave()
    return model
