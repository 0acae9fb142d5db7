"""The online step on the compiled core: one C call per ``Filter.step``, ``predict`` or
``update``.

A stock filter on a compiled kernel (:mod:`fmukf.filters.compiled`) steps through
:class:`OnlineStep`: the core's whole-run loop (``fe_run``, here ``fe_run_packed`` over
one row) does exactly what the Python step does, so that a step costs one call::

    step(t0, t1, u, y, u1)   row 1 of [t0, t1]: predict from t0 with u, update at t1
                             with y (u1 for feedthrough), the gate and its recovery rule
    update(y, u, t)          row 0 of [t]: the update only
    predict(u, t0, t1)       row 1 with nothing measured (no output call)

Everything a call needs lives in one float buffer made once per filter (times, inputs,
measurements, the estimate the core updates in place, the row's innovation, its
covariance, NIS, log-likelihood, predicted outputs, gate marks), its addresses in a
ctypes struct filled once per kind of call. After a call the buffer is copied once and
made read-only: the new estimate's mean and covariance are views of that copy, and the
:class:`~fmukf.filters.base.UpdateResult`'s arrays are made from it on first access,
so results stay immutable and cost a copy. A call that does not apply (a per-update
``R``, input the quick conversion does not take, data the core refuses, a row the core
hands back) answers ``None`` and the caller takes the filter's own steps, which raise,
repair or handle events as they always do.
"""

from __future__ import annotations

import ctypes

import numpy as np

from fmukf.filters.compiled import FilterKernel, _addr
from fmukf.filters.estimates import GaussianEstimate, SqrtGaussianEstimate

def online_step(filt, result_type) -> OnlineStep | None:
    """The one-call steps of ``filt`` where its steps run on the compiled core, else
    ``None``; ``result_type`` is :class:`~fmukf.filters.base.UpdateResult` (the filter base
    asks only for a class that keeps its shared ``predict`` and ``update``)."""
    fk = filt._compiled()
    if not isinstance(fk, FilterKernel) or not hasattr(fk.kernel, "run_packed"):
        return None
    return OnlineStep(filt, fk, result_type)


class OnlineStep:
    """One filter's online calls on the core (see the module docstring)."""

    def __init__(self, filt, fk: FilterKernel, result_type) -> None:
        self.filter, self.fk, self.kernel = filt, fk, fk.kernel
        self._result_type = result_type
        model = filt.model
        n, ny, nu = model.nx, model.ny, model.nu
        self.n, self.ny, self.nu = n, ny, nu
        sizes = {"t": 2, "U": 2 * nu, "Y": 2 * ny, "mean": n, "PL": n * n, "innov": 2 * ny,
                 "S": 2 * ny * ny, "nis": 2, "loglik": 2, "z": 2 * ny, "dof": 1,
                 "gated": -(-2 * ny // 8), "nan": 2 * ny}
        off, at = 0, {}
        for name, size in sizes.items():
            at[name] = off
            off += size
        self.at = at
        self.block = block = np.zeros(off)
        block[at["nan"]:] = np.nan
        self.t = block[at["t"]:at["t"] + 2]
        self.U = block[at["U"]:at["U"] + 2 * nu].reshape(2, nu)
        self.Y = block[at["Y"]:at["Y"] + 2 * ny].reshape(2, ny)
        self.mean = block[at["mean"]:at["mean"] + n]
        self.PL = block[at["PL"]:at["PL"] + n * n].reshape(n, n)
        self.dof = block[at["dof"]:at["dof"] + 1].view(np.int32)
        self.gated = block[at["gated"]:at["gated"] + sizes["gated"]].view(np.bool_)
        self._cblock = (ctypes.c_double * off).from_buffer(block)
        self._state = None   # the estimate mean / PL hold (None: load the filter's)
        self._gate_on = fk._gate is not None
        self.sqrt_form = fk.sqrt_form
        self._cls = SqrtGaussianEstimate if fk.sqrt_form else GaussianEstimate
        self._second = "chol" if fk.sqrt_form else "cov"
        base = _addr(block)

        def ptr(name: str, row: int = 0, width: int = 0) -> int:
            return base + 8 * (at[name] + row * width)

        k = self.kernel
        pts = (fk._Wm, fk._Wc, fk._gamma) if fk.unscented else (None, None, 0.0)
        self._args = {}
        for kind, (k0, K, measured) in {"step": (1, 2, True), "update": (0, 1, True),
                                        "predict": (1, 2, False)}.items():
            a = k.run_args()
            a.kind, a.sqrt_form, a.k0, a.K = (0 if fk.unscented else 1), int(fk.sqrt_form), k0, K
            a.t, a.U = ptr("t"), ptr("U")
            a.Y = ptr("Y") if measured else ptr("nan")
            a.Wm, a.Wc, a.gamma = pts
            a.Q, a.Qs, a.R = fk._Q, fk._Qs, fk._R
            a.joseph = int(getattr(filt, "joseph", True))
            a.jac_route, a.out_route = k.jacobian_route, k.output_route
            a.mean, a.PL = ptr("mean"), ptr("PL")
            a.means = a.covs = a.outs = a.Rrows = None
            a.innov, a.Sout, a.nis = ptr("innov"), ptr("S"), ptr("nis")
            a.dof, a.loglik = ptr("dof"), ptr("loglik")
            a.gate, a.gated, a.joint = fk._gate, ptr("gated"), fk._joint
            a.gate_run, a.gate_off = _addr(filt._gate_run), _addr(filt._gate_off)
            a.gate_limit = filt.gate.limit
            a.z = ptr("z") if measured else None
            a.check = 1
            self._args[kind] = (a, ctypes.byref(a))
        self._step, self._update, self._predict = (self._args[k]
                                                    for k in ("step", "update", "predict"))
        self.U0, self.U1 = self.U
        self.Y0, self.Y1 = self.Y
        # where the estimate and each row's results lie in the buffer (row 0: an update,
        # row 1: a step or predict), as slices
        self._mean_at = slice(at["mean"], at["mean"] + n)
        self._PL_at = slice(at["PL"], at["PL"] + n * n)
        self._nn = (n, n)
        self._gated_at = slice(at["gated"], at["gated"] + sizes["gated"])
        self._rows = [{"innov": slice(at["innov"] + r * ny, at["innov"] + (r + 1) * ny),
                       "S": slice(at["S"] + r * ny * ny, at["S"] + (r + 1) * ny * ny),
                       "nis": at["nis"] + r, "loglik": at["loglik"] + r,
                       "z": slice(at["z"] + r * ny, at["z"] + (r + 1) * ny),
                       "Y": slice(at["Y"] + r * ny, at["Y"] + (r + 1) * ny),
                       "U": slice(at["U"] + r * nu, at["U"] + (r + 1) * nu),
                       "gated": slice(r * ny, (r + 1) * ny)}
                      for r in (0, 1)]

    # ---- the calls ------------------------------------------------------------------
    def step(self, t0, t1, u, y, u1):
        """``Filter.step(t0, t1, u, y, u1)`` in one call, or ``None`` (take the filter's)."""
        t0, t1 = float(t0), float(t1)
        if not t1 > t0:
            return None
        put, nu = self._put, self.nu
        if type(u) is np.ndarray and u.shape == (nu,):   # the common case, checked inline
            self.U0[:] = u
        elif not put(self.U0, u, nu):
            return None
        if u1 is None:
            self.U1[:] = self.U0
        elif type(u1) is np.ndarray and u1.shape == (nu,):
            self.U1[:] = u1
        elif not put(self.U1, u1, nu):
            return None
        if type(y) is np.ndarray and y.shape == (self.ny,):
            self.Y1[:] = y
        elif not put(self.Y1, y, self.ny):
            return None
        t = self.t
        t[0] = t0
        t[1] = t1
        return self._run(self._step, 2, t1, 2)

    def update(self, y, u, t):
        """``Filter.update(y, u, t)`` in one call, or ``None``."""
        t = float(t)
        nu = self.nu
        if type(u) is np.ndarray and u.shape == (nu,):
            self.U0[:] = u
        elif not self._put(self.U0, u, nu):
            return None
        if type(y) is np.ndarray and y.shape == (self.ny,):
            self.Y0[:] = y
        elif not self._put(self.Y0, y, self.ny):
            return None
        self.t[0] = t
        return self._run(self._update, 1, t, 1)

    def predict(self, u, t0, t1):
        """``Filter.predict(u, t0, t1)`` in one call: the new estimate, or ``None``."""
        t0, t1 = float(t0), float(t1)
        if not t1 > t0:
            return None
        nu = self.nu
        if type(u) is np.ndarray and u.shape == (nu,):
            self.U0[:] = u
        elif not self._put(self.U0, u, nu):
            return None
        t = self.t   # (the row's U[1] only feeds outputs, which a predict does not ask for)
        t[0] = t0
        t[1] = t1
        return self._run(self._predict, 2, t1, 1)

    # ---- internals ------------------------------------------------------------------
    @staticmethod
    def _put(row: np.ndarray, v, size: int) -> bool:
        """``v`` into ``row`` where it is ``size`` numbers (no broadcasting); else False."""
        if v is None:
            return size == 0
        if type(v) in (list, tuple) and len(v) == size:
            try:
                row[:] = v
            except (TypeError, ValueError):
                return False
            return True
        try:
            a = np.asarray(v, dtype=float).reshape(-1)
        except (TypeError, ValueError):
            return False
        if a.shape[0] != size:
            return False
        row[:] = a
        return True

    def _run(self, call, K: int, t: float, steps: int):
        """Run ``call`` (``(args, byref)``) over rows ``K - 1 .. K``; the
        :class:`~fmukf.filters.base.UpdateResult` of row ``K - 1`` (the prior estimate for
        a predict), or ``None`` where the filter's own steps must run."""
        f, k = self.filter, self.kernel
        if not k.live:   # the model's instance is gone (closed)
            return None
        est = f._est
        if est is not self._state:
            self.mean[:] = est.mean
            self.PL[:] = getattr(est, self._second)
        fk = self.fk
        k.use_bounds(fk, fk._lower, fk._upper, fk._has_bounds)
        args, ref = call
        if k.run_packed(ref) != K:
            self._state = None
            return None
        snap = np.frombuffer(bytes(self._cblock))   # a read-only copy, in one step
        new = object.__new__(self._cls)
        d = new.__dict__
        d["mean"] = snap[self._mean_at]
        d[self._second] = snap[self._PL_at].reshape(self._nn)
        f._est = self._state = new
        f.engine_steps += steps
        r = K - 1
        rows = self._rows[r]
        f._u = snap[rows["U"]]
        f._t = t
        if self._gate_on and args.lost:   # the gate's recovery rule started here: say so
            lost = self.gated[rows["gated"]] & (f._gate_off != 0)
            f._warn_lost(lost, t)
        if call is self._predict:
            return new if not self.sqrt_form else new.to_gaussian()
        res = object.__new__(self._result_type)
        d = res.__dict__
        d["time"] = t
        d["nis"] = snap.item(rows["nis"])
        d["nis_dof"] = int(self.dof[r])
        d["log_likelihood"] = snap.item(rows["loglik"])
        if not self.sqrt_form:
            d["estimate"] = new
        d["_source"] = (self, snap, r, new)
        return res

    def array(self, source, name: str):
        """The :class:`~fmukf.filters.base.UpdateResult` field ``name`` of a result made by
        :meth:`_run` (``source`` as stored there), read-only."""
        _, snap, r, est = source
        rows, ny = self._rows[r], self.ny
        if name == "measured":
            y = snap[rows["Y"]]
            a = y == y
            a.flags.writeable = False
            return a
        if name == "predicted_output":
            return snap[rows["z"]]
        if name == "innovation":
            return snap[rows["innov"]]
        if name == "innovation_cov":
            return snap[rows["S"]].reshape(ny, ny)
        if name == "gated":
            return snap[self._gated_at].view(np.bool_)[rows["gated"]]
        if name == "estimate":
            return est.to_gaussian()
        raise AttributeError(name)
