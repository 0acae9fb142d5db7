"""The compiled core bound to one live Model Exchange FMU instance.

:class:`FmuKernel` fills the core's ``fe_model`` (``engine.h``) with the FMU's C
function pointers (taken from the library FMPy loaded), its instance pointer,
the value references of states, derivatives, inputs and outputs, and the
integrator's Butcher tableau and step. Its four calls run one whole filter step
each; they return the new arrays, or ``None`` when the step met numerical
trouble (a covariance not positive definite, a non-finite state): the caller
then reruns that step on the Python path, which raises or repairs exactly as
it always does. A failed FMI call is raised through the instance's error choke
point as the same :class:`~fmukf.errors.FMICallError` the Python path raises.
"""

from __future__ import annotations

import ctypes
from ctypes import POINTER, c_double, c_int, c_longlong, c_size_t, c_uint, c_void_p

import numpy as np

from fmukf import engine

FE_OK, FE_FMI, FE_NOT_PD, FE_NOMEM, FE_EVENT = 0, 1, 2, 3, 4
FN_COUNT = 14
FE_NON_FINITE = -2
"""``err_status`` of a call that returned a NaN or an infinity (``err_ref`` its variable)."""

_dp = POINTER(c_double)
_up = POINTER(c_uint)


class _FeModel(ctypes.Structure):
    """Mirror of ``fe_model`` in engine.h (same field order)."""

    _fields_ = [
        ("fmi3", c_int), ("nx", c_int), ("nu", c_int), ("ny", c_int),
        ("instance", c_void_p),
        ("set_time", c_void_p), ("set_states", c_void_p), ("get_der", c_void_p),
        ("set_real", c_void_p), ("get_real", c_void_p), ("get_dd", c_void_p),
        ("u_vr", _up), ("y_vr", _up), ("x_vr", _up), ("dx_vr", _up),
        ("stages", c_int), ("A", _dp), ("b", _dp), ("c", _dp), ("step", c_double),
        ("lower", _dp), ("upper", _dp), ("has_bounds", c_int), ("nominals", _dp),
        ("err_kind", c_int), ("err_fn", c_int), ("err_status", c_int), ("err_member", c_int),
        ("err_time", c_double), ("err_state", _dp),
        ("n_calls", c_longlong),
        ("work", _dp), ("work_cap", c_size_t), ("work_used", c_size_t),
        ("t_now", c_double),
        ("crumb_fn", POINTER(c_int)), ("crumb_time", _dp), ("crumb_code", c_int * FN_COUNT),
        ("np", c_int), ("p_vr", _up), ("p_kind", POINTER(c_int)), ("p_min", _dp), ("p_max", _dp),
        ("p_force", _dp), ("p_lo", _dp), ("p_hi", _dp), ("p_writes", c_longlong),
        ("enter_event", c_void_p), ("discrete", c_void_p), ("enter_continuous", c_void_p),
        ("pwork", _dp), ("pwork_cap", c_size_t),
        ("err_ref", c_uint), ("err_value", c_double),
        ("events", c_int), ("nz", c_int), ("needs_completed", c_int), ("follow", c_int),
        ("get_z", c_void_p), ("completed", c_void_p), ("get_states", c_void_p),
        ("set_fmu_state", c_void_p), ("get_fmu_state", c_void_p),
        ("snapshot", POINTER(c_void_p)), ("u_keep", _dp), ("z_work", _dp),
        ("n_restores", c_longlong),
        ("max_events", c_int), ("n_last_events", c_int), ("last_event_times", _dp),
        ("n_events", c_longlong), ("at_known", c_int),
        ("pool", c_void_p), ("chunk", c_int), ("chunk_base", c_int),
        ("follow_x", _dp), ("follow_u", _dp), ("follow_t0", c_double), ("follow_t1", c_double),
        ("follow_ready", c_int), ("follow_calls", c_longlong), ("event_cause", c_int),
        ("smooth_rec", _dp),
    ]

EVENT_CAUSES = {
    1: "the FMU asked to terminate",
    2: "the FMU's event iteration did not settle",
    3: "an event indicator was not finite",
    4: "CompletedIntegratorStep failed",
    5: "a crossing could not be bracketed for location",
    6: "more events in one step than max_events allows",
    7: "a time event not after the current one",
}
"""What the core left to the Python path, per ``fe_model.event_cause`` (``FE_EV_*``)."""

JACOBIAN_ROUTES = {"sensitivity": 0, "central": 1, "forward": 2}
"""``jacobian_route`` (``fe_ekf_predict``'s ``route``) per ``jacobian_method``."""

_KINDS = {"identity": 0, "min": 1, "max": 2, "logit": 3}
"""``fe_model.p_kind`` per :class:`~fmukf.models.parameters.ParameterTransform`."""


def _declare(lib: ctypes.CDLL) -> None:
    if getattr(lib, "_fmukf_declared", False):
        return
    P, I, D = c_void_p, c_int, c_double
    sig = {
        "fe_ukf_predict": [P, P, P, I, P, D, D, P, P, D, P, P, P, P],
        "fe_ukf_update": [P, P, P, I, P, D, P, P, P, P, P, P, D, P, P, P, P, P],
        "fe_ekf_predict": [P, P, P, I, P, D, D, I, P, P, P, P, P],
        "fe_ekf_update": [P, P, P, I, P, D, P, P, P, P, I, I, P, P, P, P, P],
        "fe_output": [P, P, P, D, P],
        "fe_follow": [P, P, P, D, D, P],
        "fe_output_stds": [P, I, P, P, P, P, I, P],
        "fe_run": [P, I, I, I, I, P, P, P, P, P, D, P, P, P, I, I, I, P, P, P, P, P, P, P, P, P,
                   P, P, P, P, I, P, P, I],
        "fe_rts_backward": [I, I, I, P, P, P, P, P, P, P, P, P],
    }
    for name, args in sig.items():
        fn = getattr(lib, name)
        fn.argtypes = args
        fn.restype = c_int
    lib.fe_release.argtypes = [P]
    lib.fe_release.restype = None
    lib._fmukf_declared = True


def _vrs(refs) -> np.ndarray:
    return np.ascontiguousarray(np.asarray(refs, dtype=np.uint32).reshape(-1)
                                if len(refs) else np.zeros(1, dtype=np.uint32))


def _ptr(a: np.ndarray) -> int:
    return a.ctypes.data


class FmuKernel:
    """The core on one :class:`~fmukf.models.fmu_me.FmuMEModel` with an explicit RK integrator.

    A plant with events (event indicators, time events, discrete state, a
    ``CompletedIntegratorStep`` need) runs the event protocol of the model
    (``events.c``): each member from the reference FMU state, indicators checked after
    every RK step, :meth:`follow` advancing the reference state along the mean; a step
    that holds an event is rerun on the Python path, which locates and handles it.

    ``jacobian_route`` / ``output_route``: 0 = directional derivatives
    (sensitivity through the RK step), 1 = central finite differences, 2 (the
    Jacobian only) = forward differences of the whole step: the route of the
    model's ``jacobian_method`` (:func:`~fmukf.models.base.choose_jacobian`, the
    cheaper for the plant by call counts) and the choice its Python
    ``output_jacobian`` makes, so both paths take the same one.

    ``augmented``: a :class:`~fmukf.models.parameters.ParameterAugmentedModel` on
    ``model`` whose estimated parameters are tunable: the core then runs its filters
    (plant states and unconstrained parameters), writing each member's parameter
    values in event mode as the model does. The values the FMU holds, the count and
    the range of the values written are handed between the core and the model at
    each call, so both paths keep one account (``FmuPlant.parameter_range_written``).
    """

    def __init__(self, lib: ctypes.CDLL, model, augmented=None) -> None:
        _declare(lib)
        self._lib = lib
        self._model = model
        inst = model._inst
        self._inst = inst
        d = model.description
        fmi3 = inst.fmi3
        p = "fmi3" if fmi3 else "fmi2"
        dll = inst._fmpy.dll

        def addr(name: str) -> int:
            return ctypes.cast(dll[name], c_void_p).value

        tab = model.integrator.tableau
        nx = model.nx
        self._keep = {
            "u": _vrs([v.value_reference for v in model._inputs]),
            "y": _vrs([v.value_reference for v in model._outputs]),
            "x": _vrs([v.value_reference for v in d.states]),
            "dx": _vrs([v.value_reference for v in d.derivatives]),
            "A": np.ascontiguousarray(tab.A, dtype=float),
            "b": np.ascontiguousarray(tab.b, dtype=float),
            "c": np.ascontiguousarray(tab.c, dtype=float),
            "nominals": np.ascontiguousarray((augmented or model).state_nominals, dtype=float),
            "err_state": np.zeros(max(nx, 1)),
        }
        k = self._keep
        m = _FeModel()
        m.fmi3, m.nx, m.nu, m.ny = int(fmi3), nx, model.nu, model.ny
        m.instance = inst._component
        m.set_time = addr(f"{p}SetTime")
        m.set_states = addr(f"{p}SetContinuousStates")
        m.get_der = addr("fmi3GetContinuousStateDerivatives" if fmi3 else "fmi2GetDerivatives")
        m.set_real = addr("fmi3SetFloat64" if fmi3 else "fmi2SetReal")
        m.get_real = addr("fmi3GetFloat64" if fmi3 else "fmi2GetReal")
        self.directional = bool(model.uses_directional_derivatives)  # declared AND probed
        m.get_dd = addr(f"{p}GetDirectionalDerivative") if self.directional else None
        for f in ("u", "y", "x", "dx"):
            setattr(m, f"{f}_vr", k[f].ctypes.data_as(_up))
        m.stages = tab.stages
        for f in ("A", "b", "c", "nominals", "err_state"):
            setattr(m, f, k[f].ctypes.data_as(_dp))
        step = model.integrator.step
        m.step = -1.0 if step is None else float(step)
        if model.has_discrete_state:
            self._use_events(m, addr, p)
        self._m = m
        self._ref = ctypes.byref(m)
        self._np = 0
        if augmented is not None:
            self._use_parameters(augmented, addr, p)
        self.jacobian_route = JACOBIAN_ROUTES[model.jacobian_method]
        self.output_route = 0 if self.directional and model.ny > 0 else 1
        self._names = {0: "SetTime", 1: "SetContinuousStates", 2: "GetDerivatives",
                       3: "SetFloat64" if fmi3 else "SetReal",
                       4: "GetFloat64" if fmi3 else "GetReal",
                       5: f"{p}GetDirectionalDerivative", 6: f"{p}EnterEventMode",
                       7: "fmi3UpdateDiscreteStates" if fmi3 else "fmi2NewDiscreteStates",
                       8: f"{p}EnterContinuousTimeMode", 9: f"{p}GetEventIndicators",
                       10: f"{p}CompletedIntegratorStep", 11: f"{p}GetContinuousStates",
                       12: inst._names.set_fmu_state, 13: inst._names.get_fmu_state}
        self._mark_breadcrumb(inst, [
            f"{p}SetTime", f"{p}SetContinuousStates",
            "fmi3GetContinuousStateDerivatives" if fmi3 else "fmi2GetDerivatives",
            "fmi3SetFloat64" if fmi3 else "fmi2SetReal",
            "fmi3GetFloat64" if fmi3 else "fmi2GetReal", f"{p}GetDirectionalDerivative"]
            + [f"{p}EnterEventMode",
               "fmi3UpdateDiscreteStates" if fmi3 else "fmi2NewDiscreteStates",
               f"{p}EnterContinuousTimeMode", f"{p}GetEventIndicators",
               f"{p}CompletedIntegratorStep", f"{p}GetContinuousStates",
               inst._names.set_fmu_state, inst._names.get_fmu_state])

    def _use_events(self, m: _FeModel, addr, p: str) -> None:
        """The event protocol's functions and buffers into ``fe_model`` (see the class)."""
        model, inst, k = self._model, self._inst, self._keep
        nz = model.description.n_event_indicators
        m.events, m.nz = 1, nz
        m.needs_completed = int(model.needs_completed_integrator_step)
        m.follow = int(model.follow_estimate)
        m.get_z = addr(f"{p}GetEventIndicators") if nz else None
        m.completed = addr(f"{p}CompletedIntegratorStep") if m.needs_completed else None
        m.get_states = addr(f"{p}GetContinuousStates")
        m.set_fmu_state = addr(inst._names.set_fmu_state)
        m.get_fmu_state = addr(inst._names.get_fmu_state)
        m.snapshot = ctypes.pointer(model._snapshot)
        m.enter_event = addr(f"{p}EnterEventMode")
        m.discrete = addr("fmi3UpdateDiscreteStates" if p == "fmi3" else "fmi2NewDiscreteStates")
        m.enter_continuous = addr(f"{p}EnterContinuousTimeMode")
        k["u_keep"] = np.zeros(max(model.nu, 1))
        k["z_work"] = np.zeros(5 * nz + 4 * model.nx)
        k["event_times"] = np.zeros(max(model.max_events, 1))
        m.u_keep = k["u_keep"].ctypes.data_as(_dp)
        m.z_work = k["z_work"].ctypes.data_as(_dp)
        m.max_events = model.max_events
        m.last_event_times = k["event_times"].ctypes.data_as(_dp)

    def _use_parameters(self, augmented, addr, p: str) -> None:
        """The estimated parameters of ``augmented`` into ``fe_model`` (see the class)."""
        base, m, k = self._model, self._m, self._keep
        n = len(augmented.parameter_names)
        kinds = [_KINDS["min" if tr.max is None else "max" if tr.min is None else "logit"]
                 if tr.kind != "identity" else 0 for tr in augmented.transforms]
        k["p_vr"] = _vrs([v.value_reference for v in base._estimated])
        k["p_kind"] = np.ascontiguousarray(kinds, dtype=np.int32)
        k["p_min"] = np.array([0.0 if tr.min is None else tr.min for tr in augmented.transforms])
        k["p_max"] = np.array([0.0 if tr.max is None else tr.max for tr in augmented.transforms])
        for f in ("p_force", "p_lo", "p_hi"):
            k[f] = np.zeros(n)
        m.np = self._np = n
        m.p_vr = k["p_vr"].ctypes.data_as(_up)
        m.p_kind = k["p_kind"].ctypes.data_as(POINTER(c_int))
        for f in ("p_min", "p_max", "p_force", "p_lo", "p_hi"):
            setattr(m, f, k[f].ctypes.data_as(_dp))
        m.enter_event = addr(f"{p}EnterEventMode")
        m.discrete = addr("fmi3UpdateDiscreteStates" if p == "fmi3" else "fmi2NewDiscreteStates")
        m.enter_continuous = addr(f"{p}EnterContinuousTimeMode")

    def _sync_in(self) -> None:
        """The values the FMU holds, from the model, and a fresh account of writes."""
        k = self._keep
        k["p_force"][:] = self._model._parameters_in_force
        k["p_lo"][:] = np.inf
        k["p_hi"][:] = -np.inf
        self._m.p_writes = 0

    def _sync_out(self) -> None:
        """The values the FMU holds now, the writes and their range, to the model."""
        base, k = self._model, self._keep
        base._parameters_in_force = k["p_force"].copy()
        lo, hi = base._written
        np.minimum(lo, k["p_lo"], out=lo)
        np.maximum(hi, k["p_hi"], out=hi)
        base.n_parameter_writes += int(self._m.p_writes)
        self._m.p_writes = 0

    def _call(self, fn, *args) -> int:
        if self._np:
            self._sync_in()
        if self._m.events:   # the Python path may have found the call not working
            self._m.needs_completed = int(self._model.needs_completed_integrator_step
                                          and self._model._completed_step_works)
        return fn(self._ref, *args)

    def _mark_breadcrumb(self, inst, functions: list[str]) -> None:
        """Let the core write the instance's isolation breadcrumb before each FMI call.

        The codes name the FMI function as called from the core
        (``"fmi2GetDerivatives (compiled filter core)"``), and every time the core sets
        goes to the breadcrumb's time, so a crash inside a compiled step is named to the
        FMI call and time like one on the Python path.
        """
        crumb = inst._crumb
        try:
            fn = c_int.from_buffer(crumb.function)
            tm = c_double.from_buffer(crumb.time)
        except (TypeError, ValueError):  # a read-only buffer: no breadcrumb
            return
        self._crumb_cells = (crumb, fn, tm)
        m = self._m
        m.crumb_fn = ctypes.pointer(fn)
        m.crumb_time = ctypes.pointer(tm)
        for i, f in enumerate(functions):
            m.crumb_code[i] = crumb.code(inst._crumb_fmu, f"{f} (compiled filter core)")

    def __del__(self):
        try:
            self._lib.fe_release(self._ref)
        except Exception:  # interpreter shutdown
            pass

    @property
    def live(self) -> bool:
        """False once the model's instance is gone (closed, or replaced by a new one)."""
        return self._model._inst is self._inst

    def use_bounds(self, owner, lower_ptr: int, upper_ptr: int, has_bounds: bool) -> None:
        """Clip sigma points into ``[lower, upper]`` (pointers to ``nx`` doubles) for ``owner``."""
        if self._owner is not owner:
            m = self._m
            m.lower = ctypes.cast(lower_ptr, _dp)
            m.upper = ctypes.cast(upper_ptr, _dp)
            m.has_bounds = int(has_bounds)
            self._owner = owner

    _owner = None

    threads = 1
    """FMU instances (one thread each) the core's batches run on (:meth:`use_threads`)."""

    def use_threads(self, n: int) -> None:
        """Run the batches on ``n`` instances (:mod:`fmukf.engine.threads`); a plant they
        do not apply to raises ``ValueError`` with the reason."""
        from fmukf.engine.threads import use_threads

        use_threads(self, n)

    def release_threads(self) -> None:
        """Back to one thread, the extra instances freed (the model's ``close``)."""
        if "thread_instances" in self._keep:
            from fmukf.engine.threads import release

            release(self)

    # ---- the four calls: pointers in, pointers out (see ukf.c, ekf.c) ----------------
    def ukf_predict(self, *args) -> bool:
        """``fe_ukf_predict``; ``False``: rerun the step on the Python path."""
        return self._done(self._call(self._lib.fe_ukf_predict, *args))

    def ukf_update(self, *args) -> bool:
        return self._done(self._call(self._lib.fe_ukf_update, *args))

    def ekf_predict(self, *args) -> bool:
        return self._done(self._call(self._lib.fe_ekf_predict, *args))

    def ekf_update(self, *args) -> bool:
        return self._done(self._call(self._lib.fe_ekf_update, *args))

    def output(self, *args) -> bool:
        return self._done(self._call(self._lib.fe_output, *args))

    def output_stds(self, times: np.ndarray, U: np.ndarray, means: np.ndarray,
                    covs: np.ndarray) -> np.ndarray:
        """``sqrt(max(diag(H P_k H^T), 0))`` per row (``fe_output_stds``), ``H = dh/dx`` at
        ``means[k]`` with ``U[k]`` at ``times[k]``, by the model's own ``output_jacobian``
        route; a failed FMI call raises."""
        K, ny = times.shape[0], self._model.ny
        out = np.empty((K, ny))
        if K == 0 or ny == 0:
            return out
        a = [np.ascontiguousarray(v, dtype=float) for v in (times, U, means, covs)]
        done = self._call(self._lib.fe_output_stds, K, *(_ptr(v) for v in a),
                          self.output_route, _ptr(out))
        self._done(self._m.err_kind)
        if done < K:   # out of memory (a failed FMI call raised above)
            raise MemoryError("fmukf compiled core: out of memory")
        return out

    def record_smoothing(self, address: int | None) -> None:
        """Let ``fe_run`` write the smoother's record (``fe_model.smooth_rec`` in engine.h)
        to rows at ``address`` (C-contiguous float64, ``2 n + 2 n^2`` a row, like its other
        outputs), or stop it (None)."""
        self._m.smooth_rec = ctypes.cast(address, _dp) if address else None

    def rts_backward(self, sqrt_form: bool, means: np.ndarray, covs: np.ndarray,
                     links: np.ndarray, next_link: np.ndarray | None, ms: np.ndarray,
                     Ps: np.ndarray, sm: np.ndarray, ssd: np.ndarray,
                     scov: np.ndarray | None) -> bool:
        """``fe_rts_backward`` (smoother.c) over C-contiguous float64 arrays: the RTS
        backward pass over a block of the record, ``ms`` / ``Ps`` carried in and out;
        False where a square-root step lost definiteness."""
        n, K = ms.shape[0], means.shape[0]
        rc = self._lib.fe_rts_backward(int(sqrt_form), n, K, _ptr(means), _ptr(covs),
                                       _ptr(links),
                                       None if next_link is None else _ptr(next_link),
                                       _ptr(ms), _ptr(Ps), _ptr(sm), _ptr(ssd),
                                       None if scov is None else _ptr(scov))
        if rc == 3:   # FE_NOMEM
            raise MemoryError("fmukf compiled core: out of memory")
        return rc == 0

    def follow(self, x: np.ndarray, u: np.ndarray, t0: float, t1: float) -> bool:
        """``fe_follow``: the reference FMU state advanced along ``x`` (the filter's vector:
        plant states, then the unconstrained parameters of an augmented model, whose values
        are put in force first) from ``t0`` to ``t1``; ``False`` (nothing changed): an
        interval for the Python path (see ``events.c``)."""
        k = self._keep
        xin = k.setdefault("follow_x", np.zeros(self._model.nx + self._np))
        uin = k.setdefault("follow_u", np.zeros(max(self._model.nu, 1)))
        x1 = k.setdefault("follow_x1", np.zeros(self._model.nx + self._np))
        xin[:] = x
        uin[:u.shape[0]] = u
        return self._done(self._call(self._lib.fe_follow, _ptr(xin), _ptr(uin), float(t0),
                                     float(t1), _ptr(x1)))

    @property
    def event_cause(self) -> str | None:
        """Why the last call ended with an event the core left to the Python path
        (:data:`EVENT_CAUSES`), or None."""
        if self._m.err_kind != FE_EVENT:
            return None
        return EVENT_CAUSES.get(self._m.event_cause, "an event")

    def run(self, *args) -> int:
        """``fe_run``: the first row not done (a failed FMI call raises)."""
        k = self._call(self._lib.fe_run, *args)
        self._done(self._m.err_kind)
        return k

    def run_args(self):
        """A zeroed :class:`~fmukf.engine.run_args.FeRunArgs` for :meth:`run_packed`."""
        from fmukf.engine.run_args import FeRunArgs

        return FeRunArgs()

    def run_packed(self, args_ref) -> int:
        """``fe_run_packed`` on ``args_ref`` (``ctypes.byref`` of a filled
        :meth:`run_args`): the first row not done, or -1 where ``check`` refused the rows'
        inputs or measurements (nothing ran); a failed FMI call raises."""
        fn = self._packed
        if fn is None:
            fn = self._packed = self._lib.fe_run_packed
            fn.argtypes = [c_void_p, c_void_p]
            fn.restype = c_int
        m = self._m
        if self._np or m.events:
            k = self._call(fn, args_ref)
            self._done(m.err_kind)
            return k
        k = fn(self._ref, args_ref)
        if m.err_kind or m.n_restores:
            self._done(m.err_kind)
        else:   # what _done does after a call that ran, for the online step's one row
            inst = self._inst
            inst.n_calls += m.n_calls
            m.n_calls = 0
            inst.time = m.t_now
        return k

    _packed = None

    def packed_runner(self, args_ref, owner, lower_ptr: int, upper_ptr: int,
                      has_bounds: bool):
        """A callable running ``fe_run_packed`` on ``args_ref`` for ``owner`` (its bounds as
        for :meth:`use_bounds`): what :meth:`run_packed` returns, or -2 once the model's
        instance is gone (:attr:`live`; nothing run). Made once per owner and kind of
        call, so that the online step pays for one look-up, the C call and the count of
        FMI calls; a plant with events or estimated parameters takes :meth:`run_packed`."""
        if self._np or self._m.events or not hasattr(self, "_crumb_cells"):
            def run_checked() -> int:
                if not self.live:
                    return -2
                self.use_bounds(owner, lower_ptr, upper_ptr, has_bounds)
                return self.run_packed(args_ref)
            return run_checked
        # a binding of its own without argtypes: ctypes then passes the two byref objects
        # as they are, about half the cost of converting them
        fn = self._lib["fe_run_packed"]
        fn.restype = c_int
        m, mref, inst, model, done = self._m, self._ref, self._inst, self._model, self._done
        use_bounds = self.use_bounds

        def run() -> int:
            if model._inst is not inst:
                return -2
            if self._owner is not owner:
                use_bounds(owner, lower_ptr, upper_ptr, has_bounds)
            k = fn(mref, args_ref)
            if m.err_kind:   # (no events: no FMU state restored)
                done(m.err_kind)
            else:   # what _done does after a call that ran
                inst.n_calls += m.n_calls
                m.n_calls = 0
                inst._time = m.t_now   # (the core wrote the breadcrumb's time as it set it)
            return k
        return run

    # ---- outcome -------------------------------------------------------------------------
    @staticmethod
    def _non_finite(inst, m) -> None:
        """Raise the :class:`~fmukf.errors.NonFiniteValueError` the core recorded."""
        function = {2: inst._der_name, 4: "GetFloat64" if inst.fmi3 else "GetReal",
                    5: "GetDirectionalDerivative"}.get(m.err_fn, "call")
        inst.check_finite(function, np.array([m.err_value]), [m.err_ref])

    def _done(self, rc: int) -> bool:
        """True when the step ran; False when it must be rerun in Python; raises a failed FMI call."""
        m, inst = self._m, self._inst
        if self._np:
            self._sync_out()
        inst.n_calls += m.n_calls
        m.n_calls = 0
        if m.n_restores:
            self._model.n_state_restores += m.n_restores
            m.n_restores = 0
        if m.events and rc == FE_OK:
            self._model.last_event_times = tuple(
                self._keep["event_times"][:m.n_last_events].tolist())
        inst.time = m.t_now
        if rc == FE_OK:
            return True
        if rc == FE_FMI:
            inst.n_calls -= 1  # _check counts the failed call again
            if m.err_fn not in (3, 6, 7, 8):  # inputs or parameters: no state of this call set
                inst.x_view[:] = self._keep["err_state"][:m.nx]  # the last states set
            inst.time = m.err_time
            base = inst.member
            inst.member = None if m.err_member < 0 else m.err_member
            try:
                if m.err_status == FE_NON_FINITE:
                    inst.n_calls += 1
                    self._non_finite(inst, m)
                inst._check(self._names[m.err_fn], m.err_status)
            finally:
                inst.member = base
        if rc == FE_NOMEM:
            raise MemoryError("fmukf compiled core: out of memory")
        return False


def refusal(model) -> str | None:
    """Why the core does not apply to ``model``, in one phrase (``None``: it applies).

    It applies to a Model Exchange plant with continuous states and an explicit
    Runge-Kutta integrator, while the core is enabled and builds; a plant with events
    or discrete state also needs a working FMU state (``canGetAndSetFMUstate``, probed
    at load), from which each batch member starts.
    """
    from fmukf.integrators.explicit import ExplicitRungeKutta

    inst = getattr(model, "_inst", None)
    if not engine.enabled():
        return "the compiled core is turned off (FMUKF_ENGINE=off)"
    if inst is None:
        return "the model has no live FMU instance"
    if inst.interface != "me":
        return "the plant runs as Co-Simulation (the core integrates Model Exchange FMUs)"
    if model.nx == 0:
        return "the FMU has no continuous states"
    integ = model.integrator
    if (not isinstance(integ, ExplicitRungeKutta)
            or type(integ)._step is not ExplicitRungeKutta._step):
        return (f"the integrator {integ.name!r} is not a fixed-step explicit Runge-Kutta "
                f"method (the core runs euler, rk2, rk3, rk4 and explicit tableaus)")
    if model.has_discrete_state and model._snapshot is None:
        return ("the FMU has events or discrete state but no working FMU state "
                "(canGetAndSetFMUstate), so batch members cannot start from the "
                "reference state")
    if engine.library() is None:
        return f"the compiled core could not be built ({engine.unavailable_reason()})"
    return None


def kernel_for(model) -> FmuKernel | None:
    """The core bound to ``model`` where it applies (see :func:`refusal`), else ``None``."""
    inst = getattr(model, "_inst", None)
    k = getattr(model, "_engine_kernel", None)
    if k is not None and inst is not None and k._inst is inst and engine.enabled():
        return k
    if refusal(model) is not None:
        return None
    k = FmuKernel(engine.library(), model)
    model._engine_kernel = k
    return k


def parameter_kernel(model) -> FmuKernel | None:
    """The core on a :class:`~fmukf.models.parameters.ParameterAugmentedModel`, else ``None``.

    It applies where it applies to the base model (:func:`kernel_for`) and the estimated
    parameters are all tunable (written in event mode; on a plant with events each member
    restored from the reference FMU state gets its values written again); a fixed one needs
    the instance re-initialized per value, which stays on the Python path.
    """
    if parameter_refusal(model) is not None:
        return None
    base = model.base
    k = getattr(model, "_engine_kernel", None)
    if k is not None and k._inst is base._inst:
        return k
    k = FmuKernel(engine.library(), base, augmented=model)
    model._engine_kernel = k
    return k


def parameter_refusal(model) -> str | None:
    """Why the core does not apply to the parameter-augmented ``model`` (``None``: it does)."""
    base = model.base
    compiled = getattr(base, "compiled_kernel", None)
    if compiled is None:
        return "the plant is not an FMU in Model Exchange"
    if compiled() is None:
        return refusal(base)
    if getattr(base, "_fixed_route", True):
        return ("an estimated parameter is fixed (variability=\"fixed\"): the core writes "
                "only tunable ones")
    return None
