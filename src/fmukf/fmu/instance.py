"""One live FMU instance (FMI 2.0 or 3.0, Model Exchange or Co-Simulation) with numpy calls.

FMPy loads the shared library and declares the C signatures
(:class:`fmpy.fmi2.FMU2Model`, :class:`~fmpy.fmi2.FMU2Slave`,
:class:`fmpy.fmi3.FMU3Model`, :class:`~fmpy.fmi3.FMU3Slave`); this adapter calls
the bound C function pointers directly with preallocated buffers that numpy
arrays view, so the hot calls (set states, get derivatives, get event indicators)
cost one ctypes call each. Every status goes through :meth:`FmuInstance._check`,
the one place that turns an FMI error into :class:`~fmukf.errors.FMICallError`
carrying the function, status, time, state and batch member. Before each call the
instance marks the function (and, as it changes, the time) in this process's
:mod:`~fmukf.isolation.breadcrumb`, so that a supervisor can name the call in
which the FMU's code crashed the process.
"""

from __future__ import annotations

import collections
import ctypes
import itertools
import weakref
from ctypes import byref, c_bool, c_double, c_int, c_size_t, c_uint32, c_void_p
from dataclasses import dataclass
from pathlib import Path
from typing import Literal, Sequence

import numpy as np

from fmukf.errors import FMICallError, FMUError
from fmukf.fmu.archive import FmuArchive
from fmukf.fmu.description import FmuDescription, Variable
from fmukf.isolation import breadcrumb

Interface = Literal["me", "cs"]

STATUS_NAMES = {0: "OK", 1: "Warning", 2: "Discard", 3: "Error", 4: "Fatal", 5: "Pending"}

# FMI 2 log messages are printf formats with variadic arguments, which ctypes
# cannot receive; FMPy's native proxy (``fmpy.logging.addLoggerProxy``) formats
# them but forwards to ONE process-wide Python callback, the last one given to it
# (``fmpy.simulate_fmu(..., logger=)`` gives it the caller's). So fmukf keeps one
# callback for the life of the process, points the proxy at it again before each
# fmi2Instantiate, and routes each message to its instance by
# ``componentEnvironment``; a per-instance callback would leave the proxy pointing
# at freed memory once that instance is gone. Messages of other FMPy users that
# reach it go on to FMPy's own printer.
_LOG_KEYS = itertools.count(1)
_LOG_TARGETS: "weakref.WeakValueDictionary[int, collections.deque]" = weakref.WeakValueDictionary()
_FMI2_LOGGER = None


def _fmi2_dispatch(env, instance_name, status, category, message) -> None:
    log = _LOG_TARGETS.get(env or 0)
    if log is None:
        from fmpy.fmi1 import printLogMessage
        printLogMessage(env, instance_name, status, category, message)
        return
    log.append(f"[{STATUS_NAMES.get(status, status)}] {(message or b'').decode('utf-8', 'replace')}")


def _fmi2_logger():
    """The FMI 2 logger for an instance about to be made: FMPy's formatting proxy, pointed
    (again: another FMPy user may have pointed it elsewhere) at :func:`_fmi2_dispatch`."""
    global _FMI2_LOGGER
    from fmpy.fmi2 import fmi2CallbackFunctions, fmi2CallbackLoggerTYPE

    keep = _FMI2_LOGGER[1] if _FMI2_LOGGER else fmi2CallbackLoggerTYPE(_fmi2_dispatch)
    holder = fmi2CallbackFunctions()
    holder.logger = keep
    try:
        from fmpy.logging import addLoggerProxy
        addLoggerProxy(byref(holder))   # holder.logger becomes the proxy, forwarding to keep
    except (ImportError, OSError, AttributeError):  # no proxy: formats arrive unformatted
        pass
    _FMI2_LOGGER = (holder, keep)
    return holder.logger


@dataclass(frozen=True)
class EventInfo:
    """Outcome of ``fmi2NewDiscreteStates`` / ``fmi3UpdateDiscreteStates``."""

    new_discrete_states_needed: bool
    terminate_simulation: bool
    nominals_changed: bool
    values_changed: bool
    next_event_time_defined: bool
    next_event_time: float


def _vr_array(refs: Sequence[int]):
    return (c_uint32 * len(refs))(*[int(r) for r in refs])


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
    functions (the instance's and those of its :class:`RealAccess` objects) for one
    that raises, so the calls cost nothing more while the instance lives.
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
        self._log_key = next(_LOG_KEYS)
        _LOG_TARGETS[self._log_key] = self.log
        self._archive = archive  # keeps the extracted files alive as long as the instance
        self._component = None
        self._initialized = False
        self._accessors: weakref.WeakSet[RealAccess] = weakref.WeakSet()
        self._fmpy = self._load(d, archive.directory, identifier, library, instance_name)
        self._f = self._fmpy._functions
        p = "fmi3" if self.fmi3 else "fmi2"
        self._p = p
        mark = self._crumb.code
        self._k_set_time = mark(self._crumb_fmu, f"{p}SetTime")
        self._k_set_states = mark(self._crumb_fmu, f"{p}SetContinuousStates")
        self._k_get_states = mark(self._crumb_fmu, f"{p}GetContinuousStates")
        self._k_get_der = mark(self._crumb_fmu, "fmi3GetContinuousStateDerivatives" if self.fmi3
                               else "fmi2GetDerivatives")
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
        self._state_vrs = _vr_array([v.value_reference for v in d.states])
        self._deriv_vrs = _vr_array([v.value_reference for v in d.derivatives])
        self._dd_seed = (c_double * max(nx, 1))()
        self._dd_seed_view = np.frombuffer(self._dd_seed, dtype=np.float64)[:nx]

        if interface == "me":
            self._set_states_fn = self._f[f"{p}SetContinuousStates"]
            self._get_states_fn = self._f[f"{p}GetContinuousStates"]
            self._get_der_fn = self._f["fmi3GetContinuousStateDerivatives" if self.fmi3
                                       else "fmi2GetDerivatives"]
            self._get_z_fn = self._f[f"{p}GetEventIndicators"]
            self._set_time_fn = self._f[f"{p}SetTime"]
            # the same two calls again, declared on plain addresses so that
            # derivatives_batch passes the rows of a numpy batch without copies
            self._set_states_raw = self._raw_function(f"{p}SetContinuousStates")
            self._get_der_raw = self._raw_function(
                "fmi3GetContinuousStateDerivatives" if self.fmi3 else "fmi2GetDerivatives")
        self._set_real_fn = self._f["fmi3SetFloat64" if self.fmi3 else "fmi2SetReal"]
        self._get_real_fn = self._f["fmi3GetFloat64" if self.fmi3 else "fmi2GetReal"]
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

    # ---- loading and lifecycle ----------------------------------------------------------
    def _load(self, d: FmuDescription, directory: Path, identifier: str, library: Path,
              instance_name: str | None):
        kwargs = dict(guid=d.instantiation_token, modelIdentifier=identifier,
                      unzipDirectory=str(directory), instanceName=instance_name or identifier)
        try:
            if self.fmi3:
                from fmpy.fmi3 import FMU3Model, FMU3Slave
                cls = FMU3Model if self.interface == "me" else FMU3Slave
            else:
                from fmpy.fmi2 import FMU2Model, FMU2Slave
                cls = FMU2Model if self.interface == "me" else FMU2Slave
                kwargs["libraryPath"] = str(library)
            return cls(**kwargs)
        except AttributeError as exc:
            raise FMUError(f"{d.path}: the binary {library} lacks an FMI function: {exc}") from exc
        except OSError as exc:
            raise FMUError(f"{d.path}: cannot load the binary {library}: {exc}") from exc

    def _logger3(self, env, status, category, message):
        self.log.append(f"[{STATUS_NAMES.get(status, status)}] "
                        f"{(message or b'').decode('utf-8', 'replace')}")

    def _instantiate(self) -> None:
        d = self.description
        name = self._fmpy.instanceName.encode()
        token = (d.instantiation_token or "").encode()
        if self.fmi3:
            from fmpy.fmi3 import fmi3IntermediateUpdateCallback, fmi3LogMessageCallback
            self._log_cb = fmi3LogMessageCallback(self._logger3)
            resources = (str(Path(self._fmpy.unzipDirectory, "resources")) + "/").encode()
            if self.interface == "me":
                self._crumb.enter(self._crumb_fmu, "fmi3InstantiateModelExchange")
                c = self._f["fmi3InstantiateModelExchange"](
                    name, token, resources, False, False, None, self._log_cb)
            else:
                self._iu_cb = fmi3IntermediateUpdateCallback()
                self._crumb.enter(self._crumb_fmu, "fmi3InstantiateCoSimulation")
                c = self._f["fmi3InstantiateCoSimulation"](
                    name, token, resources, False, False, False, False,
                    (c_uint32 * 0)(), 0, None, self._log_cb, self._iu_cb)
        else:
            from fmpy import calloc, free
            from fmpy.fmi2 import (
                fmi2CallbackAllocateMemoryTYPE,
                fmi2CallbackFreeMemoryTYPE,
                fmi2CallbackFunctions,
            )
            cb = fmi2CallbackFunctions()
            cb.logger = _fmi2_logger()
            cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
            cb.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
            cb.componentEnvironment = c_void_p(self._log_key)
            self._callbacks = cb
            resources = Path(self._fmpy.unzipDirectory, "resources").as_uri().encode()
            kind = 0 if self.interface == "me" else 1
            self._crumb.enter(self._crumb_fmu, "fmi2Instantiate")
            c = self._f["fmi2Instantiate"](name, kind, token, resources, byref(cb), False, False)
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

    def get_event_indicators(self) -> np.ndarray:
        self._crumb.function[0] = self._k_get_z
        self._check("GetEventIndicators",
                    self._get_z_fn(self._component, self._z_buf, self.nz))
        return self.z_view.copy()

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
        vr = _vr_array([variable.value_reference])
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
        self._call("fmi3GetFMUState" if self.fmi3 else "fmi2GetFMUstate", self._component,
                   byref(s))
        return s

    def set_fmu_state(self, state: c_void_p) -> None:
        self._call("fmi3SetFMUState" if self.fmi3 else "fmi2SetFMUstate", self._component, state)

    def free_fmu_state(self, state: c_void_p) -> None:
        if self._component is None or not state:
            return
        self._call("fmi3FreeFMUState" if self.fmi3 else "fmi2FreeFMUstate", self._component,
                   byref(state))

    def serialize_fmu_state(self, state: c_void_p) -> bytes:
        size = c_size_t()
        p = "fmi3" if self.fmi3 else "fmi2"
        name = "FMUState" if self.fmi3 else "FMUstate"
        self._call(f"{p}Serialized{name}Size", self._component, state, byref(size))
        buf = ctypes.create_string_buffer(size.value)
        fn = f"{p}Serialize{name}"
        self._call(fn, self._component, state, ctypes.cast(buf, self._f[fn].argtypes[2]), size)
        return buf.raw

    def deserialize_fmu_state(self, data: bytes) -> c_void_p:
        state = c_void_p()
        buf = ctypes.create_string_buffer(data, len(data))
        fn = "fmi3DeserializeFMUState" if self.fmi3 else "fmi2DeSerializeFMUstate"
        self._call(fn, self._component, ctypes.cast(buf, self._f[fn].argtypes[1]), len(data),
                   byref(state))
        return state

    # ---- directional derivatives --------------------------------------------------------
    def directional_jacobian(self, unknowns: Sequence[int], knowns: Sequence[int]) -> np.ndarray:
        """``d unknowns / d knowns`` by one directional derivative per known (column)."""
        return self._directional(_vr_array(unknowns), len(unknowns), _vr_array(knowns),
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


class RealAccess:
    """Get/set a fixed list of real variables through preallocated buffers."""

    def __init__(self, instance: FmuInstance, refs: Sequence[int]):
        self._inst = instance
        self.n = len(refs)
        self._vrs = _vr_array(refs)
        self._buf = (c_double * max(self.n, 1))()
        self.view = np.frombuffer(self._buf, dtype=np.float64)[:self.n]
        c = instance._component
        fmi3 = instance.fmi3
        get_fn, set_fn, check = instance._get_real_fn, instance._set_real_fn, instance._check
        vrs, buf, n = self._vrs, self._buf, self.n
        mark = instance._crumb.function
        k_get = instance._crumb.code(instance._crumb_fmu, "fmi3GetFloat64" if fmi3 else "fmi2GetReal")
        k_set = instance._crumb.code(instance._crumb_fmu, "fmi3SetFloat64" if fmi3 else "fmi2SetReal")

        if fmi3:
            def get():
                mark[0] = k_get
                check("GetFloat64", get_fn(c, vrs, n, buf, n))
                return self.view.copy()

            def set_(values):
                self.view[:] = values
                mark[0] = k_set
                check("SetFloat64", set_fn(c, vrs, n, buf, n))
        else:
            def get():
                mark[0] = k_get
                check("GetReal", get_fn(c, vrs, n, buf))
                return self.view.copy()

            def set_(values):
                self.view[:] = values
                mark[0] = k_set
                check("SetReal", set_fn(c, vrs, n, buf))
        self.get = get if self.n else (lambda: np.empty(0))
        self.set = set_ if self.n else (lambda values: None)
