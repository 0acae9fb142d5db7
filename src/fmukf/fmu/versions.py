"""What differs between FMI 2 and FMI 3 for a live instance: function names, binding, instantiation.

FMPy loads the shared library and declares the C signatures
(:class:`fmpy.fmi2.FMU2Model`, :class:`~fmpy.fmi2.FMU2Slave`,
:class:`fmpy.fmi3.FMU3Model`, :class:`~fmpy.fmi3.FMU3Slave`): :func:`bind` picks the
class. :data:`FMI2` and :data:`FMI3` name the C functions whose names differ between
the versions beyond their prefix; :func:`instantiate` makes the instance with the
version's arguments and callbacks.
"""

from __future__ import annotations

import os
from ctypes import byref, c_uint32, c_void_p
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Literal

from fmukf.errors import FMUError
from fmukf.fmu.description import FmuDescription
from fmukf.fmu.logger import fmi2_logger

__all__ = ["FMI2", "FMI3", "FmiFunctions", "Interface", "bind", "instantiate"]

Interface = Literal["me", "cs"]


@dataclass(frozen=True)
class FmiFunctions:
    """The names of one FMI version's C functions (where they differ beyond the prefix)."""

    prefix: str
    get_derivatives: str
    get_real: str
    set_real: str
    get_fmu_state: str
    set_fmu_state: str
    free_fmu_state: str
    serialized_fmu_state_size: str
    serialize_fmu_state: str
    deserialize_fmu_state: str


FMI2 = FmiFunctions("fmi2", "fmi2GetDerivatives", "fmi2GetReal", "fmi2SetReal",
                    "fmi2GetFMUstate", "fmi2SetFMUstate", "fmi2FreeFMUstate",
                    "fmi2SerializedFMUstateSize", "fmi2SerializeFMUstate",
                    "fmi2DeSerializeFMUstate")
FMI3 = FmiFunctions("fmi3", "fmi3GetContinuousStateDerivatives", "fmi3GetFloat64",
                    "fmi3SetFloat64", "fmi3GetFMUState", "fmi3SetFMUState", "fmi3FreeFMUState",
                    "fmi3SerializedFMUStateSize", "fmi3SerializeFMUState",
                    "fmi3DeserializeFMUState")


def bind(d: FmuDescription, interface: Interface, directory: Path, identifier: str,
         library: Path, instance_name: str | None):
    """FMPy's binding of the FMU's shared library ``library`` (not yet instantiated)."""
    kwargs = dict(guid=d.instantiation_token, modelIdentifier=identifier,
                  unzipDirectory=str(directory), instanceName=instance_name or identifier)
    cwd = os.getcwd()  # FMPy leaves the process in the binary's folder when dlopen fails
    try:
        if d.fmi_version == "3.0":
            from fmpy.fmi3 import FMU3Model, FMU3Slave
            cls = FMU3Model if interface == "me" else FMU3Slave
        else:
            from fmpy.fmi2 import FMU2Model, FMU2Slave
            cls = FMU2Model if interface == "me" else FMU2Slave
            kwargs["libraryPath"] = str(library)
        return cls(**kwargs)
    except AttributeError as exc:
        raise FMUError(f"{d.path}: the binary {library} lacks an FMI function: {exc}") from exc
    except Exception as exc:  # dlopen's OSError, which FMPy raises as a bare Exception
        why = str(exc.__context__ or exc).replace(f"{library}: ", "")
        raise FMUError(f"{d.path}: cannot load its binary {library.relative_to(directory)} "
                       f"({why}): a damaged binary, or one for another platform") from exc
    finally:
        os.chdir(cwd)


def instantiate(binding, d: FmuDescription, interface: Interface, enter: Callable[[str], None],
                log_key: int, fmi3_logger: Callable) -> tuple[Any, tuple]:
    """``(component, callbacks)``: the instance made by ``binding``'s instantiate function
    (NULL where the FMU refused) and the callbacks to keep alive as long as it lives.

    ``enter(function)`` marks the call in the breadcrumb before it is made. FMI 2
    messages reach the log registered under ``log_key`` (:mod:`fmukf.fmu.logger`), FMI 3
    ones go to ``fmi3_logger(env, status, category, message)``.
    """
    functions = binding._functions
    name = binding.instanceName.encode()
    token = (d.instantiation_token or "").encode()
    if d.fmi_version == "3.0":
        from fmpy.fmi3 import fmi3IntermediateUpdateCallback, fmi3LogMessageCallback
        log_cb = fmi3LogMessageCallback(fmi3_logger)
        resources = (str(Path(binding.unzipDirectory, "resources")) + "/").encode()
        if interface == "me":
            enter("fmi3InstantiateModelExchange")
            c = functions["fmi3InstantiateModelExchange"](
                name, token, resources, False, False, None, log_cb)
            return c, (log_cb,)
        iu_cb = fmi3IntermediateUpdateCallback()
        enter("fmi3InstantiateCoSimulation")
        c = functions["fmi3InstantiateCoSimulation"](
            name, token, resources, False, False, False, False,
            (c_uint32 * 0)(), 0, None, log_cb, iu_cb)
        return c, (log_cb, iu_cb)
    from fmpy import calloc, free
    from fmpy.fmi2 import (
        fmi2CallbackAllocateMemoryTYPE,
        fmi2CallbackFreeMemoryTYPE,
        fmi2CallbackFunctions,
    )
    cb = fmi2CallbackFunctions()
    cb.logger = fmi2_logger()
    cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
    cb.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
    cb.componentEnvironment = c_void_p(log_key)
    resources = Path(binding.unzipDirectory, "resources").as_uri().encode()
    kind = 0 if interface == "me" else 1
    enter("fmi2Instantiate")
    c = functions["fmi2Instantiate"](name, kind, token, resources, byref(cb), False, False)
    return c, (cb,)
