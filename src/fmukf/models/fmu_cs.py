"""A Co-Simulation FMU as a discrete-time plant: the FMU's own solver (integrator ``"fmu"``).

Two ways to start a step from a state ``x`` at ``t0``:

* **FMU state** (default). A Co-Simulation FMU cannot be told its states by
  standard means, but it can be rolled back to a saved FMU state
  (``fmi2SetFMUstate`` / ``fmi3SetFMUState``). Every state this model returns is
  remembered together with the FMU state that produced it, so a propagation from
  that exact ``(t0, x)`` restores it and calls ``doStep``. States the FMU never
  produced (sigma points, finite-difference perturbations) cannot be reached and
  raise :class:`~fmukf.errors.FMUError`; this mode serves simulation.
* **Written states** (``write_states=True``, opt-in). Some tools' FMUs (Dymola's)
  accept continuous states written with ``SetReal`` at a communication point.
  The FMU is rolled back to the FMU state of ``t0`` (when it supports FMU state),
  the states are written and every one is read back; a state that did not take
  the written value raises :class:`~fmukf.errors.FMUError` naming it.

FMU state is used only where declared and a get/set round trip works at load
(:func:`fmukf.fmu.probe.probe_fmu_state`). Without it the plain mode still
continues the FMU's own trajectory (simulation), and ``write_states`` is refused
at load, saying what would work.
"""

from __future__ import annotations

import collections
import warnings
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from fmukf.errors import FMICallError, FMUError
from fmukf.fmu.description import FmuDescription, read_description
from fmukf.fmu.probe import FmuCapabilityWarning, probe_fmu_state
from fmukf.models.fmu_plant import FmuPlant


class FmuCSModel(FmuPlant):
    """Co-Simulation FMU ``x1 = f(x0, u, t0, t1)`` by ``doStep``, ``y = h(x, u, t)``.

    Parameters
    ----------
    fmu:
        Path of the ``.fmu``, or its :class:`~fmukf.fmu.FmuDescription`.
    write_states:
        Write the states with ``SetReal`` at each communication point (opt-in,
        for FMUs that accept it) instead of restoring remembered FMU states.
    step:
        Communication step: ``[t0, t1]`` is split into equal ``doStep`` calls no
        longer than ``step`` (``None``: one call).
    parameters, inputs, outputs, start_time:
        As for :class:`~fmukf.models.fmu_me.FmuMEModel`.
    cache_size:
        How many ``(t, x) -> FMU state`` pairs are remembered.
    readback_rtol:
        Relative tolerance of the read-back check of written states.
    """

    integrator_name = "fmu"

    def __init__(self, fmu: str | Path | FmuDescription, *, write_states: bool = False,
                 step: float | None = None, parameters: Mapping[str, object] | None = None,
                 inputs: Sequence[str] | None = None, outputs: Sequence[str] | None = None,
                 start_time: float = 0.0, cache_size: int = 256, readback_rtol: float = 1e-12):
        d = fmu if isinstance(fmu, FmuDescription) else read_description(fmu)
        caps = d.cs_capabilities
        if caps is None:
            raise FMUError(f"{d.path.name} does not provide Co-Simulation; use mode='me'")
        if step is not None and not step > 0:
            raise ValueError(f"step must be positive or None, got {step!r}")
        self.write_states = bool(write_states)
        self.step = step
        self.readback_rtol = float(readback_rtol)
        self.cache_size = int(cache_size)
        self._cache: collections.OrderedDict = collections.OrderedDict()
        inst = self._open(d, "cs", parameters=parameters, inputs=inputs, outputs=outputs,
                          start_time=start_time)
        try:
            self._can_restore, why = self._probe_fmu_state(caps)
            if self.write_states and not self._can_restore:
                raise FMUError(
                    f"{d.path.name} is Co-Simulation without a working FMU state ({why}): a "
                    f"filter restarts every sigma point or finite-difference perturbation from "
                    f"the same time, which such an FMU cannot do. What would work: a Model "
                    f"Exchange export of the model (mode='me'), or a Co-Simulation export that "
                    f"can get and set its FMU state (canGetAndSetFMUstate=\"true\") and accepts "
                    f"states written at communication points (mode='cs-set-states'). "
                    f"`fmukf simulate` runs it as it is")
        except BaseException:
            self.close()
            raise
        self._x_access = inst.make_real_access([v.value_reference for v in d.states])
        self.initial_state = self._x_access.get()
        if self._can_restore:
            self._remember(self.start_time, self.initial_state)

    def compiled_refusal(self) -> str | None:
        return ("the plant runs as Co-Simulation (mode='cs'); the compiled core integrates "
                "Model Exchange FMUs")

    def _probe_fmu_state(self, caps) -> tuple[bool, str]:
        """``(works, why not)``: FMU state used only where declared and a round trip works."""
        if not caps.can_get_and_set_fmu_state:
            return False, "canGetAndSetFMUstate is false"
        state, why = probe_fmu_state(self._inst)
        if why is not None:
            warnings.warn(f"{self.description.path.name}: canGetAndSetFMUstate is declared but "
                          f"{why}; only a continuing simulation from the FMU's own states is "
                          f"possible", FmuCapabilityWarning, stacklevel=4)
            return False, f"canGetAndSetFMUstate is declared but {why}"
        self._inst.free_fmu_state(state)
        return True, ""

    # ---- remembered FMU states ------------------------------------------------------------
    def _key(self, t: float, x: np.ndarray):
        return (float(t), None) if self.write_states else (float(t), np.asarray(x, float).tobytes())

    def _remember(self, t: float, x: np.ndarray) -> None:
        key = self._key(t, x)
        old = self._cache.pop(key, None)
        self._cache[key] = self._inst.get_fmu_state(old)
        while len(self._cache) > self.cache_size:
            _, state = self._cache.popitem(last=False)
            self._inst.free_fmu_state(state)

    def _go_to(self, t0: float, x: np.ndarray) -> None:
        """Put the instance at ``(t0, x)`` or raise naming why it cannot be."""
        inst = self._inst
        state = self._cache.get(self._key(t0, x))
        if state is not None:
            inst.set_fmu_state(state)
            inst.time = t0
            self.n_state_restores += 1
            if self._estimated:   # the saved FMU state holds the values it was taken with
                self._write_parameters()
        elif not self.write_states and not self._continues(t0, x):
            raise FMUError(
                f"{self.description.path.name} (Co-Simulation, FMU state) cannot be set to "
                f"x = {list(map(float, x))} at t = {t0!r}: only states it produced itself "
                f"can be continued. Use mode='me', or mode='cs-set-states' if the FMU accepts "
                f"written states")
        elif self.write_states and inst.time != t0:
            raise FMUError(
                f"{self.description.path.name}: cannot start a step at t = {t0!r}: the "
                f"instance is at t = {inst.time!r} and "
                + ("no FMU state for that time is remembered" if self._can_restore
                   else "it cannot get/set its FMU state to go back"))
        if self.write_states:
            self._write_states(t0, x)

    def _continues(self, t0: float, x: np.ndarray) -> bool:
        """True if the instance is at ``(t0, x)`` already (a simulation continuing)."""
        return (not self._can_restore and self._inst.time == t0
                and np.array_equal(self._x_access.get(), x))

    def _write_states(self, t0: float, x: np.ndarray) -> None:
        names = self.state_names
        try:
            self._x_access.set(x)
        except FMICallError as exc:
            raise FMUError(f"{self.description.path.name} refused the states written at "
                           f"t = {t0!r} ({', '.join(names)}): {exc}") from exc
        back = self._x_access.get()
        tol = self.readback_rtol * np.maximum(np.abs(x), 1e-300)
        bad = np.flatnonzero(~(np.abs(back - x) <= tol))
        if bad.size:
            detail = ", ".join(f"{names[i]} (wrote {float(x[i])!r}, read back {float(back[i])!r})"
                               for i in bad)
            raise FMUError(f"{self.description.path.name} ignored the states written at "
                           f"t = {t0!r}: {detail}. It does not accept states set at "
                           f"communication points; use mode='me' or mode='cs'")

    # ---- estimated parameters ------------------------------------------------------------
    def _parameter_route(self, fixed) -> str:
        """Tunable parameters are written between communication steps (FMI 2.0 sec. 4.2.4,
        FMI 3.0 step mode accept them there), again after every FMU-state restore; fixed
        ones are refused (a re-initialized Co-Simulation instance cannot be rolled back
        to the FMU states a filter restores)."""
        name = self.description.path.name
        if fixed:
            raise FMUError(
                f"{name} (Co-Simulation): cannot estimate the fixed parameter(s) "
                f"{', '.join(v.name for v in fixed)}: a fixed parameter is set only before "
                f"initialization, and a re-initialized instance loses the FMU states the "
                f"filter restores. What would work: the Model Exchange interface "
                f"(mode = \"me\"), or an FMU that declares them variability=\"tunable\"")
        return (f"{name}: estimated tunable parameter(s) "
                f"{', '.join(v.name for v in self._estimated)} are written at the "
                f"communication point, once per distinct value per batch and after each "
                f"FMU-state restore")

    # ---- the contract -------------------------------------------------------------------------
    def _do_steps(self, t0: float, t1: float) -> None:
        n = 1 if self.step is None else max(1, int(np.ceil((t1 - t0) / self.step - 1e-9)))
        grid = t0 + (t1 - t0) / n * np.arange(n + 1)
        grid[-1] = t1
        for k in range(n):
            self._inst.do_step(float(grid[k]), float(grid[k + 1] - grid[k]))
        self._inst.time = t1

    def _propagate_batch(self, X: np.ndarray, u: np.ndarray, t0: float, t1: float) -> np.ndarray:
        if t1 <= t0:
            return self._empty_interval(X, t0, t1)
        inst = self._inst
        out = np.empty_like(X)
        if self.write_states and self._can_restore and inst.time == t0:
            self._remember(t0, X[0])
        try:
            for i in range(X.shape[0]):
                inst.member = i if X.shape[0] > 1 else None
                self._go_to(t0, X[i])
                self._u_access.set(u)
                self._do_steps(t0, t1)
                out[i] = self._x_access.get()
                if self._can_restore and (not self.write_states or i == 0):
                    self._remember(t1, out[i])
        finally:
            inst.member = None
        if self.write_states and self._can_restore and X.shape[0] > 1:
            self._inst.set_fmu_state(self._cache[self._key(t1, out[0])])
            inst.time = t1
        return out

    def _output_batch(self, X: np.ndarray, u: np.ndarray, t: float) -> np.ndarray:
        inst = self._inst
        Y = np.empty((X.shape[0], self.ny))
        if self.write_states and self._can_restore and inst.time == t:
            self._remember(t, X[0])
        try:
            for i in range(X.shape[0]):
                inst.member = i if X.shape[0] > 1 else None
                self._go_to(t, X[i])
                self._u_access.set(u)
                Y[i] = self._y_access.get()
        finally:
            inst.member = None
        return Y

    def _free_saved_states(self, inst) -> None:
        for state in self._cache.values():
            inst.free_fmu_state(state)
        self._cache.clear()
