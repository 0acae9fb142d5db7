"""Fixed-step integration: equal sub-steps that hit ``t1`` exactly, and state events.

Over ``[t0, t1]`` a method with step ``h`` takes ``n = ceil((t1 - t0) / h - 1e-9)``
equal sub-steps of ``(t1 - t0) / n``, so every sample instant is hit exactly and a
step only marginally larger than ``h`` (by rounding) is not split. A ``step_done``
hook is called at each sub-step boundary ``s_k`` (``k >= 1``), or at the located
event time for the sub-step that holds an event.
"""

from __future__ import annotations

import math
from abc import abstractmethod

import numpy as np

from fmukf.errors import IntegrationError
from fmukf.integrators.base import (
    RHS,
    Events,
    IntegrationResult,
    Integrator,
    Jac,
    StepDone,
    check_positive,
)


def substeps(t0: float, t1: float, step: float | None) -> np.ndarray:
    """Sub-step boundaries ``t0 = s_0 < ... < s_n = t1`` for a nominal ``step``.

    ``step=None`` means one step over the whole interval.
    """
    n = 1 if step is None else max(1, math.ceil((t1 - t0) / step - 1e-9))
    s = t0 + (t1 - t0) / n * np.arange(n + 1)
    s[-1] = t1
    return s


class FixedStepIntegrator(Integrator):
    """A one-step method applied on :func:`substeps`; subclasses give one step.

    ``step`` is the nominal step ``h`` (``None``: one step per call interval).
    ``event_xtol`` is the absolute time tolerance of event location.
    """

    def __init__(self, step: float | None = None, *, event_xtol: float = 1e-13) -> None:
        super().__init__()
        self.step = None if step is None else check_positive(step, "step")
        self.event_xtol = check_positive(event_xtol, "event_xtol")

    def __repr__(self) -> str:
        return f"{type(self).__name__}(name={self.name!r}, step={self.step!r})"

    # ---- one step: the method ------------------------------------------------
    @abstractmethod
    def _step(self, rhs: RHS, jac: Jac | None, t: float, h: float, X: np.ndarray) -> np.ndarray:
        """One step of length ``h`` from ``(t, X)``, ``X`` of shape ``(N, nx)``."""

    def _step_sensitivity(self, rhs: RHS, jac: Jac, t: float, h: float, x: np.ndarray,
                          Phi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """One step of ``x`` and of ``Phi = dx/dx0`` (exact derivative of the step map)."""
        raise NotImplementedError

    # ---- the loop --------------------------------------------------------------
    def _integrate(self, rhs: RHS, t0: float, t1: float, X: np.ndarray, *,
                   events: Events | None, jac: Jac | None,
                   step_done: StepDone | None = None) -> IntegrationResult:
        rhs0, jac0 = self.n_rhs, self.n_jac
        s = substeps(t0, t1, self.step)
        g_prev = None if events is None else _indicators(events, t0, X[0])
        for k in range(s.shape[0] - 1):
            X_new = self._step(rhs, jac, float(s[k]), float(s[k + 1] - s[k]), X)
            _check_step_finite(self.name, X, X_new, float(s[k]))
            if events is not None:
                g_new = _indicators(events, float(s[k + 1]), X_new[0])
                crossed = _sign_changed(g_prev, g_new)
                if crossed.any():
                    te, xe, mask = self._locate(rhs, jac, events, float(s[k]), float(s[k + 1]),
                                                X[0], g_prev, crossed)
                    stop = step_done is not None and bool(step_done(te, xe.copy()))
                    return IntegrationResult(te, xe[None, :], True, mask, self.n_rhs - rhs0,
                                             self.n_jac - jac0, k + 1, stop)
                g_prev = g_new
            X = X_new
            if step_done is not None and step_done(float(s[k + 1]), X[0].copy()):
                return IntegrationResult(float(s[k + 1]), X, False, None, self.n_rhs - rhs0,
                                         self.n_jac - jac0, k + 1, True)
        return IntegrationResult(t1, X, False, None, self.n_rhs - rhs0, self.n_jac - jac0,
                                 s.shape[0] - 1)

    def _integrate_sensitivity(self, rhs: RHS, jac: Jac, t0: float, t1: float,
                               x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        s = substeps(t0, t1, self.step)
        Phi = np.eye(x.shape[0])
        for k in range(s.shape[0] - 1):
            x_new, Phi = self._step_sensitivity(rhs, jac, float(s[k]), float(s[k + 1] - s[k]),
                                                x, Phi)
            _check_step_finite(self.name, x[None, :], x_new[None, :], float(s[k]))
            if not np.all(np.isfinite(Phi)):
                raise IntegrationError(f"{self.name}: sensitivity matrix became non-finite",
                                       time=float(s[k]), state=x)
            x = x_new
        return x, Phi

    # ---- state events ----------------------------------------------------------
    def _locate(self, rhs: RHS, jac: Jac | None, events: Events, ta: float, tb: float,
                xa: np.ndarray, ga: np.ndarray,
                crossed: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
        """``(te, x(te), mask)``: the earliest crossing in ``(ta, tb]`` of ``crossed`` ones.

        ``g_i(tau)`` is evaluated on the state reached by re-taking one step of
        length ``tau - ta`` from ``(ta, xa)``; each root by Brent's method to
        ``event_xtol``. ``te`` is then moved to the first point on the far side of
        the root (at most ``2 event_xtol`` later), so the indicator has changed sign
        at ``te``, as an FMU's event iteration expects. ``mask`` marks the
        indicators whose sign differs at ``te`` from that at ``ta``.
        """
        def state(tau: float) -> np.ndarray:
            return xa if tau <= ta else self._step(rhs, jac, ta, tau - ta, xa[None, :])[0]

        def g(tau: float) -> np.ndarray:
            return _indicators(events, tau, state(tau))

        tol = self.event_xtol
        best = tb
        for i in np.flatnonzero(crossed):
            if best - ta <= tol:
                break
            gb = g(best)
            if not _sign_changed(ga, gb)[i]:
                continue  # crosses only after the earliest root found so far
            from scipy.optimize import brentq

            r = brentq(lambda tau, i=int(i): float(g(tau)[i]), ta, best, xtol=tol,
                       rtol=4 * np.finfo(float).eps)
            for probe in (r, r + tol, r + 2 * tol, best):
                probe = min(probe, best)
                if _sign_changed(ga, g(probe))[i]:
                    best = probe
                    break
        xe = state(best)
        mask = _sign_changed(ga, _indicators(events, best, xe))
        return best, xe, mask


def _indicators(events: Events, t: float, x: np.ndarray) -> np.ndarray:
    g = np.asarray(events(t, x), dtype=float)
    if g.ndim != 1:
        raise ValueError(f"events(t, x) must return a 1-D array of indicators, got shape {g.shape}")
    if not np.all(np.isfinite(g)):
        raise IntegrationError(f"event indicators are not finite: {g}", time=t, state=x)
    return g


def _sign_changed(g_prev: np.ndarray, g_new: np.ndarray) -> np.ndarray:
    """Indicators that left a strict sign: ``+ -> <= 0`` or ``- -> >= 0``."""
    if g_prev.shape != g_new.shape:
        raise ValueError(f"events(t, x) changed its number of indicators from "
                         f"{g_prev.shape[0]} to {g_new.shape[0]}")
    return ((g_prev > 0) & (g_new <= 0)) | ((g_prev < 0) & (g_new >= 0))


def _check_step_finite(name: str, X: np.ndarray, X_new: np.ndarray, t: float) -> None:
    bad = ~np.all(np.isfinite(X_new), axis=1)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        member = f" of batch member {i}" if X.shape[0] > 1 else ""
        raise IntegrationError(f"{name}: the state{member} became non-finite in the step "
                               "starting here (step too large, or rhs returned NaN/inf)",
                               time=t, state=X[i])
