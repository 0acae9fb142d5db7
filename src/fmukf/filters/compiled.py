"""Filters' side of the compiled core: one call per predict or update where it applies.

The filters know the core only through :class:`CompiledKernel`, the object a model
offers with :meth:`~fmukf.models.Model.compiled_kernel` (the engine's
:class:`~fmukf.engine.kernel.FmuKernel` is one; nothing here imports the engine).
:func:`filter_kernel` gives a stock filter (:class:`~fmukf.filters.UKF`,
:class:`~fmukf.filters.SquareRootUKF`, :class:`~fmukf.filters.EKF`,
:class:`~fmukf.filters.SquareRootEKF`) whose model has a compiled kernel a
:class:`FilterKernel`; the filter's ``_predict`` / ``_correct`` ask it first and
take the Python path when it answers ``None`` (no kernel, or numerical trouble
the Python path then reports or repairs). The measured elements arrive as the
``mask`` the filter base computed, so the innovation gate of
:meth:`~fmukf.filters.base.Filter.update` (which narrows the mask and corrects
again) and a per-update ``R`` work on single steps unchanged.

:func:`fused_run` gives the same kernel for whole runs of
:func:`~fmukf.filters.run_filter` (``fe_run``), which does the per-element gate
and the joint gate (thresholds from :meth:`~fmukf.filters.gating.InnovationGate.table`,
computed once) and per-row ``R`` in C.
"""

from __future__ import annotations

import ctypes
import math
import weakref
from typing import Protocol

import numpy as np

from fmukf.filters.estimates import Correction, GaussianEstimate, SqrtGaussianEstimate, _owned
from fmukf.filters.sigma_points import MerweScaledSigmaPoints


class CompiledKernel(Protocol):
    """Compiled whole-step calls on one model's live instance (what
    :meth:`~fmukf.models.Model.compiled_kernel` returns).

    Every call takes addresses of C-contiguous float64 buffers (argument order as in
    the core's ``fe_*`` functions) and returns ``True`` when the step ran, ``False``
    when it must be rerun on the Python path (numerical trouble); a failed FMI call
    raises. ``run`` returns the first row not done.
    """

    jacobian_route: int
    """0: directional derivatives (sensitivity through the RK step); 1: finite differences."""
    output_route: int
    """The same choice for the output Jacobian."""

    @property
    def live(self) -> bool:
        """False once the model's instance is gone (closed or replaced)."""

    def use_bounds(self, owner: object, lower_ptr: int, upper_ptr: int,
                   has_bounds: bool) -> None: ...
    def ukf_predict(self, *args) -> bool: ...
    def ukf_update(self, *args) -> bool: ...
    def ekf_predict(self, *args) -> bool: ...
    def ekf_update(self, *args) -> bool: ...
    def output(self, *args) -> bool: ...
    def run(self, *args) -> int: ...
    def run_args(self): ...
    def run_packed(self, args_ref) -> int: ...
    def packed_runner(self, args_ref, owner: object, lower_ptr: int, upper_ptr: int,
                      has_bounds: bool): ...
    def output_stds(self, times: np.ndarray, U: np.ndarray, means: np.ndarray,
                    covs: np.ndarray) -> np.ndarray: ...
    def record_smoothing(self, address: int | None) -> None: ...
    def rts_backward(self, *args) -> None: ...


RUN_CHUNK = 256
"""Rows per ``fe_run`` call: Python checks for signals (Ctrl-C) between the calls."""


def _packed(consts) -> tuple[np.ndarray, list[int]]:
    """Arrays copied into one float64 buffer (keep it alive) and their addresses there, so
    that they cost one ctypes look-up."""
    block = np.concatenate([c.reshape(-1) for c in consts] + [_ONE], dtype=float)
    base, ptrs, off = _addr(block), [], 0
    for c in consts:
        ptrs.append(base + 8 * off)
        off += c.size
    return block, ptrs


_ONE = np.zeros(1)


_IO_BUFFERS: "weakref.WeakKeyDictionary[CompiledKernel, tuple]" = weakref.WeakKeyDictionary()


def _io_buffers(kernel: CompiledKernel, nx: int, ny: int, nu: int) -> tuple:
    """The step calls' argument and result buffers, made once per compiled model and shared
    by its filters (each call fills them and its caller copies the results out)."""
    io = _IO_BUFFERS.get(kernel)
    if io is None:
        shapes = [(nx,), (nx, nx), (max(nu, 1),), (max(ny, 1),), (nx,), (nx, nx), (nx, nx),
                  (max(ny, 1),), (2,)]
        block = np.zeros(sum(math.prod(s) for s in shapes))
        views, ptrs, off = [], [], 0
        for shape in shapes:
            n = math.prod(shape)
            views.append(block[off:off + n].reshape(shape))
            ptrs.append(block.ctypes.data + 8 * off)
            off += n
        mask = np.zeros(max(ny, 1), dtype=np.int32)
        io = _IO_BUFFERS[kernel] = (block, views + [mask], ptrs + [mask.ctypes.data])
    return io


def _addr(a: np.ndarray) -> int:
    """The address of a C-contiguous array's data (the ctypes way for a writable one, which
    is a few times cheaper than ``a.ctypes.data``)."""
    try:
        return ctypes.addressof(ctypes.c_char.from_buffer(a))
    except (TypeError, ValueError):   # read-only or empty
        return a.__array_interface__["data"][0]


SETUPS_PER_MODEL = 16
"""Set-ups (:class:`_Setup`) kept per compiled model for new filters to share (a tuning
loop's filters each have constants of their own: the oldest is let go)."""

_SETUPS: weakref.WeakKeyDictionary[CompiledKernel, dict] = weakref.WeakKeyDictionary()

_IO_NAMES = ("mean_in", "PL_in", "u_in", "y_in", "mean_out", "PL_out", "F_out", "z_out", "stats",
             "mask_in")


class _Setup:
    """What the :class:`FilterKernel` of every filter on one compiled model with equal
    constants shares: the constants (``Q``, ``Q^(1/2)``, bounds, ``R``, the sigma-point
    weights, the gate table) packed in one buffer, their addresses, the model's argument
    buffers (:func:`_io_buffers`), as the attributes a kernel takes over (``attrs``); and
    the ``fe_run_args`` fields they fix, as the bytes of a struct (``template``, made on
    the first run), which each filter's run struct copies in one step. The constants and
    the fields are read by the core, never written."""

    __slots__ = ("attrs", "template")

    def __init__(self, filt, kernel: CompiledKernel) -> None:
        model = filt.model
        sqrt_form, unscented = filt.name.endswith("-sr"), filt.name.startswith("ukf")
        gate, joint = filt.gate.table()
        pts = filt.points if unscented else None
        consts = [filt.Q, filt.Q_sqrt, filt.lower, filt.upper, filt.R]
        if pts is not None:
            consts += [pts.Wm, pts.Wc]
        if gate is not None:
            consts.append(gate)
        block, cp = _packed(consts)   # (concatenated as float64)
        attrs = {"sqrt_form": sqrt_form, "unscented": unscented, "_block": block,
                 "_Q": cp[0], "_Qs": cp[1], "_lower": cp[2], "_upper": cp[3], "_R": cp[4],
                 "_gate": cp[-1] if gate is not None else None, "_joint": int(joint),
                 "_has_bounds": bool(filt._has_bounds)}
        if pts is not None:
            attrs.update(_Wm=cp[5], _Wc=cp[6], _gamma=float(pts.gamma))
        _, views, ptrs = _io_buffers(kernel, model.nx, model.ny, model.nu)
        attrs.update(zip(_IO_NAMES, views))
        attrs.update(zip(("_" + n for n in _IO_NAMES), ptrs))
        self.attrs = attrs
        self.template = None

    def run_struct(self, filt, kernel: CompiledKernel):
        """A new ``fe_run_args`` for ``filt`` (a copy of :attr:`template` with the filter's
        own gate state): each run sets its rows and result arrays."""
        t = self.template
        if t is None:
            a = self.attrs
            s = kernel.run_args()
            s.kind, s.sqrt_form = (0 if a["unscented"] else 1), int(a["sqrt_form"])
            if a["unscented"]:
                s.Wm, s.Wc, s.gamma = a["_Wm"], a["_Wc"], a["_gamma"]
            s.Q, s.Qs, s.R = a["_Q"], a["_Qs"], a["_R"]
            s.joseph = int(getattr(filt, "joseph", True))
            s.jac_route, s.out_route = kernel.jacobian_route, kernel.output_route
            s.mean, s.PL = a["_mean_in"], a["_PL_in"]
            s.gate, s.joint = a["_gate"], a["_joint"]
            s.gate_limit = filt.gate.limit
            t = self.template = (type(s), bytes(s))
        s = t[0].from_buffer_copy(t[1])
        s.gate_run, s.gate_off = _addr(filt._gate_run), _addr(filt._gate_off)
        return s


def _setup_key(filt, kernel: CompiledKernel) -> tuple:
    """Everything a :class:`_Setup` (and its run struct's fixed fields) is made from."""
    g = filt.gate
    pts = filt.points if filt.name.startswith("ukf") else None
    # (a UKF has no joseph: a missed getattr costs an exception)
    joseph = True if pts is not None else getattr(filt, "joseph", True)
    return (filt.name, joseph, kernel.jacobian_route,
            kernel.output_route, g.mode, g.limit, g.probabilities.tobytes(), filt.Q.tobytes(),
            filt.Q_sqrt.tobytes(), filt.lower.tobytes(), filt.upper.tobytes(),
            filt.R.tobytes(), bool(filt._has_bounds),
            None if pts is None else (pts.n, pts.alpha, pts.beta, pts.kappa, pts.Wm.tobytes(),
                                      pts.Wc.tobytes()))


def _setup(filt, kernel: CompiledKernel) -> _Setup:
    """The :class:`_Setup` of ``filt``'s constants on ``kernel``: the one an earlier filter
    with equal constants made (compared byte for byte), else a new one."""
    setups = _SETUPS.get(kernel)
    if setups is None:
        setups = _SETUPS[kernel] = {}
    key = _setup_key(filt, kernel)
    got = setups.get(key)
    if got is None:
        if len(setups) >= SETUPS_PER_MODEL:
            del setups[next(iter(setups))]
        got = setups[key] = _Setup(filt, kernel)
    return got


class FilterKernel:
    """The compiled steps of one filter on its model's :class:`CompiledKernel`.

    Arguments go in and results come out through buffers allocated once per compiled
    model, so a step costs one ctypes call and a few array copies.
    """

    def __init__(self, filt, kernel: CompiledKernel) -> None:
        setup = _setup(filt, kernel)
        d = setup.attrs.copy()   # (the set-up's constants and buffers, then this filter's)
        d["filter"], d["kernel"], d["_setup"] = filt, kernel, setup
        d["_per_mask"] = {}
        self.__dict__ = d

    def _load(self, est, u=None) -> bool:
        """Arguments into the buffers; False once the model's instance is gone (closed)."""
        k = self.kernel
        if not k.live:
            return False
        # (the set-up owns the bounds: its filters share the pointers)
        k.use_bounds(self._setup, self._lower, self._upper, self._has_bounds)
        self.mean_in[:] = est.mean
        self.PL_in[:] = est.chol if self.sqrt_form else est.cov
        if u is not None:
            self.u_in[:u.shape[0]] = u
        return True

    def _estimate(self):
        return self._estimate_from(self.mean_out, self.PL_out)

    def predict(self, est, u, t0: float, t1: float):
        """The prior at ``t1``, or ``None`` to take the Python path."""
        if not self._load(est, u):
            return None
        k = self.kernel
        if self.unscented:
            ok = k.ukf_predict(self._mean_in, self._PL_in, self.sqrt_form, self._u_in, t0, t1,
                               self._Wm, self._Wc, self._gamma, self._Q, self._Qs,
                               self._mean_out, self._PL_out)
        else:
            ok = k.ekf_predict(self._mean_in, self._PL_in, self.sqrt_form, self._u_in, t0, t1,
                               k.jacobian_route, self._Q, self._Qs, self._mean_out,
                               self._PL_out, self._F_out)
        if not ok:
            return None
        self.filter.engine_steps += 1
        return self._estimate()

    def output(self, x, u, t: float):
        """``h(x, u, t)`` for one state, or ``None`` to take the Python path."""
        if not self.kernel.live:
            return None
        self.mean_in[:] = x
        self.u_in[:u.shape[0]] = u
        if not self.kernel.output(self._mean_in, self._u_in, t, self._z_out):
            return None
        return self.z_out[:self.filter.model.ny].copy()

    @property
    def records(self) -> bool:
        """Whether :meth:`run_rows` can write the smoother's record."""
        return hasattr(self.kernel, "record_smoothing")

    def run_rows(self, k0: int, times, U, Y, R_rows, rec, links=None) -> int:
        """Rows ``k0 ..`` of :func:`~fmukf.filters.run_filter` in one compiled call.

        ``R_rows`` ``(K, ny)``: each row's measurement variances, or ``None`` (the
        filter's ``R``). ``rec``: run_filter's result columns
        (:class:`~fmukf.filters.run_columns.RunColumns`), filled row by row; ``links``
        ``(K, 2 n + 2 n^2)`` (:attr:`records`), the smoother's link into each row predicted
        to (prior mean, gain and more; see ``fe_model.smooth_rec`` in engine.h). Returns the first row not done; the filter then
        holds the estimate before it, so the Python path can redo that row (and
        raise or repair as it always does).
        """
        f, k = self.filter, self.kernel
        if not self._load(f._est):
            return k0
        K = times.shape[0]
        if R_rows is not None:   # a non-positive variance: the Python path refuses that row
            bad = np.flatnonzero(~np.all(R_rows[k0:] > 0.0, axis=1))
            if bad.size:
                K = k0 + int(bad[0])
                if K == k0:
                    return k0
        a = self._run_args()
        a.t, a.U, a.Y = _addr(times), _addr(U), _addr(Y)
        (a.means, a.covs, a.outs, a.innov, a.Sout, a.nis, a.dof, a.loglik,
         a.gated) = rec.addresses
        a.Rrows = None if R_rows is None else _addr(R_rows)
        done = k0
        if links is not None:
            k.record_smoothing(_addr(links))
        try:
            while done < K:   # in chunks, so that Ctrl-C (checked between them) stops a long run
                a.k0, a.K = done, min(K, done + RUN_CHUNK)
                done = k.run_packed(self._run_ref)
                if a.lost:   # the gate's recovery rule started at row done - 1: say so
                    f._warn_lost(rec.views()[8][done - 1] & (f._gate_off != 0),
                                 float(times[done - 1]))
                elif done < a.K:
                    break
        finally:
            if links is not None:
                k.record_smoothing(None)
        if done > k0:
            f.engine_steps += 2 * (done - k0) - (1 if k0 == 0 else 0)
            f.engine_rows += done - k0
            est = self._estimate_from(self.mean_in, self.PL_in)
            f._set(est, U[done - 1].copy(), float(times[done - 1]))
            f._output_cache = (est, rec.row(2, done - 1))
        return done

    def _run_args(self):
        """The kernel's ``fe_run_args`` for :meth:`run_rows` with this filter's constants
        filled in (made once; each run sets its rows and result arrays)."""
        a = self.__dict__.get("_run_struct")
        if a is None:
            a = self._run_struct = self._setup.run_struct(self.filter, self.kernel)
            self._run_ref = ctypes.byref(a)
        return a

    def _estimate_from(self, mean, PL):
        """The estimate from copies of the core's results (a square-root factor from the
        core is lower triangular by construction: tria and the rank-one sweeps write only
        the lower triangle of a zeroed factor)."""
        return _owned(SqrtGaussianEstimate if self.sqrt_form else GaussianEstimate,
                      mean.copy(), PL.copy())

    def _mask_buffers(self, mask, R_m):
        """``(R_m, R^(1/2), Ls)`` buffers and pointers for this measured set, made once
        (per update where the update has its own ``R``)."""
        key = mask.tobytes()
        per_update = self.filter._R_key is not None
        got = None if per_update else self._per_mask.get(key)
        if got is None:
            Rm = np.ascontiguousarray(R_m, dtype=float)
            Rs = np.ascontiguousarray(self.filter._R_sqrt(mask, R_m), dtype=float)
            Ls = np.zeros(Rm.shape)
            got = (Rm, Rs, Ls, Rm.ctypes.data, Rs.ctypes.data, Ls.ctypes.data)
            if not per_update:
                self._per_mask[key] = got
        return got

    def correct(self, est, y, mask, R_m, u, t: float):
        """The :class:`~fmukf.filters.base.Correction`, or ``None`` to take the Python path."""
        if not self._load(est, u):
            return None
        k = self.kernel
        ny = y.shape[0]
        self.y_in[:ny] = y
        self.mask_in[:ny] = mask
        Rm, Rs, Ls, pRm, pRs, pLs = self._mask_buffers(mask, R_m)
        if self.unscented:
            ok = k.ukf_update(self._mean_in, self._PL_in, self.sqrt_form, self._u_in, t,
                              self._y_in, self._mask_in, pRm, pRs, self._Wm, self._Wc,
                              self._gamma, self._mean_out, self._PL_out, self._z_out, pLs,
                              self._stats)
        else:
            ok = k.ekf_update(self._mean_in, self._PL_in, self.sqrt_form, self._u_in, t,
                              self._y_in, self._mask_in, pRm, pRs,
                              getattr(self.filter, "joseph", True), k.output_route,
                              self._mean_out, self._PL_out, self._z_out, pLs, self._stats)
        if not ok:
            return None
        self.filter.engine_steps += 1
        return Correction(self._estimate(), self.z_out[:ny].copy(), Ls.copy(),
                          (float(self.stats[0]), float(self.stats[1])))


def fused_run(filt) -> FilterKernel | None:
    """The kernel for a whole :func:`~fmukf.filters.run_filter` loop, or ``None``
    (:func:`fmukf.filters.run._fused` first checks that the shared filter base has exactly
    the options the compiled loop implements)."""
    return filt._compiled()


def filter_kernel(filt) -> FilterKernel | None:
    """A :class:`FilterKernel` for a stock filter (``compiled_core`` set in its own class
    body; for the UKFs with Merwe's scaled sigma points) whose model has a compiled kernel,
    else ``None``."""
    if not vars(type(filt)).get("compiled_core", False):
        return None
    points = getattr(filt, "points", None)
    if points is not None and type(points) is not MerweScaledSigmaPoints:
        return None
    kernel = filt.model.compiled_kernel()
    return None if kernel is None else FilterKernel(filt, kernel)


def refusal(filt) -> str | None:
    """Why :func:`filter_kernel` gives ``filt`` no compiled steps, in one phrase (``None``:
    it does)."""
    if not vars(type(filt)).get("compiled_core", False):
        return (f"the filter {type(filt).__name__} has no compiled steps (the core runs "
                f"ukf, ukf-sr, ekf and ekf-sr)")
    points = getattr(filt, "points", None)
    if points is not None and type(points) is not MerweScaledSigmaPoints:
        return (f"the UKF's sigma points are {type(points).__name__}, not Merwe's scaled "
                f"points (the core's)")
    if filt._smoothing_links is not None:
        return "a smoothing record is kept, which the Python steps write"
    return filt.model.compiled_refusal()
