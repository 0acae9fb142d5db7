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

import logging
import math
import warnings
from typing import Literal, Mapping, Sequence

import numpy as np

from fmukf.errors import FMUError
from fmukf.fmu.archive import FmuArchive
from fmukf.fmu.description import FmuDescription, Variable
from fmukf.fmu.instance import FmuInstance
from fmukf.fmu.selection import check_parameters, select_variables
from fmukf.fmu.probe import FmuCapabilityWarning
from fmukf.models.base import Model
from fmukf.models.named_parameters import theta_groups

logger = logging.getLogger(__name__)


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
        self._overrides = overrides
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

    # ---- estimated parameters (fmukf.models.parameters) ---------------------------------
    _estimated: tuple[Variable, ...] = ()
    _parameters_in_force: np.ndarray | None = None

    def estimate_parameters(self, names: Sequence[str]) -> str:
        """Declare the real parameters ``names`` as estimated: from now on
        :meth:`set_parameters` puts values of them in force and :meth:`propagate_with` /
        :meth:`output_with` run each batch member with its own values. Returns how
        the values reach the FMU (one line, also what :meth:`parameter_route` says);
        raises :class:`FMUError` naming the parameter where this FMU cannot take them.
        Declaring the same names again (an isolated model's worker wrapping its model for
        each ``Estimator.run``) keeps the declaration and its values and warns no more.
        """
        if self._estimated and tuple(names) == tuple(v.name for v in self._estimated):
            return self._route
        d = self.description
        by_name = {v.name: v for v in d.parameters}
        chosen = []
        for name in names:
            v = by_name.get(name)
            if v is None or not v.is_real:
                valid = ", ".join(p.name for p in d.parameters if p.is_real) or "none"
                raise FMUError(f"{d.path.name} has no real parameter named {name!r} to "
                               f"estimate; its real parameters: {valid}")
            if v.variability not in ("fixed", "tunable"):
                raise FMUError(f"{d.path.name}: parameter {name!r} has variability "
                               f"{v.variability!r}; only fixed and tunable parameters can "
                               f"be estimated")
            chosen.append(v)
        if len(set(names)) != len(names):
            raise FMUError(f"estimated parameters of {d.path.name} listed twice: {list(names)}")
        self._estimated = tuple(chosen)
        self._parameter_access = self._inst.make_real_access(
            [v.value_reference for v in chosen])
        self._parameters_in_force = self._parameter_access.get()
        self.n_parameter_writes = 0
        self._written = (np.full(len(chosen), np.inf), np.full(len(chosen), -np.inf))
        fixed = tuple(v for v in chosen if v.variability == "fixed")
        self._route = self._parameter_route(fixed)
        self.route_warned = bool(fixed)
        if fixed:   # a costly fallback: said like the other capability fallbacks
            warnings.warn(self._route, FmuCapabilityWarning, stacklevel=3)
        else:
            logger.info(self._route)
        return self._route

    route_warned = False
    """Whether :meth:`estimate_parameters` said its route as a
    :class:`~fmukf.fmu.probe.FmuCapabilityWarning` (a fixed parameter's costly route; a
    tunable one's goes to the log), so that a caller need not print it again."""

    def parameter_route(self) -> str:
        """How the estimated parameters reach the FMU (see :meth:`estimate_parameters`)."""
        return getattr(self, "_route", "no parameters are estimated")

    def _parameter_route(self, fixed: tuple[Variable, ...]) -> str:
        """Check that the backend can set the estimated parameters; one line saying how."""
        raise FMUError(f"{self.description.path.name}: this backend cannot estimate "
                       f"parameters")

    def _write_parameters(self) -> None:
        """The one place where estimated parameter values go into the FMU. Each write
        is counted, and the smallest and largest value written is kept per parameter
        (:attr:`parameter_range_written`, for checks that the bounds held)."""
        values = self._parameters_in_force
        self._parameter_access.set(values)
        self.n_parameter_writes += 1
        lo, hi = self._written
        np.minimum(lo, values, out=lo)
        np.maximum(hi, values, out=hi)

    @property
    def parameter_range_written(self) -> tuple[np.ndarray, np.ndarray]:
        """``(lowest, highest)`` value written into the FMU per estimated parameter."""
        return self._written[0].copy(), self._written[1].copy()

    def set_parameters(self, values) -> None:
        """Put the estimated parameters' ``values`` (declaration order) in force for the
        following calls (written into the FMU as :meth:`estimate_parameters` said)."""
        if not self._estimated:
            raise FMUError(f"{self.description.path.name}: no estimated parameters declared "
                           f"(call estimate_parameters first)")
        values = np.asarray(values, dtype=float).reshape(len(self._estimated))
        if not np.isfinite(values).all():
            bad = [v.name for v, x in zip(self._estimated, values) if not math.isfinite(x)]
            raise FMUError(f"{self.description.path.name}: estimated parameter(s) {bad} "
                           f"would be set to {values.tolist()}, not finite")
        if np.array_equal(values, self._parameters_in_force):
            return
        self._parameters_in_force = values.copy()
        self._apply_parameters()

    def _apply_parameters(self) -> None:
        """Write the parameters in force now, in a state where the FMU accepts them."""
        self._write_parameters()

    def propagate_with(self, X: np.ndarray, theta: np.ndarray, u, t0: float, t1: float
                       ) -> np.ndarray:
        """:meth:`propagate` of each row of ``X`` with the estimated parameters at the same
        row of ``theta`` ``(N, np)``: the rows are grouped by their parameter values, and
        each group is one batch with its values in force."""
        return self._grouped(X, theta, lambda Xg: self.propagate(Xg, u, t0, t1), self.nx)

    def output_with(self, X: np.ndarray, theta: np.ndarray, u, t: float) -> np.ndarray:
        """:meth:`output` of each row of ``X`` with its own row of ``theta``."""
        return self._grouped(X, theta, lambda Xg: self.output(Xg, u, t), self.ny)

    def _grouped(self, X, theta, fun, width: int) -> np.ndarray:
        X, values, which = theta_groups(X, theta, len(self._estimated))
        out = np.empty((X.shape[0], width))
        # the group holding the values in force first: no write for it
        order = sorted(range(values.shape[0]),
                       key=lambda g: not np.array_equal(values[g], self._parameters_in_force))
        for g in order:
            rows = which == g
            self.set_parameters(values[g])
            out[rows] = fun(X[rows])
        return out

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
        kernel = getattr(self, "_engine_kernel", None)
        if kernel is not None and hasattr(kernel, "release_threads"):
            kernel.release_threads()   # the core's extra instances (threads = N) first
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
