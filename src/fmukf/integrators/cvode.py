"""Variable-step CVODE (SUNDIALS) through scikit-sundae, one batch member at a time."""

from __future__ import annotations

import numpy as np
from sksundae.cvode import CVODE

from fmukf.errors import IntegrationError
from fmukf.integrators.base import (
    RHS,
    Events,
    IntegrationResult,
    Integrator,
    Jac,
    StepDone,
    check_jac_output,
    check_positive,
    check_rhs_output,
)

_METHOD_ORDER = {"BDF": 5, "Adams": 12}


class Cvode(Integrator):
    """CVODE with BDF (stiff, default) or Adams (non-stiff) multistep methods.

    Each batch member is integrated by its own solver, so a batch gives exactly
    the numbers of its members one by one. ``rtol`` / ``atol`` are CVODE's local
    error tolerances (``atol`` a number or one per state); ``max_step`` bounds the internal step (0: unbounded);
    ``max_num_steps`` bounds the internal steps per call. State events use
    CVODE's root finding. A ``step_done`` hook is called after each internal
    step (CVODE's one-step mode), at the located root for the step holding one.
    The sensitivity integrates the variational equation
    ``Phi' = J(t, x) Phi``, ``Phi(t0) = I``, together with ``x`` (same tolerances).
    """

    name = "cvode"
    implicit = True
    supports_sensitivity = True

    def __init__(self, *, rtol: float | None = None, atol: float | None = None,
                 method: str = "BDF", max_step: float = 0.0, max_num_steps: int = 100_000) -> None:
        super().__init__()
        if method not in _METHOD_ORDER:
            raise ValueError(f"cvode method must be one of {sorted(_METHOD_ORDER)}, got {method!r}")
        self.method = method
        self.order = _METHOD_ORDER[method]
        self.rtol = 1e-8 if rtol is None else check_positive(rtol, "rtol")
        if atol is None:
            self.atol = 1e-10
        elif np.ndim(atol) == 0:
            self.atol = check_positive(atol, "atol")
        else:   # one absolute tolerance per state (e.g. scaled by the states' nominals)
            self.atol = np.array([check_positive(a, "atol") for a in np.ravel(atol)])
        if max_step != 0.0:
            check_positive(max_step, "max_step")
        self.max_step = float(max_step)
        if not (isinstance(max_num_steps, int) and max_num_steps >= 1):
            raise ValueError(f"max_num_steps must be a positive int, got {max_num_steps!r}")
        self.max_num_steps = max_num_steps

    def __repr__(self) -> str:
        return (f"Cvode(method={self.method!r}, rtol={self.rtol!r}, atol={self.atol!r}, "
                f"max_step={self.max_step!r})")

    def _options(self) -> dict:
        return dict(method=self.method, rtol=self.rtol, atol=self.atol, max_step=self.max_step,
                    max_num_steps=self.max_num_steps)

    def _solve(self, rhsfn, jacfn, eventsfn, nz: int, t0: float, t1: float, y0: np.ndarray,
               what: str, step_done: StepDone | None = None
               ) -> tuple[float, np.ndarray, np.ndarray | None, int, bool]:
        """``(t, y, event mask or None, steps, step event)`` of one solver from ``(t0, y0)``.

        Steps one at a time with ``tstop = t1`` (the right-hand side is never
        evaluated beyond ``t1``), at most ``max_num_steps`` of them, until ``t1``,
        a root, or a step after which ``step_done(t, y)`` returned true.
        """
        opts = self._options()
        if jacfn is not None:
            opts["jacfn"] = jacfn
        if eventsfn is not None:
            opts.update(eventsfn=eventsfn, num_events=nz)
        solver = CVODE(rhsfn, **opts)
        solver.init_step(t0, y0)
        res, steps = None, 0
        try:
            while True:
                res = solver.step(t1, method="onestep", tstop=t1)
                steps += 1
                if res.status < 0:
                    raise IntegrationError(
                        f"cvode failed{what}: {res.message} (status {res.status}, "
                        f"rtol = {self.rtol:g}, atol = {_fmt(self.atol)})",
                        time=float(res.t), state=np.asarray(res.y))
                if res.status == 2 and res.t_events is not None:
                    mask = np.asarray(res.i_events[-1]) != 0
                    te, ye = float(res.t_events[-1]), np.array(res.y_events[-1])
                    stop = step_done is not None and bool(step_done(te, ye.copy()))
                    return te, ye, mask, steps, stop
                if res.status == 1 or float(res.t) >= t1:
                    y = np.array(res.y)
                    stop = step_done is not None and bool(step_done(t1, y.copy()))
                    return t1, y, None, steps, stop
                if step_done is not None:
                    y = np.array(res.y)
                    if step_done(float(res.t), y.copy()):
                        return float(res.t), y, None, steps, True
                if steps >= self.max_num_steps:
                    raise IntegrationError(
                        f"cvode took {steps} internal steps{what} without reaching t1 = {t1!r} "
                        "(raise max_num_steps, or look for a discontinuity or stiffness)",
                        time=float(res.t), state=np.asarray(res.y))
        finally:
            if res is not None:
                self._count_rhs(int(res.nfev))
                self._count_jac(int(res.njev))

    def _integrate(self, rhs: RHS, t0: float, t1: float, X: np.ndarray, *,
                   events: Events | None, jac: Jac | None,
                   step_done: StepDone | None = None) -> IntegrationResult:
        N, n = X.shape

        def rhsfn(t, y, yp):
            x = np.array(y)   # a copy: y is read-only solver memory
            yp[:] = _finite(check_rhs_output(rhs(t, x[None, :]), (1, n), t)[0], t, x)

        jacfn = None
        if jac is not None:
            def jacfn(t, y, yp, JJ):
                JJ[:, :] = check_jac_output(jac(t, np.array(y)), n, t)

        eventsfn, nz = None, 0
        if events is not None:
            nz = np.asarray(events(t0, X[0]), dtype=float).reshape(-1).shape[0]

            def eventsfn(t, y, g):
                g[:] = np.asarray(events(t, np.array(y)), dtype=float)

        rhs0, jac0 = self.n_rhs, self.n_jac
        out = np.empty_like(X)
        steps = 0
        for m in range(N):
            t, y, mask, k, stop = self._solve(rhsfn, jacfn, eventsfn, nz, t0, t1, X[m],
                                              f" for batch member {m}" if N > 1 else "",
                                              step_done)
            steps += k
            if mask is not None or stop:
                return IntegrationResult(t, y[None, :], mask is not None, mask,
                                         self.n_rhs - rhs0, self.n_jac - jac0, steps, stop)
            out[m] = y
        return IntegrationResult(t1, out, False, None, self.n_rhs - rhs0, self.n_jac - jac0, steps)

    def _integrate_sensitivity(self, rhs: RHS, jac: Jac, t0: float, t1: float,
                               x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        n = x.shape[0]
        eye = np.eye(n)

        def rhsfn(t, y, yp):
            xs = np.array(y[:n])
            yp[:n] = _finite(check_rhs_output(rhs(t, xs[None, :]), (1, n), t)[0], t, xs)
            J = check_jac_output(jac(t, xs), n, t)
            self._count_jac()
            yp[n:] = (J @ np.reshape(y[n:], (n, n))).ravel()

        def jacfn(t, y, yp, JJ):
            # Newton matrix of the augmented system without the d(J)/dx Phi term.
            J = check_jac_output(jac(t, np.array(y[:n])), n, t)
            JJ[:, :] = 0.0
            JJ[:n, :n] = J
            JJ[n:, n:] = np.kron(J, eye)

        y0 = np.concatenate([x, eye.ravel()])
        _, y1, _, _, _ = self._solve(rhsfn, jacfn, None, 0, t0, t1, y0,
                                     " on the variational equation")
        return np.array(y1[:n]), np.array(y1[n:]).reshape(n, n)


def _fmt(atol) -> str:
    return f"{atol:g}" if np.ndim(atol) == 0 else "[" + ", ".join(f"{a:g}" for a in atol) + "]"


def _finite(dx: np.ndarray, t: float, x: np.ndarray) -> np.ndarray:
    if not np.all(np.isfinite(dx)):
        raise IntegrationError(f"cvode: rhs returned a non-finite derivative {dx.tolist()}",
                               time=t, state=np.asarray(x))
    return dx
