"""One live FMU instance (FMI 2.0 or 3.0, Model Exchange or Co-Simulation) with numpy calls.

The instance calls the C function pointers of FMPy's binding
(:mod:`fmukf.fmu.versions`) directly with preallocated buffers that numpy arrays
view, so the hot calls (set states, get derivatives, get event indicators) cost one
ctypes call each. Every status goes through :meth:`FmuInstance._check`, the one place
that turns an FMI error into :class:`~fmukf.errors.FMICallError` carrying the
function, status, time, state, batch member and the FMU's last log messages
(:mod:`fmukf.fmu.logger`). Before each call the instance marks the function (and,
as it changes, the time) in this process's :mod:`~fmukf.isolation.breadcrumb`, so
that a supervisor can name the call in which the FMU's code crashed the process.
"""

from __future__ import annotations

import collections
import ctypes
import math
import weakref
from ctypes import byref, c_bool, c_double, c_int, c_size_t, c_void_p
from typing import Sequence

import numpy as np

from fmukf.errors import FMICallError, FMUError, NonFiniteValueError
from fmukf.fmu.archive import FmuArchive
from fmukf.fmu.description import FmuDescription, Variable
from fmukf.fmu.events import EventInfo
from fmukf.fmu.logger import STATUS_NAMES, log_line, register
from fmukf.fmu.real_access import RealAccess, vr_array
from fmukf.fmu.versions import FMI2, FMI3, Interface, bind, instantiate
from fmukf.isolation import breadcrumb

__all__ = ["FmuInstance"]


class FmuInstance:
    """A single instantiated FMU; numpy in, numpy out.

    Parameters
    ----------
    description, archive:
        What the FMU declares and where its files are.
    interface:
        ``"me"`` (Model Exchange) or ``"cs"`` (Co-Simulation).

    Attributes ``time`` (last time set or reached), ``member`` (batch member being
    evaluated, for error messages) and ``n_calls`` (FMI calls made) are public.
    After :meth:`free` every FMI call raises :class:`~fmukf.errors.FMUError` ("... is
    closed") instead of reaching the freed instance: :meth:`free` swaps the bound C
    functions (the instance's and those of its
    :class:`~fmukf.fmu.real_access.RealAccess` objects) for one that raises, so the
    calls cost nothing more while the instance lives.
    """

    def __init__(self, description: FmuDescription, archive: FmuArchive, interface: Interface,
                 instance_name: str | None = None):
        if interface not in ("me", "cs"):
            raise ValueError(f"interface must be 'me' or 'cs', got {interface!r}")
        d = description
        identifier = d.me_model_identifier if interface == "me" else d.cs_model_identifier
        if identifier is None:
            kind = "Model Exchange" if interface == "me" else "Co-Simulation"
            raise FMUError(f"{d.path} does not provide {kind}")
        library = archive.library_path(d.fmi_version, identifier)
        self.description = d
        self.interface = interface
        self.fmi3 = d.fmi_version == "3.0"
        self._crumb = breadcrumb.current()
        self._crumb_fmu = d.path.name
        self._time = 0.0
        self.member: int | None = None
        self.n_calls = 0
        self.log: collections.deque[str] = collections.deque(maxlen=20)
        self._log_key = register(self.log)
        self._archive = archive  # keeps the extracted files alive as long as the instance
        self._component = None
        self._initialized = False
        self._accessors: weakref.WeakSet[RealAccess] = weakref.WeakSet()
        self._fmpy = bind(d, interface, archive.directory, identifier, library, instance_name)
        self._f = self._fmpy._functions
        names = self._names = FMI3 if self.fmi3 else FMI2
        p = self._p = names.prefix
        self._der_name = "GetContinuousStateDerivatives" if p == "fmi3" else "GetDerivatives"
        mark = self._crumb.code
        self._k_set_time = mark(self._crumb_fmu, f"{p}SetTime")
        self._k_set_states = mark(self._crumb_fmu, f"{p}SetContinuousStates")
        self._k_get_states = mark(self._crumb_fmu, f"{p}GetContinuousStates")
        self._k_get_der = mark(self._crumb_fmu, names.get_derivatives)
        self._k_get_z = mark(self._crumb_fmu, f"{p}GetEventIndicators")

        nx = len(d.states)
        nz = d.n_event_indicators
        self.nx, self.nz = nx, nz
        self._x_buf = (c_double * max(nx, 1))()
        self._dx_buf = (c_double * max(nx, 1))()
        self._z_buf = (c_double * max(nz, 1))()
        self.x_view = np.frombuffer(self._x_buf, dtype=np.float64)[:nx]
        self.dx_view = np.frombuffer(self._dx_buf, dtype=np.float64)[:nx]
        self.z_view = np.frombuffer(self._z_buf, dtype=np.float64)[:nz]
        self._state_vrs = vr_array([v.value_reference for v in d.states])
        self._deriv_vrs = vr_array([v.value_reference for v in d.derivatives])
        self._dd_seed = (c_double * max(nx, 1))()
        self._dd_seed_view = np.frombuffer(self._dd_seed, dtype=np.float64)[:nx]

        if interface == "me":
            self._set_states_fn = self._f[f"{p}SetContinuousStates"]
            self._get_states_fn = self._f[f"{p}GetContinuousStates"]
            self._get_der_fn = self._f[names.get_derivatives]
            self._get_z_fn = self._f[f"{p}GetEventIndicators"]
            self._set_time_fn = self._f[f"{p}SetTime"]
            # the same two calls again, declared on plain addresses so that
            # derivatives_batch passes the rows of a numpy batch without copies
            self._set_states_raw = self._raw_function(f"{p}SetContinuousStates")
            self._get_der_raw = self._raw_function(names.get_derivatives)
        self._set_real_fn = self._f[names.set_real]
        self._get_real_fn = self._f[names.get_real]
        self._instantiate()

    @property
    def time(self) -> float:
        """The simulation time last set or reached (also written to the breadcrumb)."""
        return self._time

    @time.setter
    def time(self, t: float) -> None:
        self._time = t
        self._crumb.time[0] = t

    def _raw_function(self, name: str):
        """A fresh binding of ``name(instance, double *, size_t)`` taking plain addresses."""
        fn = self._fmpy.dll[name]
        fn.argtypes = [c_void_p, c_void_p, c_size_t]
        fn.restype = c_int
        return fn

    # ---- lifecycle ----------------------------------------------------------------------
    def _logger3(self, env, status, category, message):
        self.log.append(log_line(status, message))

    def _instantiate(self) -> None:
        d = self.description

        def enter(function: str) -> None:
            self._crumb.enter(self._crumb_fmu, function)

        c, self._callbacks = instantiate(self._fmpy, d, self.interface, enter, self._log_key,
                                         self._logger3)
        self.n_calls += 1
        if not c:
            raise FMICallError(f"{self._p}Instantiate", "NULL instance",
                               detail=f"{d.path}: {self._log_text()}")
        self._component = c
        self._fmpy.component = c

    def setup(self, start_time: float, stop_time: float | None = None,
              tolerance: float | None = None) -> None:
        """Enter initialization mode (FMI 2: setup experiment first)."""
        self.time = float(start_time)
        c = self._component
        if self.fmi3:
            self._call("fmi3EnterInitializationMode", c, tolerance is not None,
                       tolerance or 0.0, self.time, stop_time is not None, stop_time or 0.0)
        else:
            self._call("fmi2SetupExperiment", c, tolerance is not None, tolerance or 0.0,
                       self.time, stop_time is not None, stop_time or 0.0)
            self._call("fmi2EnterInitializationMode", c)

    def exit_initialization(self) -> None:
        """Leave initialization mode (FMI 3 ME then is in event mode, FMI 2 ME too by spec)."""
        self._call(f"{self._p}ExitInitializationMode", self._component)
        self._initialized = True

    def reset(self) -> None:
        """``fmi2Reset`` / ``fmi3Reset``: back to the state after instantiation (variables at
        their start values), ready for :meth:`setup` again."""
        self._call(f"{self._p}Reset", self._component)
        self._initialized = False

    def free(self) -> None:
        """Terminate and free the instance (idempotent)."""
        if self._component is None:
            return
        c, self._component = self._component, None
        functions = self._f
        try:
            if self._initialized:  # Terminate is only allowed once initialization is done
                self._crumb.enter(self._crumb_fmu, f"{self._p}Terminate")
                functions[f"{self._p}Terminate"](c)
        finally:
            self._crumb.enter(self._crumb_fmu, f"{self._p}FreeInstance")
            functions[f"{self._p}FreeInstance"](c)
            self._crumb.leave()
            self._refuse_calls()

    def closed_error(self) -> FMUError:
        """The error of a call on this instance after :meth:`free`."""
        return FMUError(f"{self.description.path.name} is closed (its FMU instance was freed); "
                        f"load the model again to use it")

    def _refuse_calls(self) -> None:
        """From now on, every FMI call of this instance raises :meth:`closed_error`."""
        def refuse(*args, **kwargs):
            raise self.closed_error()

        class Refused(dict):
            def __missing__(_, name):
                raise self.closed_error()

        self._f = Refused()
        for name in ("_set_states_fn", "_get_states_fn", "_get_der_fn", "_get_z_fn",
                     "_set_time_fn", "_set_states_raw", "_get_der_raw", "_set_real_fn",
                     "_get_real_fn"):
            if hasattr(self, name):
                setattr(self, name, refuse)
        for access in list(self._accessors):
            access.get = access.set = refuse

    def __del__(self):
        try:
            self.free()
        except Exception:  # interpreter shutdown: the library may be gone already
            pass

    # ---- the error choke point ----------------------------------------------------------
    def _log_text(self) -> str:
        return " | ".join(self.log) if self.log else "no log message"

    def _check(self, function: str, status: int) -> None:
        """Raise :class:`FMICallError` unless ``status`` is OK or Warning."""
        self.n_calls += 1
        if status > 1:
            # the state buffer holds the last states set: Model Exchange only
            state = self.x_view.copy() if self.nx and self.interface == "me" else None
            raise FMICallError(function, f"{status} ({STATUS_NAMES.get(status, '?')})",
                               time=self.time, state=state, member=self.member,
                               detail=f"{self.description.path.name}: {self._log_text()}")

    def check_finite(self, function: str, values: np.ndarray, refs, member: int | None = None
                     ) -> None:
        """Raise :class:`NonFiniteValueError` naming the variable (value reference
        ``refs[i]``) of the first NaN or infinity in ``values`` that ``function`` returned."""
        if math.isfinite(sum(values.reshape(-1).tolist())) or np.isfinite(values).all():
            return
        i = int(np.flatnonzero(~np.isfinite(values.reshape(-1)))[0])
        ref = int(refs[i % len(refs)])
        name = self._names_by_ref().get(ref, f"value reference {ref}")
        raise NonFiniteValueError(self.description.path.name, self._p + function, name,
                                  float(values.reshape(-1)[i]), time=self.time,
                                  member=self.member if member is None else member)

    def _check_derivatives(self, dx: np.ndarray, x: np.ndarray, member: int | None = None
                           ) -> None:
        """A NaN derivative at a finite state is the FMU's failure
        (:class:`NonFiniteValueError`); an infinity (a diverging state overflows) or a NaN at
        a non-finite state is the integration's, which reports it with the time and state."""
        if math.isfinite(sum(dx.tolist())) or not np.isfinite(x).all() or \
                not np.isnan(dx).any():
            return
        self.x_view[:] = x
        self.check_finite(self._der_name, np.where(np.isnan(dx), dx, 0.0), self._deriv_vrs,
                          member=member)

    def _names_by_ref(self) -> dict[int, str]:
        names = getattr(self, "_ref_names", None)
        if names is None:
            names = self._ref_names = {}
            for v in self.description.variables.values():
                if v.type_name in ("Real", "Float64", "Float32"):
                    names.setdefault(v.value_reference, v.name)
        return names

    def _call(self, function: str, *args) -> None:
        self._crumb.enter(self._crumb_fmu, function)
        self._check(function, self._f[function](*args))

    # ---- time and continuous states (Model Exchange) ------------------------------------
    def set_time(self, t: float) -> None:
        self.time = t
        self._crumb.function[0] = self._k_set_time
        self._check("SetTime", self._set_time_fn(self._component, t))

    def set_continuous_states(self, x: np.ndarray) -> None:
        self.x_view[:] = x
        self._crumb.function[0] = self._k_set_states
        self._check("SetContinuousStates",
                    self._set_states_fn(self._component, self._x_buf, self.nx))

    def get_continuous_states(self) -> np.ndarray:
        self._crumb.function[0] = self._k_get_states
        self._check("GetContinuousStates",
                    self._get_states_fn(self._component, self._x_buf, self.nx))
        return self.x_view.copy()

    def get_derivatives(self, out: np.ndarray | None = None) -> np.ndarray:
        self._crumb.function[0] = self._k_get_der
        self._check("GetDerivatives", self._get_der_fn(self._component, self._dx_buf, self.nx))
        self._check_derivatives(self.dx_view, self.x_view)
        if out is None:
            return self.dx_view.copy()
        out[:] = self.dx_view
        return out

    def derivatives_batch(self, X: np.ndarray, out: np.ndarray) -> None:
        """``out[i] = f(t, X[i])`` for each row: ``SetContinuousStates`` then ``GetDerivatives``.

        ``X`` and ``out`` are C-contiguous float64 ``(N, nx)`` arrays; their rows are
        passed to the FMU by address, so the loop costs two ctypes calls per row
        and no numpy operation. A failing row is named as the batch member (when
        ``N > 1``) and its state is reported.
        """
        c, nx, n = self._component, self.nx, X.shape[0]
        set_fn, get_fn = self._set_states_raw, self._get_der_raw
        row = 8 * nx
        px, pout = X.ctypes.data, out.ctypes.data
        mark, k_set, k_get = self._crumb.function, self._k_set_states, self._k_get_der
        for i in range(n):
            mark[0] = k_set
            s1 = set_fn(c, px + i * row, nx)
            mark[0] = k_get
            s2 = get_fn(c, pout + i * row, nx) if s1 <= 1 else s1
            if s2 > 1:
                self.n_calls += 2 * i
                self.x_view[:] = X[i]
                base = self.member
                if base is None and n > 1:
                    self.member = i
                try:
                    self._check("SetContinuousStates" if s1 > 1 else "GetDerivatives", s2)
                finally:
                    self.member = base
        self.n_calls += 2 * n
        if not math.isfinite(float(out.sum())):
            for i in np.flatnonzero(~np.all(np.isfinite(out), axis=1)):
                self._check_derivatives(out[i], X[i], member=int(i) if n > 1 else None)

    def get_event_indicators(self) -> np.ndarray:
        self._crumb.function[0] = self._k_get_z
        self._check("GetEventIndicators",
                    self._get_z_fn(self._component, self._z_buf, self.nz))
        z = self.z_view
        if not (math.isfinite(sum(z.tolist())) or np.isfinite(z).all()):
            i = int(np.flatnonzero(~np.isfinite(z))[0])
            raise NonFiniteValueError(self.description.path.name, f"{self._p}GetEventIndicators",
                                      f"event indicator {i}", float(z[i]), time=self.time,
                                      member=self.member)
        return z.copy()

    def get_nominals_of_continuous_states(self) -> np.ndarray:
        buf = (c_double * max(self.nx, 1))()
        self._call(f"{self._p}GetNominalsOfContinuousStates", self._component, buf, self.nx)
        return np.frombuffer(buf, dtype=np.float64)[:self.nx].copy()

    # ---- values by value reference ------------------------------------------------------
    def make_real_access(self, refs: Sequence[int]) -> "RealAccess":
        """A preallocated accessor for a fixed list of real value references."""
        if self._component is None:
            raise self.closed_error()
        access = RealAccess(self, refs)
        self._accessors.add(access)
        return access

    def get_reals(self, refs: Sequence[int]) -> np.ndarray:
        return self.make_real_access(refs).get()

    def set_reals(self, refs: Sequence[int], values) -> None:
        self.make_real_access(refs).set(values)

    def set_variable(self, variable: Variable, value) -> None:
        """Set one variable of any scalar type (parameters, start values)."""
        t = variable.type_name
        vr = vr_array([variable.value_reference])
        c = self._component
        if t in ("Real", "Float64", "Float32"):
            if t == "Float32":
                self._call("fmi3SetFloat32", c, vr, 1, (ctypes.c_float * 1)(float(value)), 1)
            else:
                self.set_reals([variable.value_reference], [float(value)])
        elif t in ("Integer", "Enumeration") and not self.fmi3:
            self._call("fmi2SetInteger", c, vr, 1, (c_int * 1)(int(value)), 1)
        elif t == "Boolean":
            if self.fmi3:
                self._call("fmi3SetBoolean", c, vr, 1, (c_bool * 1)(bool(value)), 1)
            else:
                self._call("fmi2SetBoolean", c, vr, 1, (c_int * 1)(int(bool(value))))
        elif self.fmi3 and t in ("Int32", "Enumeration", "Int64"):
            ctype = {"Int32": ctypes.c_int32, "Int64": ctypes.c_int64,
                     "Enumeration": ctypes.c_int64}[t]
            fn = "fmi3SetInt64" if t in ("Int64", "Enumeration") else "fmi3SetInt32"
            self._call(fn, c, vr, 1, (ctype * 1)(int(value)), 1)
        else:
            raise FMUError(f"{self.description.path.name}: cannot set variable {variable.name} "
                           f"of type {t} (supported: Real/Float64/Float32, Integer/Int32/Int64/"
                           f"Enumeration, Boolean)")

    # ---- event mode ---------------------------------------------------------------------
    def enter_event_mode(self) -> None:
        self._call(f"{self._p}EnterEventMode", self._component)

    def enter_continuous_time_mode(self) -> None:
        self._call(f"{self._p}EnterContinuousTimeMode", self._component)

    def update_discrete_states(self) -> EventInfo:
        """One ``fmi2NewDiscreteStates`` / ``fmi3UpdateDiscreteStates`` call."""
        c = self._component
        if self.fmi3:
            flags = [c_bool() for _ in range(5)]
            t_next = c_double()
            self._call("fmi3UpdateDiscreteStates", c, *(byref(f) for f in flags), byref(t_next))
            need, term, nom, val, defined = (bool(f.value) for f in flags)
            return EventInfo(need, term, nom, val, defined, t_next.value)
        from fmpy.fmi2 import fmi2EventInfo

        info = fmi2EventInfo()
        self._call("fmi2NewDiscreteStates", c, byref(info))
        return EventInfo(bool(info.newDiscreteStatesNeeded), bool(info.terminateSimulation),
                         bool(info.nominalsOfContinuousStatesChanged),
                         bool(info.valuesOfContinuousStatesChanged),
                         bool(info.nextEventTimeDefined), info.nextEventTime)

    def event_iteration(self, max_iterations: int = 100) -> EventInfo:
        """Update discrete states until converged (event mode must be active).

        Returns the merged :class:`EventInfo`: ``values_changed`` / ``nominals_changed``
        if any iteration set them, the next time event of the last one.
        """
        values = nominals = terminate = False
        for _ in range(max_iterations):
            info = self.update_discrete_states()
            values |= info.values_changed
            nominals |= info.nominals_changed
            terminate |= info.terminate_simulation
            if terminate or not info.new_discrete_states_needed:
                return EventInfo(False, terminate, nominals, values,
                                 info.next_event_time_defined, info.next_event_time)
        raise FMUError(f"{self.description.path.name}: discrete states did not converge after "
                       f"{max_iterations} event iterations at t = {self.time!r}")

    def completed_integrator_step(self, no_set_fmu_state_prior: bool = True
                                  ) -> tuple[bool, bool]:
        """``(enter_event_mode, terminate_simulation)`` after an accepted step.

        ``no_set_fmu_state_prior``: the promise that no FMU state from before the
        current time will be set again (pass false while snapshots may be restored).
        """
        if self.fmi3:
            a, b = c_bool(), c_bool()
        else:
            a, b = c_int(), c_int()
        self._call(f"{self._p}CompletedIntegratorStep", self._component,
                   bool(no_set_fmu_state_prior), byref(a), byref(b))
        return bool(a.value), bool(b.value)

    # ---- FMU state ----------------------------------------------------------------------
    def get_fmu_state(self, state: c_void_p | None = None) -> c_void_p:
        """Snapshot the FMU state (into ``state`` if given, reusing its memory)."""
        s = state if state is not None else c_void_p()
        self._call(self._names.get_fmu_state, self._component, byref(s))
        return s

    def set_fmu_state(self, state: c_void_p) -> None:
        self._call(self._names.set_fmu_state, self._component, state)

    def free_fmu_state(self, state: c_void_p) -> None:
        if self._component is None or not state:
            return
        self._call(self._names.free_fmu_state, self._component, byref(state))

    def serialize_fmu_state(self, state: c_void_p) -> bytes:
        size = c_size_t()
        self._call(self._names.serialized_fmu_state_size, self._component, state, byref(size))
        buf = ctypes.create_string_buffer(size.value)
        fn = self._names.serialize_fmu_state
        self._call(fn, self._component, state, ctypes.cast(buf, self._f[fn].argtypes[2]), size)
        return buf.raw

    def deserialize_fmu_state(self, data: bytes) -> c_void_p:
        state = c_void_p()
        buf = ctypes.create_string_buffer(data, len(data))
        fn = self._names.deserialize_fmu_state
        self._call(fn, self._component, ctypes.cast(buf, self._f[fn].argtypes[1]), len(data),
                   byref(state))
        return state

    # ---- directional derivatives --------------------------------------------------------
    def directional_jacobian(self, unknowns: Sequence[int], knowns: Sequence[int]) -> np.ndarray:
        """``d unknowns / d knowns`` by one directional derivative per known (column)."""
        return self._directional(vr_array(unknowns), len(unknowns), vr_array(knowns),
                                 len(knowns))

    def _directional(self, u_vr, nu: int, k_vr, nk: int) -> np.ndarray:
        seed = (c_double * max(nk, 1))()
        sens = (c_double * max(nu, 1))()
        sens_view = np.frombuffer(sens, dtype=np.float64)[:nu]
        J = np.empty((nu, nk))
        c = self._component
        for j in range(nk):
            if j:
                seed[j - 1] = 0.0
            seed[j] = 1.0
            if self.fmi3:
                self._call("fmi3GetDirectionalDerivative", c, u_vr, nu, k_vr, nk, seed, nk,
                           sens, nu)
            else:
                self._call("fmi2GetDirectionalDerivative", c, u_vr, nu, k_vr, nk, seed, sens)
            self.check_finite("GetDirectionalDerivative", sens_view, u_vr)
            J[:, j] = sens_view
        return J

    def state_jacobian(self) -> np.ndarray:
        """``d xdot / d x`` at the current time and states, from directional derivatives."""
        return self._directional(self._deriv_vrs, self.nx, self._state_vrs, self.nx)

    # ---- Co-Simulation ------------------------------------------------------------------
    def do_step(self, t: float, h: float, no_set_prior: bool = False) -> None:
        """Advance a Co-Simulation instance from ``t`` by ``h`` with the FMU's own solver."""
        c = self._component
        self.time = t
        if self.fmi3:
            event, term, early, last = c_bool(), c_bool(), c_bool(), c_double()
            self._call("fmi3DoStep", c, t, h, no_set_prior, byref(event), byref(term),
                       byref(early), byref(last))
            if early.value or term.value:
                raise FMICallError("fmi3DoStep", "terminateSimulation" if term.value
                                   else "earlyReturn",
                                   time=t, member=self.member,
                                   detail=f"{self.description.path.name} "
                                          + ("requested to terminate the simulation and "
                                             if term.value else "")
                                          + f"stopped at t = {last.value!r} instead of "
                                            f"{t + h!r}: {self._log_text()}")
        else:
            self._call("fmi2DoStep", c, t, h, no_set_prior)
        self.time = t + h
