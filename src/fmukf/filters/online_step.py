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
ctypes struct filled once per kind of call, and the call itself is bound once per kind
(:meth:`~fmukf.engine.kernel.FmuKernel.packed_runner`). After a call the buffer is
copied once into an immutable ``bytes`` snapshot; the new estimate and the
:class:`~fmukf.filters.base.UpdateResult` hold that snapshot and make their arrays and
numbers from it on first access (read-only views of it), so a step that nobody reads
costs no array at all and results stay immutable. A call that does not apply (a
per-update ``R``, input the quick conversion does not take, data the core refuses, a row
the core hands back) answers ``None`` and the caller takes the filter's own steps, which
raise, repair or handle events as they always do.
"""

from __future__ import annotations

import ctypes
import struct

import numpy as np

from fmukf.filters.compiled import FilterKernel, _addr
from fmukf.filters.estimates import GaussianEstimate, SqrtGaussianEstimate

SMALL = 2
"""Vectors up to this size are copied in element by element through ctypes (cheaper than a
NumPy slice assignment for one or two numbers), longer ones by NumPy."""


def online_step(filt, result_type) -> OnlineStep | None:
    """The one-call steps of ``filt`` where its steps run on the compiled core, else
    ``None``; ``result_type`` is :class:`~fmukf.filters.base.UpdateResult` (the filter base
    asks only for a class that keeps its shared ``predict`` and ``update``)."""
    fk = filt._compiled()
    if not isinstance(fk, FilterKernel) or not hasattr(fk.kernel, "packed_runner"):
        return None
    return OnlineStep(filt, fk, result_type)


class _Snapshot:
    """What the estimates of an online call read from its ``bytes`` snapshot: ``n``, the
    byte offsets of the mean, the covariance (or factor) and the row's input, ``nu``."""

    __slots__ = ("mean", "n", "nu", "second", "u")

    def __init__(self, n: int, mean: int, second: int, u: int, nu: int) -> None:
        self.n, self.mean, self.second, self.u, self.nu = n, mean, second, u, nu


def _lazy_field(est, name: str) -> np.ndarray:
    d = est.__dict__
    snap, at = d["_snap"], d["_at"]
    if name == "mean":
        a = np.frombuffer(snap, float, at.n, at.mean)
    elif name == est._second:
        a = np.frombuffer(snap, float, at.n * at.n, at.second).reshape(at.n, at.n)
    else:
        raise AttributeError(f"{type(est).__name__!r} object has no attribute {name!r}")
    d[name] = a
    return a


class OnlineGaussianEstimate(GaussianEstimate):
    """A :class:`~fmukf.filters.estimates.GaussianEstimate` of an online call: ``mean`` and
    ``cov`` are read-only views of the call's snapshot, made on first access."""

    _second = "cov"
    __getattr__ = _lazy_field

    def _row_input(self) -> np.ndarray:
        """The input the call's row held (the filter's last input)."""
        d = self.__dict__
        return np.frombuffer(d["_snap"], float, d["_at"].nu, d["_at"].u)


class OnlineSqrtGaussianEstimate(SqrtGaussianEstimate):
    """The square-root form of :class:`OnlineGaussianEstimate` (``mean`` and ``chol``)."""

    _second = "chol"
    __getattr__ = _lazy_field
    _row_input = OnlineGaussianEstimate._row_input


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
        self.U = block[at["U"]:at["U"] + 2 * nu].reshape(2, nu)
        self.Y = block[at["Y"]:at["Y"] + 2 * ny].reshape(2, ny)
        self.mean = block[at["mean"]:at["mean"] + n]
        self.PL = block[at["PL"]:at["PL"] + n * n].reshape(n, n)
        self.gated = block[at["gated"]:at["gated"] + sizes["gated"]].view(np.bool_)
        self._cblock = (ctypes.c_double * off).from_buffer(block)
        self._state = None   # the estimate mean / PL hold (None: load the filter's)
        self._gate_on = fk._gate is not None
        self.sqrt_form = fk.sqrt_form
        self._cls = OnlineSqrtGaussianEstimate if fk.sqrt_form else OnlineGaussianEstimate
        self._second = "chol" if fk.sqrt_form else "cov"
        base = _addr(block)

        def ptr(name: str, row: int = 0, width: int = 0) -> int:
            return base + 8 * (at[name] + row * width)

        k = self.kernel
        pts = (fk._Wm, fk._Wc, fk._gamma) if fk.unscented else (None, None, 0.0)
        self._args, runners = {}, {}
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
            self._args[kind] = a
            runners[kind] = k.packed_runner(ctypes.byref(a), fk, fk._lower, fk._upper,
                                            fk._has_bounds)
        # the three calls, each bound once
        self._run_step, self._run_update, self._run_predict = (
            runners["step"], runners["update"], runners["predict"])
        self._a_step, self._a_update, self._a_predict = (
            self._args["step"], self._args["update"], self._args["predict"])
        # where the vectors go (slices of the buffer) and the NumPy views of the longer ones
        u0, u1, y0, y1 = at["U"], at["U"] + nu, at["Y"], at["Y"] + ny
        self._u0, self._u1, self._y0, self._y1 = (slice(u0, u0 + nu), slice(u1, u1 + nu),
                                                  slice(y0, y0 + ny), slice(y1, y1 + ny))
        self._small_u, self._small_y = nu <= SMALL, ny <= SMALL
        self._ushape, self._yshape = (nu,), (ny,)
        self.U0, self.U1 = self.U
        self.Y0, self.Y1 = self.Y
        # the estimates' layout in the snapshot, per row whose input they hold
        m8, p8 = 8 * at["mean"], 8 * at["PL"]
        self._snap_at = [_Snapshot(n, m8, p8, 8 * (u0 + r * nu), nu) for r in (0, 1)]
        self._rows = [{"innov": (at["innov"] + r * ny, ny), "S": (at["S"] + r * ny * ny, ny),
                       "nis": 8 * (at["nis"] + r), "loglik": 8 * (at["loglik"] + r),
                       "dof": 8 * at["dof"] + 4 * r, "z": (at["z"] + r * ny, ny),
                       "Y": (at["Y"] + r * ny, ny), "gated": r * ny}
                      for r in (0, 1)]
        self._gated_at = 8 * at["gated"]

    # ---- the calls ------------------------------------------------------------------
    def step(self, t0, t1, u, y, u1):
        """``Filter.step(t0, t1, u, y, u1)`` in one call, or ``None`` (take the filter's)."""
        cb = self._cblock
        try:
            cb[0] = t0
            cb[1] = t1
            if type(u) is np.ndarray and u.shape == self._ushape:   # the common case, inline
                if self._small_u:
                    cb[self._u0] = u
                else:
                    self.U0[:] = u
            elif not self._put(self.U0, u):
                return None
            if u1 is None:
                cb[self._u1] = cb[self._u0]
            elif type(u1) is np.ndarray and u1.shape == self._ushape:
                if self._small_u:
                    cb[self._u1] = u1
                else:
                    self.U1[:] = u1
            elif not self._put(self.U1, u1):
                return None
            if type(y) is np.ndarray and y.shape == self._yshape:
                if self._small_y:
                    cb[self._y1] = y
                else:
                    self.Y1[:] = y
            elif not self._put(self.Y1, y):
                return None
        except (TypeError, ValueError):
            return None
        t1 = cb[1]
        if not t1 > cb[0]:
            return None
        f = self.filter
        if f._est is not self._state:
            self._load(f._est)
        if self._run_step() != 2:   # handed back, refused, or the model's instance is gone
            self._state = None
            return None
        return self._result(f, 1, t1, 2, self._a_step)

    def update(self, y, u, t):
        """``Filter.update(y, u, t)`` in one call, or ``None``."""
        cb = self._cblock
        try:
            cb[0] = t
            if type(u) is np.ndarray and u.shape == self._ushape:
                if self._small_u:
                    cb[self._u0] = u
                else:
                    self.U0[:] = u
            elif not self._put(self.U0, u):
                return None
            if type(y) is np.ndarray and y.shape == self._yshape:
                if self._small_y:
                    cb[self._y0] = y
                else:
                    self.Y0[:] = y
            elif not self._put(self.Y0, y):
                return None
        except (TypeError, ValueError):
            return None
        f = self.filter
        if f._est is not self._state:
            self._load(f._est)
        if self._run_update() != 1:
            self._state = None
            return None
        # (what _result does, inline: predict + update pays the call otherwise)
        t = cb[0]
        snap = self.block.tobytes()
        new = object.__new__(self._cls)
        d = new.__dict__
        d["_snap"] = snap
        d["_at"] = self._snap_at[0]
        f._est = f._u = self._state = new
        f._t = t
        f.engine_steps += 1
        if self._gate_on and self._a_update.lost:
            f._warn_lost(self.gated[:self.ny] & (f._gate_off != 0), t, 4)
        res = object.__new__(self._result_type)
        d = res.__dict__
        d["time"] = t
        if not self.sqrt_form:
            d["estimate"] = new
        d["_source"] = (self, snap, 0, new)
        return res

    def predict(self, u, t0, t1):
        """``Filter.predict(u, t0, t1)`` in one call: the new estimate, or ``None``."""
        cb = self._cblock
        try:
            cb[0] = t0
            cb[1] = t1
            if type(u) is np.ndarray and u.shape == self._ushape:
                if self._small_u:
                    cb[self._u0] = u
                else:
                    self.U0[:] = u
            elif not self._put(self.U0, u):
                return None
        except (TypeError, ValueError):
            return None
        t1 = cb[1]   # (the row's U[1] only feeds outputs, which a predict does not ask for)
        if not t1 > cb[0]:
            return None
        f = self.filter
        if f._est is not self._state:
            self._load(f._est)
        if self._run_predict() != 2:
            self._state = None
            return None
        new = object.__new__(self._cls)
        d = new.__dict__
        d["_snap"] = self.block.tobytes()   # an immutable copy, in one step
        d["_at"] = self._snap_at[0]   # its input: the predict's (row 0)
        f._est = f._u = self._state = new   # (f._u: the input, made on first use)
        f._t = t1
        f.engine_steps += 1
        return new if not self.sqrt_form else new.to_gaussian()

    @staticmethod
    def _put(row: np.ndarray, v) -> bool:
        """``v`` into ``row`` where it is as many numbers (no broadcasting); else False."""
        size = row.shape[0]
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

    def _load(self, est) -> None:
        """The filter's estimate into the buffer (one it did not get from this buffer)."""
        self.mean[:] = est.mean
        self.PL[:] = getattr(est, self._second)

    def _result(self, f, r: int, t: float, steps: int, args):
        """After a call that ran row ``r`` (on ``args``): the filter's new estimate, and the
        :class:`~fmukf.filters.base.UpdateResult` of the row."""
        snap = self.block.tobytes()   # an immutable copy, in one step
        new = object.__new__(self._cls)
        d = new.__dict__
        d["_snap"] = snap
        d["_at"] = self._snap_at[r]
        f._est = f._u = self._state = new   # (f._u: the row's input, made on first use)
        f._t = t
        f.engine_steps += steps
        if self._gate_on and args.lost:   # the gate's recovery rule started here: say so
            ny = self.ny
            f._warn_lost(self.gated[r * ny:(r + 1) * ny] & (f._gate_off != 0), t, 5)
        res = object.__new__(self._result_type)
        d = res.__dict__
        d["time"] = t
        if not self.sqrt_form:
            d["estimate"] = new
        d["_source"] = (self, snap, r, new)
        return res

    def array(self, source, name: str):
        """The :class:`~fmukf.filters.base.UpdateResult` field ``name`` of a result made by
        :meth:`_run` (``source`` as stored there), read-only."""
        _, snap, r, est = source
        rows = self._rows[r]
        if name == "nis":
            return struct.unpack_from("d", snap, rows["nis"])[0]
        if name == "log_likelihood":
            return struct.unpack_from("d", snap, rows["loglik"])[0]
        if name == "nis_dof":
            return struct.unpack_from("i", snap, rows["dof"])[0]
        if name == "measured":
            y = self._vector(snap, rows["Y"])
            a = y == y
            a.flags.writeable = False
            return a
        if name == "predicted_output":
            return self._vector(snap, rows["z"])
        if name == "innovation":
            return self._vector(snap, rows["innov"])
        if name == "innovation_cov":
            at, ny = rows["S"]
            return np.frombuffer(snap, float, ny * ny, 8 * at).reshape(ny, ny)
        if name == "gated":
            return np.frombuffer(snap, np.bool_, self.ny, self._gated_at + rows["gated"])
        if name == "estimate":
            return est.to_gaussian()
        raise AttributeError(name)

    @staticmethod
    def _vector(snap: bytes, where: tuple[int, int]) -> np.ndarray:
        at, size = where
        return np.frombuffer(snap, float, size, 8 * at)
