"""Joint state and parameter estimation: the plant's state augmented with its parameters.

A filter estimates ``z = (x, zeta)``: the plant's states ``x`` and, per estimated
parameter ``theta_j``, an unconstrained coordinate ``zeta_j`` with
``theta_j = g_j(zeta_j)`` (:class:`ParameterTransform`, as dynamax's
``ParameterProperties(constrainer=...)``):

* no bounds: ``theta = zeta``;
* ``min`` only: ``theta = min + exp(zeta)``; ``max`` only: ``theta = max - exp(zeta)``;
* ``min`` and ``max``: ``theta = min + (max - min) / (1 + exp(-zeta))`` (logit).

Every sigma point and finite-difference column therefore evaluates the FMU inside
``[min, max]``. The parameters follow a random walk,
``zeta(t1) = zeta(t0) + w``, ``w ~ N(0, Q_zeta)`` (the filter adds ``Q`` once per
filter period, as for the states). :class:`ParameterAugmentedModel` runs each
batch member with its own ``theta`` (the base model's ``propagate_with`` /
``output_with``; members that share values share one batch).

EKF Jacobians of the augmented map::

    F = [[dx1/dx, dx1/dzeta],      H = [dh/dx, dh/dzeta]
         [0,      I        ]]

``dx1/dx`` (and ``dh/dx``) come from the base model's own route (sensitivities
through the integrator from directional derivatives where the FMU has them);
``dx1/dzeta`` and ``dh/dzeta`` by central differences of the base model run with
``zeta_j +- h_j`` (FMI 2 Model Exchange offers no directional derivatives with
respect to parameters).

Physical units (:meth:`ParameterAugmentedModel.to_physical`): by the delta method,
``theta = g(mean zeta)`` (the median of ``theta`` when ``zeta`` is Gaussian) and
``cov theta = G P G^T`` with ``G = diag(g'(mean zeta))``, so ``sd theta = |g'| sd zeta``.
The spec's ``P0`` and ``Q`` of a parameter are physical variances, converted the
same way at the initial value: ``var zeta = var theta / g'(zeta0)^2``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Sequence

import numpy as np

from fmukf.errors import FMUError
from fmukf.models.base import FDMethod, Model, fd_steps

__all__ = ["ParameterAugmentedModel", "ParameterTransform", "physical_run"]


def _exp(z: np.ndarray) -> np.ndarray:
    """``exp`` per element by the C library (:func:`math.exp`), the function the compiled
    core calls, so that both paths write the same parameter values into the FMU (NumPy's
    vectorized ``exp`` differs from it in the last bit for some arguments); ``inf`` on
    overflow, as NumPy's. ``expit`` (SciPy) is ``1 / (1 + exp(-z))`` with the same ``exp``."""
    def one(v: float) -> float:
        try:
            return math.exp(v)
        except OverflowError:
            return math.inf

    return np.array([one(v) for v in z.reshape(-1)], dtype=float).reshape(z.shape)


@dataclass(frozen=True)
class ParameterTransform:
    """``theta = g(zeta)`` mapping the real line onto ``[min, max]`` (see the module)."""

    min: float | None = None
    max: float | None = None

    def __post_init__(self):
        for b in (self.min, self.max):
            if b is not None and not math.isfinite(b):
                raise ValueError(f"parameter bounds must be finite, got {b!r}")
        if self.min is not None and self.max is not None and not self.min < self.max:
            raise ValueError(f"max = {self.max!r} must exceed min = {self.min!r}")

    @property
    def kind(self) -> str:
        """``"identity"``, ``"log"`` (one bound) or ``"logit"`` (both)."""
        if self.min is None and self.max is None:
            return "identity"
        return "logit" if self.min is not None and self.max is not None else "log"

    def to_physical(self, zeta):
        """``theta = g(zeta)``, inside ``[min, max]`` (clipped for rounding only)."""
        z = np.asarray(zeta, dtype=float)
        if self.min is not None and self.max is not None:
            from scipy.special import expit   # SciPy when used: not at start-up

            theta = self.min + (self.max - self.min) * expit(z)
            return np.clip(theta, self.min, self.max)
        if self.min is not None:
            return self.min + _exp(z)
        if self.max is not None:
            return self.max - _exp(z)
        return z.copy()

    def to_unconstrained(self, theta):
        """``zeta = g^-1(theta)``; ``theta`` must lie strictly inside ``(min, max)``."""
        th = np.asarray(theta, dtype=float)
        lo = -np.inf if self.min is None else self.min
        hi = np.inf if self.max is None else self.max
        if not np.all((th > lo) & (th < hi)):
            raise ValueError(f"parameter value(s) {th.tolist()} must lie strictly inside "
                             f"({lo}, {hi}) for the {self.kind} transform")
        if self.min is not None and self.max is not None:
            from scipy.special import logit

            return logit((th - self.min) / (self.max - self.min))
        if self.min is not None:
            return np.log(th - self.min)
        if self.max is not None:
            return np.log(self.max - th)
        return th.copy()

    def derivative(self, zeta):
        """``g'(zeta) = d theta / d zeta``."""
        z = np.asarray(zeta, dtype=float)
        if self.min is not None and self.max is not None:
            from scipy.special import expit

            s = expit(z)
            return (self.max - self.min) * s * (1.0 - s)
        if self.min is not None:
            return np.exp(z)
        if self.max is not None:
            return -np.exp(z)
        return np.ones_like(z)


class ParameterAugmentedModel(Model):
    """``base`` with the parameters ``names`` appended to its state (see the module).

    ``base`` must offer ``estimate_parameters``, ``set_parameters``,
    ``propagate_with`` and ``output_with`` (the FMU models do,
    :class:`~fmukf.models.fmu_plant.FmuPlant`, also through process isolation, and the
    Python plants built with ``parameters``, :mod:`fmukf.models.named_parameters`).
    ``route`` is the base model's one line on how the values reach the FMU;
    ``route_warned``: whether the base model said it as a warning already.
    Filters on it run in the compiled core (:meth:`compiled_kernel`) where the base
    model has one and the estimated parameters are tunable; fixed ones (an instance
    re-initialized per value) take the Python path.
    """

    def __init__(self, base: Model, names: Sequence[str],
                 transforms: Sequence[ParameterTransform]):
        names = tuple(names)
        if len(transforms) != len(names) or not names:
            raise ValueError("need one ParameterTransform per estimated parameter name")
        clash = [n for n in names if n in base.state_names]
        if clash:
            raise ValueError(f"parameter name(s) {clash} are also states of the model")
        if not callable(getattr(base, "estimate_parameters", None)):
            raise TypeError(f"{type(base).__name__} takes no parameters to estimate; an FMU "
                            f"model, a PythonModel or a LinearModel built with "
                            f"parameters={{name: value}} does")
        self.base = base
        self.parameter_names = names
        self.transforms = tuple(transforms)
        self.route = base.estimate_parameters(list(names))
        self.route_warned = bool(getattr(base, "route_warned", False))
        self.n_base = base.nx
        self.state_names = tuple(base.state_names) + names
        self.input_names = tuple(base.input_names)
        self.output_names = tuple(base.output_names)

    # ---- metadata ---------------------------------------------------------------------
    @property
    def state_nominals(self) -> np.ndarray:
        return np.concatenate([np.asarray(self.base.state_nominals, dtype=float),
                               np.ones(len(self.parameter_names))])

    @property
    def state_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        lo, hi = self.base.state_bounds
        n = len(self.parameter_names)
        return (np.concatenate([np.asarray(lo, dtype=float), np.full(n, -np.inf)]),
                np.concatenate([np.asarray(hi, dtype=float), np.full(n, np.inf)]))

    def compiled_kernel(self):
        """The compiled core where it applies to ``base`` and the estimated parameters are
        tunable (:func:`fmukf.engine.kernel.parameter_kernel`), else ``None``."""
        from fmukf.engine.kernel import parameter_kernel

        return parameter_kernel(self)

    def compiled_refusal(self) -> str | None:
        from fmukf.engine.kernel import parameter_refusal

        return parameter_refusal(self)

    # ---- coordinates -------------------------------------------------------------------
    def physical(self, zeta: np.ndarray) -> np.ndarray:
        """``theta = g(zeta)`` for ``(np,)`` or ``(N, np)``; an infinite value (``exp``
        overflow far outside any plausible range) raises :class:`FMUError`."""
        zeta = np.asarray(zeta, dtype=float)
        theta = np.empty_like(zeta)
        for j, tr in enumerate(self.transforms):
            theta[..., j] = tr.to_physical(zeta[..., j])
        if not np.isfinite(theta).all():
            raise FMUError(f"estimated parameter(s) {list(self.parameter_names)} left the range "
                           f"of their transforms (unconstrained values {zeta.tolist()}); "
                           f"the estimate diverged")
        return theta

    def unconstrained(self, theta: np.ndarray) -> np.ndarray:
        """``zeta = g^-1(theta)`` per parameter."""
        theta = np.asarray(theta, dtype=float)
        return np.array([tr.to_unconstrained(v) for tr, v in zip(self.transforms, theta)])

    def derivative(self, zeta: np.ndarray) -> np.ndarray:
        """``g'(zeta)`` per parameter."""
        return np.array([tr.derivative(z) for tr, z in zip(self.transforms, zeta)])

    def to_physical(self, mean: np.ndarray, cov: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(mean, cov)`` of ``(x, zeta)`` in physical units by the delta method:
        ``(x, g(zeta))`` and ``G cov G^T``, ``G = diag(1, ..., 1, g'(zeta))``."""
        mean = np.asarray(mean, dtype=float)
        n = self.n_base
        gain = np.concatenate([np.ones(n), self.derivative(mean[n:])])
        out = mean.copy()
        out[n:] = self.physical(mean[n:])
        return out, np.asarray(cov, dtype=float) * np.outer(gain, gain)

    def _split(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return X[:, :self.n_base], self.physical(X[:, self.n_base:])

    # ---- the contract ------------------------------------------------------------------
    def _propagate_batch(self, X: np.ndarray, u: np.ndarray, t0: float, t1: float) -> np.ndarray:
        Xb, theta = self._split(X)
        out = np.empty_like(X)
        out[:, :self.n_base] = self.base.propagate_with(Xb, theta, u, t0, t1)
        out[:, self.n_base:] = X[:, self.n_base:]   # random walk: the noise comes from Q
        return out

    def _output_batch(self, X: np.ndarray, u: np.ndarray, t: float) -> np.ndarray:
        Xb, theta = self._split(X)
        return self.base.output_with(Xb, theta, u, t)

    def _parameter_columns(self, fun, zeta: np.ndarray) -> np.ndarray:
        """``d fun / d zeta`` by central differences, all columns in one batch of
        ``fun(theta rows)``."""
        n = zeta.shape[0]
        h = fd_steps(zeta, np.ones(n), "central")
        E = np.diag(h)
        Y = fun(self.physical(np.vstack([zeta + E, zeta - E])))
        return (Y[:n] - Y[n:]).T / (2.0 * h)

    def propagate_jacobian(self, x: np.ndarray, u: np.ndarray | None, t0: float, t1: float,
                           method: FDMethod | None = None) -> tuple[np.ndarray, np.ndarray]:
        """``(x1, F)``: the state block from the base model's route with the parameters at
        the mean, the parameter columns by central differences (see the module)."""
        x = np.asarray(x, dtype=float).reshape(self.nx)
        u = self._check_u(u)
        n, m = self.n_base, len(self.parameter_names)
        xb, zeta = x[:n], x[n:]
        self.base.set_parameters(self.physical(zeta))
        xb1, Fx = self.base.propagate_jacobian(xb, u, t0, t1, method=method)
        Fp = self._parameter_columns(
            lambda theta: self.base.propagate_with(np.tile(xb, (theta.shape[0], 1)), theta, u,
                                                   t0, t1), zeta)
        F = np.zeros((n + m, n + m))
        F[:n, :n], F[:n, n:], F[n:, n:] = Fx, Fp, np.eye(m)
        return np.concatenate([np.asarray(xb1, dtype=float), zeta]), F

    def output_jacobian(self, x: np.ndarray, u: np.ndarray | None, t: float,
                        method: FDMethod = "central") -> tuple[np.ndarray, np.ndarray]:
        """``(y, H)``: ``dh/dx`` from the base model, ``dh/dzeta`` by central differences."""
        x = np.asarray(x, dtype=float).reshape(self.nx)
        u = self._check_u(u)
        n = self.n_base
        xb, zeta = x[:n], x[n:]
        self.base.set_parameters(self.physical(zeta))
        y, Hx = self.base.output_jacobian(xb, u, t, method=method)
        Hp = self._parameter_columns(
            lambda theta: self.base.output_with(np.tile(xb, (theta.shape[0], 1)), theta, u, t),
            zeta)
        return np.asarray(y, dtype=float), np.hstack([np.asarray(Hx, dtype=float), Hp])

    def follow(self, x: np.ndarray, u: np.ndarray | None, t0: float, t1: float) -> None:
        """The base model's :meth:`follow` along the plant part of ``x`` with the parameters
        at its parameter part in force (in the compiled core where it applies)."""
        x = np.asarray(x, dtype=float)
        base = self.base
        if getattr(base, "follow_estimate", False) and getattr(base, "_snapshot", None) \
                is not None and t1 > t0:
            kernel = self.compiled_kernel()
            if kernel is not None and kernel.follow(x, self._check_u(u), float(t0), float(t1)):
                return
        base.set_parameters(self.physical(x[self.n_base:]))
        base.follow(x[:self.n_base], u, t0, t1)

    def restart_reference(self) -> None:
        self.base.restart_reference()

    def close(self) -> None:
        close = getattr(self.base, "close", None)
        if close is not None:
            close()

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def physical_run(model: ParameterAugmentedModel, run):
    """A :class:`~fmukf.filters.FilterRun` (and its smoothed estimates) with the parameter
    part in physical units (:meth:`ParameterAugmentedModel.to_physical` per sample)."""

    def convert(means, covs):
        m = np.empty_like(means)
        c = np.empty_like(covs)
        for k in range(means.shape[0]):
            m[k], c[k] = model.to_physical(means[k], covs[k])
        return m, c, np.sqrt(np.einsum("kii->ki", c))

    means, covs, stds = convert(run.means, run.covs)
    smoothed = run.smoothed
    if smoothed is not None:
        sm, sc, ss = convert(smoothed.means, smoothed.covs)
        smoothed = replace(smoothed, means=sm, covs=sc, stds=ss)
    return replace(run, means=means, covs=covs, stds=stds, smoothed=smoothed)
