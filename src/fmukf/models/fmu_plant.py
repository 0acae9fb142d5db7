"""What the Model Exchange and Co-Simulation plants share: one initialized FMU instance.

Both open the FMU the same way: check it has continuous states, choose the
inputs and outputs by name, check the parameter overrides, extract it once,
instantiate it, set the overrides, and run initialization. Both read the
states' nominals and bounds from the description and free the instance, its
saved FMU states and its extracted files on :meth:`FmuPlant.close`; a model used
after that raises :class:`~fmukf.errors.FMUError` ("... is closed"), never a
native call on the freed instance.
"""

from __future__ import annotations

from typing import Literal, Mapping, Sequence

import numpy as np

from fmukf.errors import FMUError
from fmukf.fmu.archive import FmuArchive
from fmukf.fmu.description import FmuDescription
from fmukf.fmu.instance import FmuInstance
from fmukf.fmu.selection import check_parameters, select_variables
from fmukf.models.base import Model


class _ClosedInstance:
    """What a closed plant holds instead of its instance: any use raises the freed
    instance's "is closed" error; ``n_calls`` stays readable. (A new object, so that
    the compiled core, bound to the old instance, sees it is gone.)"""

    def __init__(self, inst: FmuInstance):
        self.__dict__.update(_error=inst.closed_error, n_calls=inst.n_calls)

    def __getattr__(self, name):
        raise self._error()

    def __setattr__(self, name, value):
        raise self._error()


class FmuPlant(Model):
    """Base of :class:`~fmukf.models.fmu_me.FmuMEModel` and
    :class:`~fmukf.models.fmu_cs.FmuCSModel`: one FMU instance, variables by name.

    A subclass checks the capabilities it needs, then calls :meth:`_open`, which
    leaves the instance initialized (FMI: after ``ExitInitializationMode``).
    ``n_fmu_calls`` counts FMI calls, ``n_state_restores`` FMU-state restores.
    """

    description: FmuDescription
    _inst: FmuInstance | None = None
    _archive: FmuArchive | None = None

    def _open(self, d: FmuDescription, interface: Literal["me", "cs"], *,
              parameters: Mapping[str, object] | None, inputs: Sequence[str] | None,
              outputs: Sequence[str] | None, start_time: float) -> FmuInstance:
        """Instantiate and initialize ``d`` with the parameter overrides; return the instance."""
        if not d.states:
            raise FMUError(f"{d.path.name} has no continuous states (ModelStructure lists no "
                           f"derivatives): there is no state to estimate")
        self.description = d
        self._inputs = select_variables(d, inputs, "input")
        self._outputs = select_variables(d, outputs, "output")
        overrides = check_parameters(d, parameters)
        self.state_names = d.state_names
        self.input_names = tuple(v.name for v in self._inputs)
        self.output_names = tuple(v.name for v in self._outputs)
        self.start_time = float(start_time)
        self.n_state_restores = 0
        self._archive = FmuArchive(d.path)
        try:
            inst = FmuInstance(d, self._archive, interface)
            self._inst = inst
            for var, value in overrides:
                inst.set_variable(var, value)
            inst.setup(self.start_time)
            inst.exit_initialization()
        except BaseException:
            self.close()
            raise
        self._u_access = inst.make_real_access([v.value_reference for v in self._inputs])
        self._y_access = inst.make_real_access([v.value_reference for v in self._outputs])
        return inst

    @staticmethod
    def _empty_interval(X: np.ndarray, t0: float, t1: float) -> np.ndarray:
        """``X`` unchanged for ``t1 == t0``; ``ValueError`` for ``t1 < t0``."""
        if t1 < t0:
            raise ValueError(f"t1 must not be before t0, got t0 = {t0!r}, t1 = {t1!r}")
        return X.copy()

    # ---- metadata ---------------------------------------------------------------------
    @property
    def n_fmu_calls(self) -> int:
        return self._inst.n_calls

    @property
    def state_nominals(self) -> np.ndarray:
        return np.array([abs(v.nominal) if v.nominal else 1.0 for v in self.description.states])

    @property
    def state_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        states = self.description.states
        lo = np.array([-np.inf if v.min is None else v.min for v in states])
        hi = np.array([np.inf if v.max is None else v.max for v in states])
        return lo, hi

    # ---- lifetime ---------------------------------------------------------------------
    def _free_saved_states(self, inst: FmuInstance) -> None:
        """Free the FMU states a subclass keeps (hook for :meth:`close`)."""

    def close(self) -> None:
        """Free the saved FMU states, the instance and the extracted files (idempotent)."""
        inst = self._inst
        if isinstance(inst, FmuInstance):
            self._free_saved_states(inst)
            inst.free()
            self._inst = _ClosedInstance(inst)
        if self._archive is not None:
            self._archive.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()
