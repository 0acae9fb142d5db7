"""A Model Exchange FMU as a discrete-time plant: we own the integrator.

One instance is instantiated and initialized once; every propagation writes the
states with ``SetContinuousStates``, holds the inputs over ``[t0, t1]`` and
integrates ``x' = f(t, x, u)`` with an :class:`~fmukf.integrators.Integrator`.

Events follow the FMI event-mode protocol (Model Exchange chapter of FMI 2.0 and 3.0):
the integrator stops at a located state event (sign change of an event
indicator) or at the FMU's next time event; there the FMU enters event mode,
updates its discrete states until converged, and the continuous states are read
back if it reports ``valuesOfContinuousStatesChanged``.

An FMU that needs ``fmi2CompletedIntegratorStep`` / ``fmi3CompletedIntegratorStep``
(FMI 2: ``completedIntegratorStepNotNeeded`` is not true; FMI 3:
``needsCompletedIntegratorStep="true"``) gets the call after every accepted
integrator step, with time and states set to the step's end. A returned
``enterEventMode`` is a *step event* (delay buffers, dynamic state selection):
the FMU runs the same event iteration as for a state or time event at that time
and integration resumes from the states it reports; ``terminateSimulation``
raises :class:`~fmukf.errors.FMUError` naming time and state. FMUs that do not
need the call never get it, and keep the batched path where they have no
discrete state.

Discrete FMU state (modes, relations, counters) must not leak between batch
members, and it must follow the estimate. An FMU with event indicators, time
events, discrete variables or a need for the completed integrator step is
*discrete*: each member starts from the same snapshot of the FMU state, followed
by an event iteration at ``t0`` so that the discrete state is consistent with the
member's ``(t0, x)``. A propagation is therefore a pure function of
``(x, u, t0, t1)`` and the snapshot. The snapshot is the reference: taken after
initialization, it is advanced along the simulated truth (:meth:`FmuMEModel.advance`)
or along the filter's mean after each prediction (:meth:`FmuMEModel.follow`, which
filters call), so that history-dependent modes (stick-slip, hysteresis) follow
the system instead of freezing at their initial value. Without a working FMU
state there is no snapshot, and the load says what that costs.
"""

from __future__ import annotations

import math
import warnings
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from fmukf.errors import FMICallError, FMUError
from fmukf.fmu.description import FmuDescription, read_description
from fmukf.fmu.probe import FmuCapabilityWarning, probe_directional, probe_fmu_state
from fmukf.models.base import (FDMethod, JacobianMethod, choose_jacobian, fd_output_jacobian,
                               fd_propagate_jacobian)
from fmukf.models.fmu_plant import FmuPlant


def resolve_integrator(integrator, step: float | None, rtol: float | None, atol: float | None,
                       description: FmuDescription):
    """An :class:`~fmukf.integrators.Integrator` from a name or an instance.

    A fixed-step method without ``step`` takes the FMU's default experiment step.
    """
    from fmukf.integrators import FixedStepIntegrator, INTEGRATORS, Integrator, get_integrator

    if isinstance(integrator, Integrator):
        return integrator
    if not isinstance(integrator, str):
        raise TypeError(f"integrator must be a name ({', '.join(INTEGRATORS)}) or an "
                        f"Integrator instance, got {integrator!r}")
    cls = INTEGRATORS.get(integrator)
    if (step is None and cls is not None and issubclass(cls, FixedStepIntegrator)
            and description.default_experiment is not None):
        step = description.default_experiment.step
    return get_integrator(integrator, step=step, rtol=rtol, atol=atol)


def _explicit_fixed_step(integrator) -> bool:
    """Whether ``integrator`` is a fixed-step explicit Runge-Kutta method (where the
    EKF's Jacobian route is chosen by call counts, :func:`~fmukf.models.base.choose_jacobian`)."""
    from fmukf.integrators.explicit import ExplicitRungeKutta

    return isinstance(integrator, ExplicitRungeKutta)


class FmuMEModel(FmuPlant):
    """Model Exchange FMU ``x1 = f(x0, u, t0, t1)``, ``y = h(x, u, t)``.

    Parameters
    ----------
    fmu:
        Path of the ``.fmu`` (or extracted folder), or its :class:`FmuDescription`.
    integrator:
        Integrator name (``"rk4"``, ``"cvode"``, ...) or instance.
    step, rtol, atol:
        Passed to :func:`fmukf.integrators.get_integrator`.
    parameters:
        Parameter values by name, set before initialization.
    inputs, outputs:
        Names of the FMU's real inputs / outputs to use (default: all, in order).
    start_time:
        Time at which the instance is initialized.
    max_events:
        Most events (state, time and step events) handled within one
        propagation of one member (Zeno guard).

    follow_estimate:
        Carry the FMU's discrete state along the filter's mean (:meth:`follow`);
        false restarts every batch member from the FMU state after initialization.
    jacobian:
        How :meth:`propagate_jacobian` takes ``F = dx1/dx0`` (the EKF's, on both the
        compiled core and the Python path): ``"sensitivity"`` (through the RK stages from
        directional derivatives), ``"forward"`` or ``"central"`` differences of the whole
        step; ``None`` (default) the one that costs less for this plant
        (:func:`~fmukf.models.base.choose_jacobian`). ``jacobian_method`` holds the choice.

    Optional capabilities are used only where declared and working (probed at
    load, :mod:`fmukf.fmu.probe`): directional derivatives, FMU state and
    ``CompletedIntegratorStep``; what falls back is said once in an
    :class:`~fmukf.fmu.probe.FmuCapabilityWarning`.
    ``n_fmu_calls`` counts FMI calls, ``n_state_restores`` FMU-state restores;
    ``last_event_times`` holds the times of the events (state, time and step
    events) handled while propagating the last batch member.
    ``needs_completed_integrator_step`` tells whether the FMU gets
    ``CompletedIntegratorStep`` after every integrator step (see the module).
    """

    def __init__(self, fmu: str | Path | FmuDescription, *, integrator="rk4", step: float | None = None,
                 rtol: float | None = None, atol: float | None = None,
                 parameters: Mapping[str, object] | None = None,
                 inputs: Sequence[str] | None = None, outputs: Sequence[str] | None = None,
                 start_time: float = 0.0, max_events: int = 1000,
                 follow_estimate: bool = True, jacobian: JacobianMethod | None = None):
        d = fmu if isinstance(fmu, FmuDescription) else read_description(fmu)
        if d.me_capabilities is None:
            raise FMUError(f"{d.path.name} does not provide Model Exchange; "
                           f"use mode='cs' (Co-Simulation) instead")
        self.integrator = resolve_integrator(integrator, step, rtol, atol, d)
        self.max_events = int(max_events)
        self.last_event_times: tuple[float, ...] = ()
        inst = self._open(d, "me", parameters=parameters, inputs=inputs, outputs=outputs,
                          start_time=start_time)
        info = inst.event_iteration()
        inst.enter_continuous_time_mode()
        self.initial_state = inst.get_continuous_states()
        self._state_refs = [v.value_reference for v in d.states]
        self._output_refs = [v.value_reference for v in self._outputs]

        caps = d.me_capabilities
        self.needs_completed_integrator_step = caps.needs_completed_integrator_step
        self.has_events = (d.n_event_indicators > 0 or info.next_event_time_defined
                           or self.needs_completed_integrator_step)
        self.has_discrete_state = self.has_events or any(
            v.variability == "discrete" and v.causality in ("local", "output")
            for v in d.variables.values())
        self.follow_estimate = bool(follow_estimate)
        try:
            notes = self._probe_capabilities(caps)
        except BaseException:
            self.close()
            raise
        try:
            self.jacobian_method: str = choose_jacobian(
                self.nx, forced=jacobian, name=d.path.name, sensitivity_applies=(
                    self._directional and not self.has_events
                    and self.integrator.supports_sensitivity),
                fixed_step=_explicit_fixed_step(self.integrator))
        except BaseException:
            self.close()
            raise
        if notes:
            warnings.warn(f"{d.path.name}: " + "; ".join(notes), FmuCapabilityWarning,
                          stacklevel=3)

    _snapshot = None
    _initial_reference = None
    _completed_step_works = True
    _completed_step_checked = False

    def _probe_capabilities(self, caps) -> list[str]:
        """Use what is declared AND works (:mod:`fmukf.fmu.probe`); return what falls back."""
        inst = self._inst
        notes = []
        self._directional = False
        if caps.provides_directional_derivatives:
            x = self.initial_state
            why = probe_directional(inst, x, np.maximum(np.abs(x), self.state_nominals),
                                    self._output_refs)
            self._directional = why is None
            if why is not None:
                notes.append(f"directional derivatives are declared but {why}; fmukf does "
                             f"not use them and takes every Jacobian (integrator, Newton, EKF "
                             f"sensitivities, outputs) by finite differences instead, which "
                             f"costs more FMU calls, not accuracy: nothing to do, unless you "
                             f"can fix the FMU's directional derivatives")
        self.has_working_fmu_state = False
        if caps.can_get_and_set_fmu_state:
            state, why = probe_fmu_state(inst)
            self.has_working_fmu_state = why is None
            if why is not None:
                notes.append(f"canGetAndSetFMUstate is declared but {why}")
            elif self.has_discrete_state:
                self._snapshot = state
                self._initial_reference = inst.get_fmu_state()
            else:
                inst.free_fmu_state(state)
        if self.has_discrete_state and not self.has_working_fmu_state:
            notes.append("without a working FMU state its discrete state (modes, hysteresis, "
                         "counters) cannot be restored per sigma point or follow the filter's "
                         "estimate: each batch member starts from the discrete state the previous "
                         "one left, after an event iteration at its own state, so estimates of "
                         "history-dependent modes may be wrong (worse with a small UKF "
                         "alpha, whose large weights amplify differences between sigma "
                         "points)")
        return notes

    # ---- the FMU as an ODE -------------------------------------------------------------
    def _rhs(self, t: float, X: np.ndarray) -> np.ndarray:
        inst = self._inst
        inst.set_time(t)
        X = np.ascontiguousarray(X, dtype=float)
        out = np.empty_like(X)
        inst.derivatives_batch(X, out)
        return out

    @property
    def uses_directional_derivatives(self) -> bool:
        """True where the FMU declares directional derivatives and the load-time probe
        (:func:`fmukf.fmu.probe.probe_directional`) found them working."""
        return self._directional

    @property
    def _rhs_jac(self):
        """``df/dx`` for the integrators from directional derivatives, or ``None`` (they then
        take finite differences of the batched right-hand side) where those do not work."""
        return self._jac if self._directional else None

    def _jac(self, t: float, x: np.ndarray) -> np.ndarray:
        inst = self._inst
        inst.set_time(t)
        inst.set_continuous_states(x)
        return inst.state_jacobian()

    def _events(self, t: float, x: np.ndarray) -> np.ndarray:
        inst = self._inst
        inst.set_time(t)
        inst.set_continuous_states(x)
        return inst.get_event_indicators()

    def _step_done(self, t: float, x: np.ndarray) -> bool:
        """``CompletedIntegratorStep`` at ``(t, x)``; true if the FMU asks for a step event.

        While a snapshot exists it may be restored (next member, next propagation),
        so ``noSetFMUStatePriorToCurrentPoint`` is false then.
        """
        inst = self._inst
        inst.set_time(t)
        inst.set_continuous_states(x)
        if not self._completed_step_works:
            return False
        try:
            enter, terminate = inst.completed_integrator_step(
                no_set_fmu_state_prior=self._snapshot is None)
        except FMICallError as exc:
            if self._completed_step_checked:
                raise
            self._completed_step_works = False
            warnings.warn(f"{self.description.path.name}: CompletedIntegratorStep is declared "
                          f"as needed but {exc.function} returned status {exc.status} on its "
                          f"first call; it is not called again (no step events)",
                          FmuCapabilityWarning, stacklevel=2)
            return False
        self._completed_step_checked = True
        if terminate:
            raise FMUError(f"{self.description.path.name} requested to terminate the simulation "
                           f"in CompletedIntegratorStep at t = {t!r} "
                           f"(state {list(map(float, x))})")
        return enter

    # ---- events ------------------------------------------------------------------------
    def _handle_event(self, t: float, x: np.ndarray) -> tuple[np.ndarray, float]:
        """Event mode at ``(t, x)``; returns ``(x after the event, next time event or inf)``."""
        inst = self._inst
        inst.set_time(t)
        inst.set_continuous_states(x)
        inst.enter_event_mode()
        info = inst.event_iteration()
        if info.terminate_simulation:
            raise FMUError(f"{self.description.path.name} requested to terminate the simulation "
                           f"at t = {t!r} (state {list(map(float, x))})")
        inst.enter_continuous_time_mode()
        if info.values_changed:
            x = inst.get_continuous_states()
        t_next = info.next_event_time if info.next_event_time_defined else math.inf
        return x, t_next

    def _past_crossing(self, t: float, x: np.ndarray, g_start: np.ndarray,
                       mask: np.ndarray | None, t_max: float) -> tuple[float, np.ndarray]:
        """Step a few ulps past a located root until the crossed indicators changed sign.

        Root finding returns a time within its tolerance on either side of the
        root; the FMU decides on its own indicators, so it must see them crossed.
        A root within that distance of ``t_max`` is moved to ``t_max``.
        """
        which = np.arange(g_start.shape[0]) if mask is None else np.flatnonzero(mask)

        def crossed(g):
            gs, ge = g_start[which], g[which]
            return bool(np.all(((gs > 0) & (ge <= 0)) | ((gs < 0) & (ge >= 0)) | (gs == 0)))

        if crossed(self._events(t, x)):
            return t, x
        dt = max(1e-13, 4 * np.finfo(float).eps * abs(t))
        for _ in range(30):
            if t + dt >= t_max:
                if t_max > t:
                    x = np.asarray(self.integrator.integrate(self._rhs, t, t_max, x).X)
                return t_max, x
            res = self.integrator.integrate(self._rhs, t, t + dt, x)
            if crossed(self._events(res.t, res.X)):
                return res.t, res.X
            dt *= 2.0
        return t, x

    def _check_no_crossing(self, g_start: np.ndarray, g_end: np.ndarray, t: float) -> None:
        """Raise if an indicator changed sign over a segment the integrator reported event-free."""
        crossed = ((g_start > 0) & (g_end < 0)) | ((g_start < 0) & (g_end > 0))
        if crossed.any():
            raise FMUError(
                f"{self.description.path.name}: event indicator(s) {np.flatnonzero(crossed)} "
                f"changed sign before t = {t!r} but integrator {self.integrator!r} did not "
                f"locate the event; use an integrator that locates state events "
                f"(rk4, cvode, ...)")

    def _restore(self) -> None:
        if self._snapshot is not None:
            self._inst.set_fmu_state(self._snapshot)
            self.n_state_restores += 1
            if self._estimated:   # the snapshot holds the values it was taken with
                self._apply_parameters()

    # ---- estimated parameters --------------------------------------------------------------
    def _parameter_route(self, fixed) -> str:
        """Tunable parameters are written in event mode (FMI 2.0 sec. 3.2.3 and FMI 3.0
        sec. 3.2: Model Exchange accepts a tunable parameter there, not in continuous-time
        mode): enter event mode, write, iterate the discrete states, back to continuous
        time. Fixed ones only before initialization: the instance is reset, given the
        overrides and the values, and initialized again."""
        name = self.description.path.name
        if fixed:
            names = ", ".join(v.name for v in fixed)
            if self.has_discrete_state:
                raise FMUError(
                    f"{name}: cannot estimate the fixed parameter(s) {names}: a fixed "
                    f"parameter is set only before initialization, so each value needs a "
                    f"re-initialized instance, which loses this FMU's discrete state (modes, "
                    f"counters). What would work: an FMU that declares them "
                    f"variability=\"tunable\", or one without discrete state")
            self._fixed_route = True
            return (f"{name}: estimated parameter(s) include fixed {names}: each new value "
                    f"re-initializes the instance (Reset, overrides, the values, "
                    f"initialization), once per distinct value per batch")
        self._fixed_route = False
        return (f"{name}: estimated tunable parameter(s) "
                f"{', '.join(v.name for v in self._estimated)} are written in event mode, "
                f"once per distinct value per batch")

    def _apply_parameters(self) -> None:
        inst = self._inst
        if self._fixed_route:
            inst.reset()
            for var, value in self._overrides:
                inst.set_variable(var, value)
            self._write_parameters()
            inst.setup(self.start_time)
            inst.exit_initialization()
        else:
            inst.enter_event_mode()
            self._write_parameters()
        info = inst.event_iteration()
        if info.terminate_simulation:
            raise FMUError(f"{self.description.path.name} requested to terminate the "
                           f"simulation when its estimated parameters were set to "
                           f"{self._parameters_in_force.tolist()}")
        inst.enter_continuous_time_mode()

    def _prepare_member(self, x: np.ndarray, u: np.ndarray, t: float) -> tuple[np.ndarray, float]:
        """Restore the snapshot, hold ``u``, and make the discrete state consistent at ``t``."""
        self._restore()
        self._u_access.set(u)
        return self._handle_event(t, x)

    def _propagate_member(self, x: np.ndarray, u: np.ndarray, t0: float, t1: float
                          ) -> np.ndarray:
        """One member over ``[t0, t1]``: integrate between events, handle each in event mode.

        An event is a located state event, the FMU's next time event, or a step
        event (``enterEventMode`` from ``CompletedIntegratorStep``).
        """
        x, t_next = self._prepare_member(x, u, t0)
        integ = self.integrator
        nz = self.description.n_event_indicators
        events = self._events if nz > 0 else None
        hooks = {"step_done": self._step_done} if self.needs_completed_integrator_step else {}
        t = t0
        n_events = 0
        event_times = []
        while t < t1:
            t_end = min(t1, t_next)
            if t_end > t:
                g_start = self._events(t, x) if events is not None else None
                res = integ.integrate(self._rhs, t, t_end, x, events=events, jac=self._rhs_jac,
                                      **hooks)
                t, x = res.t, np.asarray(res.X, dtype=float)
                if res.event:
                    t, x = self._past_crossing(t, x, g_start, res.indicators, t_end)
                else:
                    if events is not None:
                        self._check_no_crossing(g_start, self._events(t, x), t)
                    if t < t_next and not res.step_event:
                        continue  # reached t1
            n_events += 1
            if n_events > self.max_events:
                raise FMUError(f"{self.description.path.name}: more than {self.max_events} events "
                               f"within [{t0!r}, {t1!r}] (at t = {t!r}); the model may chatter "
                               f"(Zeno behaviour); if the events are genuine, raise the "
                               f"spec's [integrator] max_events (load_fmu_model(..., "
                               f"max_events=N))")
            event_times.append(t)
            x, t_next = self._handle_event(t, x)
            if t_next <= t and t_next < t1:
                raise FMUError(f"{self.description.path.name}: next time event {t_next!r} is not "
                               f"after the current time {t!r}")
        self.last_event_times = tuple(event_times)
        return np.array(x, dtype=float)

    # ---- the contract -----------------------------------------------------------------
    def _propagate_batch(self, X: np.ndarray, u: np.ndarray, t0: float, t1: float) -> np.ndarray:
        if t1 <= t0:
            return self._empty_interval(X, t0, t1)
        inst = self._inst
        if not self.has_discrete_state:
            self._u_access.set(u)
            res = self.integrator.integrate(self._rhs, t0, t1, X, jac=self._rhs_jac)
            return np.array(res.X, dtype=float)
        out = np.empty_like(X)
        try:
            for i in range(X.shape[0]):
                inst.member = i if X.shape[0] > 1 else None
                out[i] = self._propagate_member(X[i], u, t0, t1)
        finally:
            inst.member = None
        return out

    def _output_batch(self, X: np.ndarray, u: np.ndarray, t: float) -> np.ndarray:
        inst = self._inst
        Y = np.empty((X.shape[0], self.ny))
        try:
            if not self.has_discrete_state:
                self._u_access.set(u)
                inst.set_time(t)
            for i in range(X.shape[0]):
                inst.member = i if X.shape[0] > 1 else None
                if self.has_discrete_state:
                    x, _ = self._prepare_member(X[i], u, t)
                else:
                    x = X[i]
                inst.set_continuous_states(x)
                Y[i] = self._y_access.get()
        finally:
            inst.member = None
        return Y

    def propagate_jacobian(self, x: np.ndarray, u: np.ndarray | None, t0: float, t1: float,
                           method: FDMethod | None = None) -> tuple[np.ndarray, np.ndarray]:
        """``(x1, F)`` by :attr:`jacobian_method`: the integrator's sensitivity (variational
        equation, Jacobian from directional derivatives), or forward / central differences
        of the whole step (one batch of ``nx + 1`` / ``2 nx + 1`` members, the mean the
        first). ``method`` names the differences where the route is not sensitivities
        (default: the model's) and over an empty interval."""
        how = self.jacobian_method
        if how == "sensitivity" and t1 > t0:
            x = np.asarray(x, dtype=float).reshape(self.nx)
            u = self._check_u(u)
            self._restore()
            self._u_access.set(u)
            x1, F = self.integrator.integrate_sensitivity(self._rhs, self._jac, float(t0),
                                                          float(t1), x)
            return np.asarray(x1, dtype=float), np.asarray(F, dtype=float)
        if method is None:
            method = "central" if how == "sensitivity" else how
        return fd_propagate_jacobian(self, x, u, t0, t1, method=method)

    def output_jacobian(self, x: np.ndarray, u: np.ndarray | None, t: float,
                        method: FDMethod = "central") -> tuple[np.ndarray, np.ndarray]:
        """``(y, H)``: directional derivatives of the outputs where provided, else FD."""
        if not self._directional or self.ny == 0:
            return fd_output_jacobian(self, x, u, t, method=method)
        x = np.asarray(x, dtype=float).reshape(self.nx)
        u = self._check_u(u)
        inst = self._inst
        self._place(x, u, float(t))
        y = self._y_access.get()
        H = inst.directional_jacobian(self._output_refs, self._state_refs)
        return y, H

    def compiled_kernel(self):
        """The compiled core on this instance (explicit RK; with events, a working FMU
        state), else ``None``."""
        from fmukf.engine.kernel import kernel_for

        return kernel_for(self)

    def compiled_refusal(self) -> str | None:
        from fmukf.engine.kernel import refusal

        return refusal(self)

    def _place(self, x: np.ndarray, u: np.ndarray, t: float) -> None:
        """Instance at ``(t, x, u)`` as a batch member sees it: for an FMU with discrete
        state, from the reference FMU state plus the event iteration at ``(t, x)``."""
        if self.has_discrete_state:
            x, _ = self._prepare_member(x, u, t)
        else:
            self._u_access.set(u)
            self._inst.set_time(t)
        self._inst.set_continuous_states(x)

    # ---- discrete state --------------------------------------------------------------------
    def advance(self, x: np.ndarray, u: np.ndarray | None, t0: float, t1: float) -> np.ndarray:
        """Propagate one state and keep the FMU's discrete state at ``t1`` as the new snapshot.

        Use it for the reference trajectory (simulation, the filter's mean) so that
        history-dependent discrete state (hysteresis, counters) follows the plant.
        """
        x1 = self.propagate(x, u, t0, t1)
        if self._snapshot is not None:
            self._inst.get_fmu_state(self._snapshot)
        return x1

    def follow(self, x: np.ndarray, u: np.ndarray | None, t0: float, t1: float) -> None:
        """Advance the reference FMU state along the filter's mean ``x`` from ``t0`` to ``t1``
        (:meth:`advance`); a no-op with ``follow_estimate=False`` (every member then starts
        from the FMU state after initialization) or without a working FMU state."""
        if self.follow_estimate and self._snapshot is not None:
            # with estimated parameters the core that knows them follows (their model's)
            kernel = None if self._estimated else self.compiled_kernel()
            if kernel is not None and t1 > t0 and kernel.follow(
                    np.asarray(x, dtype=float), self._check_u(u), float(t0), float(t1)):
                return   # in the core, which hands an interval with an event back here
            self.advance(x, u, t0, t1)

    def restart_reference(self) -> None:
        """The reference FMU state back to the one after initialization (where
        :meth:`follow` and :meth:`advance` started), with the parameter values it holds."""
        if self._snapshot is None or self._initial_reference is None:
            return
        inst = self._inst
        inst.set_fmu_state(self._initial_reference)
        inst.get_fmu_state(self._snapshot)
        self.n_state_restores += 1
        if self._estimated:
            self._parameters_in_force = self._parameter_access.get()
        self.last_event_times = ()

    def variables_at(self, x: np.ndarray, u: np.ndarray | None, t: float,
                     names: Sequence[str]) -> np.ndarray:
        """Real variables ``names`` of the FMU at ``(t, x)`` as a batch member sees them:
        from the reference FMU state, after the event iteration at ``(t, x)`` (for
        reading a mode or a discrete variable along an estimate)."""
        x = np.asarray(x, dtype=float).reshape(self.nx)
        u = self._check_u(u)
        variables = self.description.variables
        missing = [n for n in names if n not in variables or not variables[n].is_real]
        if missing:
            raise FMUError(f"{self.description.path.name} has no real variable(s) {missing}")
        inst = self._inst
        self._place(x, u, float(t))
        return inst.get_reals([variables[n].value_reference for n in names])

    def _free_saved_states(self, inst) -> None:
        for name in ("_snapshot", "_initial_reference"):
            state = getattr(self, name)
            if state is not None:
                inst.free_fmu_state(state)
                setattr(self, name, None)
