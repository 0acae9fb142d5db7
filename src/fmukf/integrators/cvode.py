"""Variable-step CVODE (SUNDIALS) through scikit-sundae: a batch as one block-diagonal system,
or one batch member at a time."""

from __future__ import annotations

import math

import numpy as np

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
BATCH_MODES = ("joint", "members")
JOINT_JAC_MAX_EQUATIONS = 256
"""Largest joint system that fills its Jacobian from ``jac``: scikit-sundae hands ``jacfn``
a dense ``(N nx)^2`` template even for the band solver; larger systems use band difference
quotients."""


class Cvode(Integrator):
    """CVODE with BDF (stiff, default) or Adams (non-stiff) multistep methods.

    ``batch="joint"`` (default) integrates a batch of ``N`` states as one system of
    ``N nx`` equations, ``Y' = F(t, Y)`` with ``F`` the batched right-hand side: one
    solver, one batched ``rhs`` call per evaluation, and a block-diagonal Jacobian
    handled by SUNDIALS' band solver (half-bandwidths ``nx - 1``; the blocks of
    ``jac`` up to :data:`JOINT_JAC_MAX_EQUATIONS` equations, else difference quotients
    of the whole batch in ``2 nx - 1`` calls).
    CVODE's error test uses the weighted RMS norm over all ``N nx`` components;
    the tolerances are divided by ``sqrt(N)`` so that every member still passes
    its own test, ``||e_m||_WRMS <= 1`` (from ``sum_m ||e_m||^2 <= N * 1/N``),
    i.e. each member is integrated at least as accurately as alone. The members
    share the step sequence, so the integration error varies smoothly from member
    to member (what sigma points and finite differences need), but a member's
    result depends slightly on the others (within the tolerances). Should the
    joint solve fail, the batch is integrated member by member, which also names
    the failing member.

    ``batch="members"`` integrates each member by its own solver, so a batch
    gives exactly the numbers of its members one by one. A single state, state
    events or a ``step_done`` hook always use that path.

    ``rtol`` / ``atol`` are CVODE's local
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
                 method: str = "BDF", max_step: float = 0.0, max_num_steps: int = 100_000,
                 batch: str = "joint") -> None:
        super().__init__()
        if method not in _METHOD_ORDER:
            raise ValueError(f"cvode method must be one of {sorted(_METHOD_ORDER)}, got {method!r}")
        if batch not in BATCH_MODES:
            raise ValueError(f"cvode batch must be one of {list(BATCH_MODES)}, got {batch!r}")
        self.batch = batch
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
                f"max_step={self.max_step!r}, batch={self.batch!r})")

    def _options(self) -> dict:
        return dict(method=self.method, rtol=self.rtol, atol=self.atol, max_step=self.max_step,
                    max_num_steps=self.max_num_steps)

    def _solve(self, rhsfn, jacfn, eventsfn, nz: int, t0: float, t1: float, y0: np.ndarray,
               what: str, step_done: StepDone | None = None, **options
               ) -> tuple[float, np.ndarray, np.ndarray | None, int, bool]:
        """``(t, y, event mask or None, steps, step event)`` of one solver from ``(t0, y0)``.

        Steps one at a time with ``tstop = t1`` (the right-hand side is never
        evaluated beyond ``t1``), at most ``max_num_steps`` of them, until ``t1``,
        a root, or a step after which ``step_done(t, y)`` returned true.
        ``options`` override the solver options (the joint system's).
        """
        opts = self._options() | options
        if np.ndim(opts["atol"]):
            # one atol per state: repeated over a joint batch or a variational system
            opts["atol"] = np.tile(opts["atol"], y0.size // np.size(opts["atol"]))
        if jacfn is not None:
            opts["jacfn"] = jacfn
        if eventsfn is not None:
            opts.update(eventsfn=eventsfn, num_events=nz)
        from sksundae.cvode import CVODE  # ~0.7 s to import (SciPy optimize): only when used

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
        if self.batch == "joint" and N > 1 and events is None and step_done is None:
            try:
                return self._integrate_joint(rhs, t0, t1, X, jac)
            except IntegrationError:
                pass  # member by member below: the same numbers as batch="members", or
                # the error again, naming the member that fails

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

    def _integrate_joint(self, rhs: RHS, t0: float, t1: float, X: np.ndarray,
                         jac: Jac | None) -> IntegrationResult:
        """The batch as one system of ``N nx`` equations (see the class docstring)."""
        N, n = X.shape
        rhs0, jac0 = self.n_rhs, self.n_jac
        calls = 0

        def rhsfn(t, y, yp):
            nonlocal calls
            calls += 1
            Y = np.array(y).reshape(N, n)   # a copy: y is read-only solver memory
            dY = check_rhs_output(rhs(t, Y), (N, n), t)
            if not np.isfinite(dY).all():
                raise IntegrationError("cvode: rhs returned a non-finite derivative for the "
                                       "batch as one system", time=t, state=Y.ravel())
            yp[:] = dY.ravel()

        jacfn = None
        if jac is not None and N * n <= JOINT_JAC_MAX_EQUATIONS:
            def jacfn(t, y, yp, JJ):
                Y = np.reshape(y, (N, n))
                for m in range(N):
                    block = slice(m * n, (m + 1) * n)
                    JJ[block, block] = check_jac_output(jac(t, np.array(Y[m])), n, t)

        scale = math.sqrt(N)
        try:
            _, y, _, steps, _ = self._solve(
                rhsfn, jacfn, None, 0, t0, t1, X.ravel(), " for the batch as one system",
                rtol=self.rtol / scale, atol=self.atol / scale, linsolver="band",
                lband=n - 1, uband=n - 1)
        finally:
            # _solve counted CVODE's nfev (without the difference-quotient calls): recount
            self.n_rhs = rhs0 + calls
        return IntegrationResult(t1, y.reshape(N, n), False, None, self.n_rhs - rhs0,
                                 self.n_jac - jac0, steps)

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
