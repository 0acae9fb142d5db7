"""The interface all filters share, and the bookkeeping around their numerics.

A filter holds its options (model, noise covariances, bounds, repair policy) and
one evolving estimate. Time step ``k`` follows the design's convention::

    predict(u[k-1], t[k-1], t[k])    # u held over [t(k-1), t(k)]; then
                                     # model.follow(mean, ...) carries the model's hidden
                                     # (discrete) state along the mean
    update(y[k], u[k], t[k])         # u[k] only matters for direct feedthrough in h

To add a filter you must:

1. implement :meth:`Filter._initial_estimate` (dense or square-root form);
2. implement :meth:`Filter._predict` returning the prior at ``t1``;
3. implement :meth:`Filter._correct` returning a :class:`Correction` over the
   measured outputs only;
4. list the constructor options it accepts beyond the common ones in
   ``options`` (the registry warns about options a method ignores).
"""

from __future__ import annotations

import dataclasses
import math
from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import ClassVar, Literal

import numpy as np

from fmukf.errors import CovarianceError, IntegrationError
from fmukf.filters.compiled import filter_kernel
from fmukf.filters.estimates import Correction, Estimate, GaussianEstimate, SqrtGaussianEstimate
from fmukf.filters.gating import DEFAULT_GATE, DEFAULT_GATE_LIMIT, GateLike, GateMode, \
    InnovationGate
from fmukf.filters.linalg import (
    cholesky_lower,
    clip_to_positive_definite,
    log_det_from_chol,
    whiten,
)
from fmukf.filters.noise import CovarianceLike, as_covariance, psd_sqrt
from fmukf.models.base import Model

Repair = Literal["raise", "clip"]

_LOG_2PI = math.log(2.0 * math.pi)

R_RESOLUTION = 1e-24
"""Smallest ``R_jj / (H P0 H^T)_jj`` a filter accepts. The posterior standard deviation
of that output is then about ``1e-12`` of its prior one, which a square-root filter's
QR still resolves (``eps = 2.2e-16``); far below (``R = 1e-300``) nothing survives
double precision. Plain filters lose definiteness already near ``eps |P|`` and say so
with a :class:`~fmukf.errors.CovarianceError`; use their square-root variants there."""

R_HINT = ("a zero measurement variance makes the innovation covariance singular as soon as the "
          "filter is sure of that output; give a tiny positive variance (e.g. 1e-12 times the "
          "output's squared scale) instead")


@dataclass(frozen=True, eq=False)
class UpdateResult:
    """What one measurement update saw and did.

    Over the ``m`` measured elements (``measured`` is the mask; ``y`` NaN = not measured)::

        nu  = y - y_hat                                  innovation
        S   = cov(nu)                                    innovation covariance
        NIS = nu^T S^-1 nu                               ~ chi2(m) for a consistent filter
        log_likelihood = -0.5 (NIS + log det(2 pi S))

    ``innovation`` is ``(ny,)`` and ``innovation_cov`` ``(ny, ny)``, NaN in the
    unmeasured elements' entries. An all-NaN ``y`` is a pure prediction:
    ``nis`` is NaN, ``nis_dof`` 0 and ``log_likelihood`` 0 (an empty product of
    densities).

    ``gated`` ``(ny,)`` marks the elements the innovation gate rejected
    (:mod:`fmukf.filters.gating`): they were measured but not used; their
    ``innovation`` and the diagonal of ``innovation_cov`` are kept, and ``nis``,
    ``nis_dof`` and ``log_likelihood`` cover the used elements only.
    """

    time: float
    measured: np.ndarray
    predicted_output: np.ndarray
    innovation: np.ndarray
    innovation_cov: np.ndarray
    nis: float
    nis_dof: int
    log_likelihood: float
    estimate: GaussianEstimate
    gated: np.ndarray | None = None

    def __post_init__(self):
        if self.gated is None:
            object.__setattr__(self, "gated", np.zeros(np.shape(self.measured), dtype=bool))
        for f in ("measured", "predicted_output", "innovation", "innovation_cov", "gated"):
            a = getattr(self, f)
            if not (isinstance(a, np.ndarray) and a.base is None and not a.flags.writeable):
                a = np.array(a, copy=True)   # an array read-only that owns its data is kept
                a.flags.writeable = False
            object.__setattr__(self, f, a)

    def __getattr__(self, name: str):
        # a result of the online step on the compiled core (fmukf.filters.online_step)
        # makes its arrays and numbers from the step's read-only snapshot on first access
        source = self.__dict__.get("_source")
        if source is None or name not in _LAZY_FIELDS:
            raise AttributeError(f"{type(self).__name__!r} object has no attribute {name!r}")
        value = source[0].array(source, name)
        object.__setattr__(self, name, value)
        return value


_LAZY_FIELDS = frozenset(("measured", "predicted_output", "innovation", "innovation_cov",
                          "gated", "estimate", "nis", "nis_dof", "log_likelihood"))
del UpdateResult.gated   # its default lives in __init__: a lazy result's comes from __getattr__


_UNRESOLVED = object()
"""``Filter._engine`` before :meth:`Filter._compiled` has asked for the compiled core."""


def _all_finite(a: np.ndarray) -> bool:
    """``np.isfinite(a).all()`` for a 1-D float array, cheaper for the short vectors of one
    step: a sum is finite only where every element is (one that overflows to inf falls
    back to the element test)."""
    return math.isfinite(sum(a.tolist())) or bool(np.isfinite(a).all())


class Filter(ABC):
    """A Gaussian filter on a :class:`~fmukf.models.base.Model`.

    Parameters
    ----------
    model : Model
        the plant; the filter sees only the model contract.
    x0 : (nx,) array
        initial mean, the prior at the first update.
    P0, Q : (nx,) variances, (nx, nx) matrix, or {state name: variance}
        initial covariance (positive definite) and process noise added per
        ``predict`` call (positive semi-definite), both over ``model.state_names``.
    R : (ny,) variances, (ny, ny) matrix, or {output name: variance}
        measurement noise over ``model.output_names``, positive definite: with a zero
        variance the innovation covariance is singular once the filter is sure of
        that output, so ``R = 0`` is refused (give a tiny positive variance).
    bounds : (lower, upper) arrays, optional
        state bounds; default ``model.state_bounds``. The mean is clipped into
        them after every predict and update (the covariance is left alone);
        unscented filters also clip the sigma points before each model call, so
        they stay inside the model's domain.
    repair : "raise" or "clip"
        what to do when a covariance stops being positive definite: raise
        :class:`~fmukf.errors.CovarianceError` naming the step and time (default),
        or raise its eigenvalues to a small positive floor and log a warning.
    t0 : float
        time of ``x0``; used by :attr:`output_estimate` before the first step.
    gate : probability, per-output list or {output: probability}; False = off
        innovation gate (:class:`~fmukf.filters.gating.InnovationGate`): a measured
        element whose innovation is less likely than ``gate`` under the filter's own
        ``S`` is skipped and marked in :attr:`UpdateResult.gated`. Default 1e-9.
    gate_limit : int
        consecutive rejections of one output after which its measurements are taken
        ungated until one lies inside the gate again, with a warning (the gate cannot
        lock the filter out). Default 50.
    gate_mode : "element" or "joint"
        test each measured element on its own (default) or the sample's NIS at once.
    """

    name: ClassVar[str] = ""
    compiled_core: ClassVar[bool] = False
    """Set in the body of the stock filters whose steps the compiled core implements; a
    subclass is not one of them (it may change a hook) unless its own body sets it again."""
    options: ClassVar[tuple[str, ...]] = ()
    engine_steps: int = 0
    """predicts and updates run by the compiled core (:mod:`fmukf.engine`)"""
    engine_rows: int = 0
    """rows of :func:`~fmukf.filters.run_filter` run whole by the core's loop (``fe_run``)"""
    common_options: ClassVar[tuple[str, ...]] = ("bounds", "repair", "t0", "gate", "gate_mode",
                                                 "gate_limit")
    _engine: object = _UNRESOLVED
    """the compiled core's steps (:meth:`_compiled`), until resolved the class's marker"""

    def __init__(self, model: Model, x0, P0: CovarianceLike, Q: CovarianceLike, R: CovarianceLike,
                 *, bounds: tuple[np.ndarray, np.ndarray] | None = None, repair: Repair = "raise",
                 t0: float = 0.0, gate: GateLike = DEFAULT_GATE, gate_mode: GateMode = "element",
                 gate_limit: int = DEFAULT_GATE_LIMIT):
        if not isinstance(model, Model):
            raise TypeError(f"model must be a fmukf.models.Model, got {type(model).__name__}")
        self.model = model
        x0 = np.asarray(x0, dtype=float).reshape(-1)
        if x0.shape != (model.nx,):
            raise ValueError(f"x0 must have {model.nx} elements, one per state "
                             f"({', '.join(model.state_names)}), got {x0.shape[0]}")
        for name, v in zip(model.state_names, x0):
            if not np.isfinite(v):
                raise ValueError(f"x0: initial value of state {name!r} must be finite, got {v}")
        P0m = as_covariance(P0, model.state_names, "P0", what="state", positive=True)
        self.Q = as_covariance(Q, model.state_names, "Q", what="state")
        self.R = as_covariance(R, model.output_names, "R", what="output", positive=True,
                               hint=R_HINT)
        self.gate = InnovationGate(gate, model.output_names, gate_mode, gate_limit)
        self._gate_run = np.zeros(model.ny, dtype=np.int32)
        self._gate_off = np.zeros(model.ny, dtype=np.uint8)
        self.Q_sqrt = psd_sqrt(self.Q)
        for a in (self.Q, self.R, self.Q_sqrt):
            a.flags.writeable = False
        if repair not in ("raise", "clip"):
            raise ValueError(f"repair must be 'raise' or 'clip', got {repair!r}")
        self.repair = repair
        self.lower, self.upper = self._check_bounds(bounds)
        self.lower.flags.writeable = self.upper.flags.writeable = False
        self._has_bounds = bool(np.any(np.isfinite(self.lower)) or np.any(np.isfinite(self.upper)))
        if np.any(x0 < self.lower) or np.any(x0 > self.upper):
            bad = int(np.flatnonzero((x0 < self.lower) | (x0 > self.upper))[0])
            raise ValueError(f"x0: state {model.state_names[bad]!r} = {x0[bad]} lies outside its "
                             f"bounds [{self.lower[bad]}, {self.upper[bad]}]")
        self._R_sqrt_cache: dict[bytes, np.ndarray] = {}
        self._R_block_cache: dict[bytes, np.ndarray] = {}
        self._R_key: bytes | None = None
        self._t = float(t0)
        self._u = np.zeros(model.nu) if model.nu == 0 else None
        self._output_cache: tuple[object, np.ndarray] | None = None
        self._est: Estimate = self._initial_estimate(x0, P0m)
        self._check_R_resolution(x0, P0m)
        # record for smoothers (fmukf.filters.smoother): None = off
        self._smoothing_links: list | None = None
        self._smoothing_step: dict | None = None

    def _check_R_resolution(self, x0: np.ndarray, P0: np.ndarray) -> None:
        """Refuse an ``R`` far below the prior output variance (see :data:`R_RESOLUTION`)."""
        try:
            _, H = self.model.output_jacobian(x0, np.zeros(self.model.nu), self._t)
        except Exception:       # noqa: BLE001 - a model that cannot be evaluated here is
            return              # checked at its first update instead
        H = np.asarray(H, dtype=float)
        s0 = np.einsum("ij,jk,ik->i", H, P0, H)
        r = np.diag(self.R)
        bad = np.flatnonzero(np.isfinite(s0) & (r < R_RESOLUTION * s0))
        if bad.size:
            j = int(bad[0])
            raise ValueError(
                f"R: variance of output {self.model.output_names[j]!r} is {r[j]:.3g}, below "
                f"{R_RESOLUTION:g} times its prior variance H P0 H^T = {s0[j]:.3g}: the filter "
                f"cannot represent a posterior that precise in double precision; use "
                f"R >= {R_RESOLUTION * s0[j]:.3g}")

    # ---- public interface ------------------------------------------------------
    def predict(self, u, t0: float, t1: float) -> GaussianEstimate:
        """Prior at ``t1`` from the estimate at ``t0`` with ``u`` held over ``[t0, t1]``."""
        if self._smoothing_links is None:
            try:
                online = self._online_steps
            except AttributeError:
                online = self._online()
            if online is not None and (prior := online.predict(u, t0, t1)) is not None:
                return prior
        u = self._check_input(u)
        t0, t1 = float(t0), float(t1)
        if not t1 > t0:
            raise ValueError(f"predict: t1 must be later than t0, got t0 = {t0!r}, t1 = {t1!r}")
        mean = self._est.mean
        est = self._predict(self._est, u, t0, t1)
        self.model.follow(mean, u, t0, t1)
        self._set(self._clip_mean(est), u, t1)
        if self._smoothing_links is not None:
            self._record_link(t0, t1)
        return self.estimate

    # ---- record for smoothers ----------------------------------------------------
    def _start_smoothing_record(self) -> list:
        """From now on, each ``predict`` appends a
        :class:`~fmukf.filters.smoother.SmoothingLink` to the returned list (its
        prior and the step's Jacobian or sigma-point deviations, which ``_predict``
        leaves in ``_smoothing_step``)."""
        self._smoothing_links = []
        return self._smoothing_links

    def _stop_smoothing_record(self) -> None:
        self._smoothing_links = self._smoothing_step = None

    def _record_link(self, t0: float, t1: float) -> None:
        from fmukf.filters.smoother import SmoothingLink

        step, self._smoothing_step = self._smoothing_step or {}, None
        self._smoothing_links.append(SmoothingLink(t0, t1, self._est, **step))

    def update(self, y, u, t: float, R: CovarianceLike | None = None) -> UpdateResult:
        """Correct the estimate with measurement ``y`` at time ``t`` (NaN = not measured).

        ``R`` replaces the filter's measurement noise for this update only (a
        time-varying ``R``; same forms as the constructor's).
        """
        if R is None and self._smoothing_links is None:
            try:
                online = self._online_steps
            except AttributeError:
                online = self._online()
            if online is not None and (res := online.update(y, u, t)) is not None:
                return res
        u = self._check_input(u)
        t = float(t)
        y = self._check_measurement(y)
        measured = ~np.isnan(y)
        measured.flags.writeable = False   # UpdateResult keeps it (and the arrays below) as is
        mask = measured
        ny = self.model.ny
        m = int(np.count_nonzero(mask))
        innovation = S_full = None   # made NaN-filled where not every element is used
        if R is None:
            R_full, R_key = self.R, None
        else:
            R_full = as_covariance(R, self.model.output_names, f"R at t = {t!r}", what="output",
                                   positive=True, hint=R_HINT)
            R_key = R_full.tobytes()
        corr = nu = None
        if m:
            corr = self._correct_masked(y, mask, R_full, R_key, u, t)
            nu = (y - corr.predicted_output if m == ny
                  else y[mask] - corr.predicted_output[mask])
            gated = self.gate.reject(nu, corr.innovation_chol, mask)
            if gated.any() or self._gate_run.any() or self._gate_off.any():
                gated, lost = self.gate.follow(gated, measured, self._gate_run, self._gate_off)
                if lost.any():
                    self._warn_lost(lost, t)
            if gated.any():
                innovation, S_full = np.full(ny, np.nan), np.full((ny, ny), np.nan)
                L = corr.innovation_chol
                innovation[gated] = (y - corr.predicted_output)[gated]
                S_full[gated, gated] = np.einsum("ij,ij->i", L, L)[gated[mask]]
                mask = mask & ~gated
                m = int(np.count_nonzero(mask))
                corr = self._correct_masked(y, mask, R_full, R_key, u, t) if m else None
                nu = y[mask] - corr.predicted_output[mask] if m else None
        else:
            gated = np.zeros(ny, dtype=bool)
        gated.flags.writeable = False
        if m == 0:
            if innovation is None:
                innovation, S_full = np.full(ny, np.nan), np.full((ny, ny), np.nan)
            y_hat = self.model.output(self._est.mean, u, t)
            self._set(self._est, u, t)
            return UpdateResult(t, measured, y_hat, innovation, S_full, math.nan, 0, 0.0,
                                self.estimate, gated)
        Ls = corr.innovation_chol
        if corr.nis_and_log_det is None:
            w = whiten(Ls, nu)
            nis, log_det = float(w @ w), log_det_from_chol(Ls)
        else:
            nis, log_det = corr.nis_and_log_det
        loglik = -0.5 * (nis + m * _LOG_2PI + log_det)
        if m == ny:
            innovation, S_full = nu, Ls @ Ls.T
        else:
            if innovation is None:
                innovation, S_full = np.full(ny, np.nan), np.full((ny, ny), np.nan)
            innovation[mask] = nu
            S_full[np.ix_(mask, mask)] = Ls @ Ls.T
        innovation.flags.writeable = S_full.flags.writeable = False
        self._set(self._clip_mean(corr.estimate), u, t)
        return UpdateResult(t, measured, corr.predicted_output, innovation, S_full, nis, m,
                            loglik, self.estimate, gated)

    def _warn_lost(self, lost: np.ndarray, t: float, stacklevel: int = 3) -> None:
        """Say that the gate stopped rejecting the outputs ``lost`` at ``t`` (the warning
        names the line ``stacklevel - 1`` calls up, the caller of ``update``)."""
        import warnings

        names = ", ".join(repr(self.model.output_names[i]) for i in np.flatnonzero(lost))
        warnings.warn(f"{self.name}: the innovation gate rejected {names} {self.gate.limit} "
                      f"samples in a row (to t = {t!r}): the filter may have lost track, so "
                      f"those measurements are taken ungated until one lies inside the gate "
                      f"again (check init, P0, Q and R)", RuntimeWarning, stacklevel=stacklevel)

    def _correct_masked(self, y, mask, R_full, R_key, u, t) -> Correction:
        self._R_key = R_key
        R_m = self._R_block(mask) if R_key is None else R_full[np.ix_(mask, mask)]
        return self._correct(self._est, y, mask, R_m, u, t)

    def step(self, t0: float, t1: float, u, y, u1=None, R: CovarianceLike | None = None
             ) -> UpdateResult:
        """``predict(u, t0, t1)`` then ``update(y, u1, t1, R)``; ``u1`` defaults to ``u``.

        ``u`` is the input held over ``[t0, t1]``; ``u1`` the input at ``t1``, which
        matters only for outputs with direct feedthrough.
        """
        if R is None and self._smoothing_links is None:
            try:
                online = self._online_steps
            except AttributeError:
                online = self._online()
            if online is not None and (res := online.step(t0, t1, u, y, u1)) is not None:
                return res
        self.predict(u, t0, t1)
        return self.update(y, u if u1 is None else u1, t1, R)

    @property
    def estimate(self) -> GaussianEstimate:
        """Current estimate as ``N(mean, cov)``."""
        est = self._est
        return est if isinstance(est, GaussianEstimate) else est.to_gaussian()

    @property
    def mean(self) -> np.ndarray:
        return self._est.mean

    @property
    def cov(self) -> np.ndarray:
        return self._est.cov

    @property
    def std(self) -> np.ndarray:
        return self._est.std

    @property
    def chol(self) -> np.ndarray:
        """Lower Cholesky factor of :attr:`cov` (the held factor in square-root filters)."""
        est = self._est
        if isinstance(est, SqrtGaussianEstimate):
            return est.chol
        return cholesky_lower(est.cov, f"{self.name} covariance at t = {self._t!r}")

    @property
    def time(self) -> float:
        """Time of the current estimate."""
        return self._t

    @property
    def output_estimate(self) -> np.ndarray:
        """Model outputs at the current mean, ``h(mean, u, t)`` with the last input and time."""
        if self._output_cache is None or self._output_cache[0] is not self._est:
            u = self._u
            if u is None:
                u = np.zeros(self.model.nu)
            elif type(u) is not np.ndarray:   # an online step's estimate: its row's input
                u = self._u = u._row_input()
            fast = self._compiled()
            y = None if fast is None else fast.output(self._est.mean, u, self._t)
            if y is None:
                y = self.model.output(self._est.mean, u, self._t)
            self._output_cache = (self._est, y)
        return self._output_cache[1]

    # ---- hooks ------------------------------------------------------------------
    @abstractmethod
    def _initial_estimate(self, x0: np.ndarray, P0: np.ndarray) -> Estimate:
        """The estimate in this filter's representation."""

    @abstractmethod
    def _predict(self, est: Estimate, u: np.ndarray, t0: float, t1: float) -> Estimate:
        """Prior at ``t1``."""

    @abstractmethod
    def _correct(self, est: Estimate, y: np.ndarray, mask: np.ndarray, R_m: np.ndarray,
                 u: np.ndarray, t: float) -> Correction:
        """Posterior given the measured elements ``y[mask]`` (``R_m`` their noise covariance)."""

    # ---- helpers for subclasses ------------------------------------------------
    def _compiled(self):
        """The compiled core's steps for this filter (resolved once), or ``None``; ``None``
        too while a smoothing record is kept (the Python steps keep it)."""
        if self._smoothing_links is not None:
            return None
        engine = self._engine
        if engine is _UNRESOLVED:
            engine = self._engine = filter_kernel(self)
        return engine

    def _online(self):
        """The one-call online steps on the compiled core
        (:class:`~fmukf.filters.online_step.OnlineStep`, resolved once), or ``None``; ask
        only while no smoothing record is kept."""
        try:
            return self._online_steps
        except AttributeError:
            from fmukf.filters.online_step import online_step

            cls = type(self)   # a subclass with its own predict / update keeps them
            shared = cls.predict is Filter.predict and cls.update is Filter.update
            self._online_steps = online_step(self, UpdateResult) if shared else None
            return self._online_steps

    def compiled_refusal(self) -> str | None:
        """Why this filter's steps take the Python path (one phrase), ``None`` where they
        run on the compiled core."""
        if self._compiled() is not None:
            return None
        from fmukf.filters.compiled import refusal

        return refusal(self)

    def _factor(self, P: np.ndarray, what: str) -> tuple[np.ndarray, np.ndarray]:
        """``(P, L)``, ``P = L L^T``, repairing ``P`` first if asked to; else raise."""
        try:
            return P, cholesky_lower(P, what)
        except CovarianceError:
            if self.repair != "clip" or not np.all(np.isfinite(P)):
                raise
        P = clip_to_positive_definite(P, what)
        return P, cholesky_lower(P, what)

    def _check_chol(self, L: np.ndarray, what: str) -> np.ndarray:
        """A triangular factor must be finite with a positive diagonal (a PD product)."""
        d = np.diag(L)
        if np.all(np.isfinite(L)) and np.all(d > 0):
            return L
        if not np.all(np.isfinite(L)):
            raise CovarianceError(f"{what}: square-root factor has non-finite entries")
        if self.repair == "clip":
            return self._factor(L @ L.T, what)[1]
        raise CovarianceError(f"{what}: square-root factor is singular "
                              f"(smallest diagonal entry {float(np.min(np.abs(d))):.3e})")

    def _R_block(self, mask: np.ndarray) -> np.ndarray:
        """``R`` over the measured outputs (read-only), cached per mask."""
        key = mask.tobytes()
        R_m = self._R_block_cache.get(key)
        if R_m is None:
            R_m = self.R[np.ix_(mask, mask)]
            R_m.flags.writeable = False
            self._R_block_cache[key] = R_m
        return R_m

    def _R_sqrt(self, mask: np.ndarray, R_m: np.ndarray) -> np.ndarray:
        """A square root of the measured outputs' noise block, cached per mask."""
        if self._R_key is not None:       # a per-update R: not cached
            return psd_sqrt(R_m)
        key = np.packbits(mask).tobytes() + bytes([mask.size % 256])
        S = self._R_sqrt_cache.get(key)
        if S is None:
            S = psd_sqrt(R_m)
            self._R_sqrt_cache[key] = S
        return S

    def _check_propagated(self, X1: np.ndarray, X0: np.ndarray, t1: float) -> np.ndarray:
        """Raise :class:`IntegrationError` if ``model.propagate`` gave a non-finite state."""
        X1 = np.asarray(X1, dtype=float)
        bad = ~np.all(np.isfinite(X1.reshape(-1, self.model.nx)), axis=1)
        if np.any(bad):
            i = int(np.flatnonzero(bad)[0])
            which = f" for sigma point {i}" if X1.ndim == 2 else ""
            raise IntegrationError(f"{self.name} predict: model.propagate returned a non-finite "
                                   f"state{which}", time=t1,
                                   state=np.asarray(X0).reshape(-1, self.model.nx)[i])
        return X1

    def _clip_points(self, X: np.ndarray) -> np.ndarray:
        return np.clip(X, self.lower, self.upper) if self._has_bounds else X

    def _where(self, step: str, t0: float, t1: float | None = None) -> str:
        if t1 is None:
            return f"{self.name} {step} at t = {t0!r}"
        return f"{self.name} {step} from t = {t0!r} to t = {t1!r}"

    # ---- internals --------------------------------------------------------------
    def _set(self, est: Estimate, u: np.ndarray, t: float) -> None:
        self._est = est
        self._u = u
        self._t = t

    def _clip_mean(self, est: Estimate) -> Estimate:
        if not self._has_bounds:
            return est
        clipped = np.clip(est.mean, self.lower, self.upper)
        if np.array_equal(clipped, est.mean):
            return est
        return dataclasses.replace(est, mean=clipped)

    def _check_bounds(self, bounds) -> tuple[np.ndarray, np.ndarray]:
        nx = self.model.nx
        if bounds is None:
            lo, hi = self.model.state_bounds
        else:
            try:
                lo, hi = bounds
            except (TypeError, ValueError):
                raise ValueError("bounds must be a pair (lower, upper) of arrays, "
                                 "one value per state") from None
        lo = np.broadcast_to(np.asarray(lo, dtype=float), (nx,)).copy()
        hi = np.broadcast_to(np.asarray(hi, dtype=float), (nx,)).copy()
        for i, name in enumerate(self.model.state_names):
            if np.isnan(lo[i]) or np.isnan(hi[i]) or lo[i] > hi[i]:
                raise ValueError(f"bounds of state {name!r} must satisfy lower <= upper, "
                                 f"got [{lo[i]}, {hi[i]}]")
        return lo, hi

    def _check_input(self, u) -> np.ndarray:
        model = self.model
        if u is None:
            if model.nu == 0:
                return np.zeros(0)
            raise ValueError(f"input u is required: {model.nu} values "
                             f"({', '.join(model.input_names)})")
        u = np.asarray(u, dtype=float).reshape(-1)
        if u.shape[0] != model.nu:
            raise ValueError(f"input u must have {model.nu} elements "
                             f"({', '.join(model.input_names) or 'none'}), got {u.shape[0]}")
        if not _all_finite(u):
            bad = int(np.flatnonzero(~np.isfinite(u))[0])
            raise ValueError(f"input {model.input_names[bad]!r} must be finite, got {u[bad]}")
        return u

    def _check_measurement(self, y) -> np.ndarray:
        model = self.model
        y = np.asarray(y, dtype=float).reshape(-1)
        if y.shape[0] != model.ny:
            raise ValueError(f"measurement y must have {model.ny} elements "
                             f"({', '.join(model.output_names)}), got {y.shape[0]}")
        if not _all_finite(y) and np.isinf(y).any():   # NaN (not measured) is fine
            bad = int(np.flatnonzero(np.isinf(y))[0])
            raise ValueError(f"measurement of output {model.output_names[bad]!r} is infinite; "
                             f"use NaN for 'not measured'")
        return y
