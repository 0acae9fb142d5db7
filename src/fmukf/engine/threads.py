"""More than one core for :class:`~fmukf.engine.kernel.FmuKernel` (``threads.c``).

``threads = n`` spreads the members of each batch the core propagates (the sigma points
of a UKF step, the finite-difference columns of an EKF step, their outputs) over ``n``
FMU instances, one thread each: the model's own instance on the calling thread and
``n - 1`` extra instances on persistent worker threads. The extra instances are loaded
as the model's own (the same extracted binary, the same parameter overrides, set up at
the same start time, initialized and put in continuous-time mode the same way) once, and
reused; each has its own ``fe_model``, a copy of the kernel's pointing at its instance.
Every member is computed by the same arithmetic as on one thread (only the partition of
the batch changes), so the results are bit for bit those of ``threads = 1``; a chunk that
fails reruns the batch on the model's instance alone, so an error is the one thread's.
"""

from __future__ import annotations

import ctypes
from ctypes import POINTER, c_double, c_int, c_void_p

import numpy as np

_dp = POINTER(c_double)


def check_threads(value, where: str = "threads") -> int:
    """``value`` as a thread count (a whole number >= 1); ``ValueError`` naming ``where``."""
    if isinstance(value, float) and value.is_integer():
        value = int(value)
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
        raise ValueError(f"{where} must be a whole number >= 1 (FMU instances, one thread "
                         f"each), got {value!r}")
    return int(value)


def refusal(kernel, n: int) -> str | None:
    """Why ``n`` threads do not apply to ``kernel``'s plant (one line), ``None``: they do."""
    model = kernel._model
    d = model.description
    caps = d.me_capabilities
    if caps is not None and caps.can_be_instantiated_only_once_per_process:
        return (f"threads = {n} needs {n} instances of {d.path.name}, which declares "
                f"canBeInstantiatedOnlyOncePerProcess")
    if model.has_discrete_state:
        return (f"threads = {n} needs a plant without events or discrete state: the "
                f"members of {d.path.name} start from the reference FMU state, which one "
                f"instance holds")
    if kernel._np or model._estimated:
        return (f"threads = {n} needs a plant without estimated parameters: each member's "
                f"values are written into the one instance that holds them")
    return None


def _declare(lib: ctypes.CDLL) -> None:
    if getattr(lib, "_fmukf_threads_declared", False):
        return
    lib.fe_threads_start.argtypes = [c_void_p, c_int, c_void_p]
    lib.fe_threads_start.restype = c_int
    lib.fe_threads_stop.argtypes = [c_void_p]
    lib.fe_threads_stop.restype = None
    lib._fmukf_threads_declared = True


def _extra_instance(kernel, i: int):
    """One more instance of the kernel's FMU, loaded and initialized as the model's own."""
    from fmukf.fmu.instance import FmuInstance
    from fmukf.isolation import breadcrumb

    model = kernel._model
    d = model.description
    inst = FmuInstance(d, model._archive, "me",
                       instance_name=f"{d.me_model_identifier}_thread{i}")
    try:
        for var, value in model._overrides:
            inst.set_variable(var, value)
        inst.setup(model.start_time)
        inst.exit_initialization()
        inst.event_iteration()
        inst.enter_continuous_time_mode()
    except BaseException:
        inst.free()
        raise
    finally:
        breadcrumb.leave()
    return inst


def _worker_model(kernel, inst, err_state: np.ndarray):
    """The kernel's ``fe_model`` copied for ``inst``: its functions, its error record, no
    scratch of its own yet (each worker's arena is its own)."""
    w = type(kernel._m).from_buffer_copy(kernel._m)
    dll = inst._fmpy.dll
    p = "fmi3" if inst.fmi3 else "fmi2"

    def addr(name: str) -> int:
        return ctypes.cast(dll[name], c_void_p).value

    w.instance = inst._component
    w.set_time = addr(f"{p}SetTime")
    w.set_states = addr(f"{p}SetContinuousStates")
    w.get_der = addr("fmi3GetContinuousStateDerivatives" if inst.fmi3 else "fmi2GetDerivatives")
    w.set_real = addr("fmi3SetFloat64" if inst.fmi3 else "fmi2SetReal")
    w.get_real = addr("fmi3GetFloat64" if inst.fmi3 else "fmi2GetReal")
    w.get_dd = addr(f"{p}GetDirectionalDerivative") if kernel.directional else None
    w.err_state = err_state.ctypes.data_as(_dp)
    w.work, w.work_cap, w.work_used = None, 0, 0
    w.pwork, w.pwork_cap = None, 0
    w.n_calls, w.u_keep, w.pool, w.chunk, w.chunk_base = 0, None, None, 0, 0
    w.err_kind = 0
    return w


def release(kernel) -> None:
    """The workers joined and the extra instances freed (idempotent; the model's close)."""
    if kernel.threads != 1:
        kernel._lib.fe_threads_stop(kernel._ref)
        kernel.threads = 1
    for inst, _ in kernel._keep.pop("thread_instances", []):
        inst.free()


def use_threads(kernel, n: int) -> None:
    """Run ``kernel``'s batches on ``n`` instances (1: the model's own alone); a plant
    they do not apply to raises ``ValueError`` with :func:`refusal`'s reason."""
    n = check_threads(n)
    if n == kernel.threads:
        return
    lib = kernel._lib
    _declare(lib)
    if n == 1:
        lib.fe_threads_stop(kernel._ref)
        kernel.threads = 1
        return
    why = refusal(kernel, n)
    if why is not None:
        raise ValueError(why)
    keep = kernel._keep
    extra = keep.setdefault("thread_instances", [])
    while len(extra) < n - 1:
        inst = _extra_instance(kernel, len(extra) + 1)
        extra.append((inst, np.zeros(max(kernel._model.nx, 1))))
    if kernel._m.nu and not kernel._m.u_keep:
        keep["thread_u"] = np.zeros(kernel._model.nu)
        kernel._m.u_keep = keep["thread_u"].ctypes.data_as(_dp)
    models = (type(kernel._m) * (n - 1))()
    for j, (inst, err_state) in enumerate(extra[:n - 1]):
        models[j] = _worker_model(kernel, inst, err_state)
    lib.fe_threads_stop(kernel._ref)   # the old workers first: they use the old copies
    keep["thread_models"] = models
    if lib.fe_threads_start(kernel._ref, n, ctypes.addressof(models)):
        kernel.threads = 1
        raise MemoryError(f"threads = {n}: the core could not start its worker threads")
    kernel.threads = n
