"""Declared and working: probe an FMU's optional capabilities on a live instance.

An FMU's capability flags are claims. Exporting tools set them by template, and
real FMUs declare ``providesDirectionalDerivative="true"`` and then answer
``fmi2GetDirectionalDerivative`` with ``fmi2Error``, or return derivatives that
disagree with their own equations, or declare ``canGetAndSetFMUstate`` and fail
in ``fmi2GetFMUstate``. fmukf uses a capability only where it is declared AND
a probe at load time works:

* directional derivatives: ``d der(x) / d x`` (and ``d y / d x`` of the chosen
  outputs) at the initialized point must come back with status OK and agree
  with central differences of ``GetDerivatives`` / ``GetReal``;
* FMU state: one ``GetFMUstate`` / ``SetFMUstate`` round trip must succeed.

Where a probe fails, the caller falls back (finite differences on the batched
right-hand side; no snapshot) and says why in one :class:`FmuCapabilityWarning`.
"""

from __future__ import annotations

from ctypes import c_void_p
from typing import Sequence

import numpy as np

from fmukf.errors import FMICallError
from fmukf.fmu.instance import FmuInstance

#: Largest scaled difference between directional derivatives and central differences
#: that still counts as agreement (see :func:`directional_disagreement`).
DIRECTIONAL_TOLERANCE = 1e-5


class FmuCapabilityWarning(UserWarning):
    """An optional capability the FMU declares does not work; fmukf uses a fallback."""


def _central_jacobian(fun, x: np.ndarray, scale: np.ndarray) -> np.ndarray:
    """``d fun / d x`` by central differences, step ``eps^(1/3) * scale`` (N & W eq. 8.8)."""
    h = (np.finfo(float).eps ** (1.0 / 3.0)) * scale
    h = (x + h) - x
    cols = []
    for j in range(x.shape[0]):
        e = np.zeros_like(x)
        e[j] = h[j]
        cols.append((fun(x + e) - fun(x - e)) / (2.0 * h[j]))
    return np.column_stack(cols) if cols else np.empty((0, 0))


def directional_disagreement(J: np.ndarray, J_fd: np.ndarray, scale: np.ndarray) -> float:
    """Largest entry of ``|J - J_fd| diag(scale)``, each row divided by the row's size
    ``max_j |J_fd_ij| scale_j`` (1 where that is 0): the error of each unknown's
    linear change over a state change of one ``scale``, relative to that change."""
    A = np.abs(J - J_fd) * scale
    row = np.max(np.abs(J_fd) * scale, axis=1, initial=0.0)
    row = np.where(row > 0, row, 1.0)
    return float(np.max(A / row[:, None], initial=0.0))


def probe_directional(inst: FmuInstance, x: np.ndarray, scale: np.ndarray,
                      output_refs: Sequence[int]) -> str | None:
    """``None`` if directional derivatives work at ``(inst.time, x)``; else why not.

    The instance must be in continuous-time mode with the inputs set; its
    continuous states are ``x`` again afterwards.
    """
    fn = "fmi3GetDirectionalDerivative" if inst.fmi3 else "fmi2GetDirectionalDerivative"
    nx = x.shape[0]
    out = np.empty((1, nx))

    def rhs(xx):
        inst.derivatives_batch(np.ascontiguousarray(xx[None, :]), out)
        return out[0].copy()

    outputs = inst.make_real_access(output_refs)

    def outs(xx):
        inst.set_continuous_states(xx)
        return outputs.get()

    try:
        inst.set_continuous_states(x)
        try:
            J = inst.state_jacobian()
            H = inst.directional_jacobian(list(output_refs), _state_refs(inst)) \
                if len(output_refs) else np.empty((0, nx))
        except FMICallError as exc:
            return f"{fn} returned status {exc.status}"
        try:
            J_fd = _central_jacobian(rhs, x, scale)
            H_fd = _central_jacobian(outs, x, scale) if len(output_refs) else np.empty((0, nx))
        except FMICallError as exc:
            return (f"they cannot be checked against finite differences at the initial point "
                    f"({exc.function} returned status {exc.status} at a perturbed state)")
    finally:
        inst.set_continuous_states(x)
    for what, A, A_fd in (("state derivatives", J, J_fd), ("outputs", H, H_fd)):
        if A.size and not np.all(np.isfinite(A)):
            return f"{fn} returned non-finite values for the {what}"
        if A.size:
            err = directional_disagreement(A, A_fd, scale)
            if not err <= DIRECTIONAL_TOLERANCE:
                return (f"{fn} disagrees with finite differences at the initial point "
                        f"(scaled difference {err:.2g} in the {what})")
    return None


def _state_refs(inst: FmuInstance) -> list[int]:
    return [v.value_reference for v in inst.description.states]


def probe_fmu_state(inst: FmuInstance) -> tuple[c_void_p | None, str | None]:
    """``(snapshot, None)`` if an FMU state round trip works, else ``(None, why not)``.

    The snapshot (of the instance as it is now) belongs to the caller.
    """
    state = c_void_p()
    try:
        inst.get_fmu_state(state)
        inst.set_fmu_state(state)
    except FMICallError as exc:
        try:
            inst.free_fmu_state(state)
        except FMICallError:
            pass
        return None, f"{exc.function} returned status {exc.status}"
    return state, None
