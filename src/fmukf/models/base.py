"""The model contract every filter relies on.

A model is a discrete-time system in named variables::

    x(t1) = f(x(t0), u, t0, t1)      (u held constant over [t0, t1], zero-order hold)
    y(t)  = h(x(t), u, t)

Filters call only what :class:`Model` declares. ``X`` is one state ``(nx,)`` or a
batch ``(N, nx)`` (sigma points, finite-difference perturbations); results keep
that shape. Batching is the performance hinge: a backend may loop in compiled
code or vectorize without the filters changing.

To add a backend you must:

1. set ``state_names``, ``input_names`` and ``output_names`` (tuples of str);
2. implement :meth:`Model._propagate_batch` on a ``(N, nx)`` array and
   :meth:`Model._output_batch` on ``(N, nx)`` returning ``(N, ny)``;
3. optionally override :attr:`state_nominals` and :attr:`state_bounds`, and
   :meth:`propagate_jacobian` / :meth:`output_jacobian` with something better than
   finite differences (which must then agree with :func:`fd_propagate_jacobian`);
4. if the backend has hidden state that batch members share (an FMU's modes),
   override :meth:`follow` to carry it along the filter's mean.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import Literal

import numpy as np

FDMethod = Literal["forward", "central"]
JacobianMethod = Literal["sensitivity", "forward", "central"]
JACOBIAN_METHODS: tuple[str, ...] = ("sensitivity", "forward", "central")
"""How an FMU plant's ``propagate_jacobian`` takes ``F = dx1/dx0`` (see :func:`choose_jacobian`)."""


def _as_batch(X: np.ndarray, n: int, what: str) -> tuple[np.ndarray, bool]:
    """Return ``(X as (N, n) float array, was_single)`` or raise naming ``what``."""
    X = np.asarray(X, dtype=float)
    if X.ndim == 1:
        if X.shape[0] != n:
            raise ValueError(f"{what} must have {n} elements, got shape {X.shape}")
        return X[None, :], True
    if X.ndim == 2 and X.shape[1] == n:
        return X, False
    raise ValueError(f"{what} must have shape ({n},) or (N, {n}), got {X.shape}")


def check_names(names, what: str, *, n: int | None = None, allow_empty: bool = True
                ) -> tuple[str, ...]:
    """``names`` as a tuple of distinct non-empty strings, or a ``ValueError`` naming ``what``.

    ``n`` demands exactly that many names; ``allow_empty=False`` at least one.
    """
    if isinstance(names, str):
        raise ValueError(f"{what} must be a sequence of names, got the string {names!r}")
    names = tuple(names)
    if n is not None and len(names) != n:
        raise ValueError(f"{what} must have {n} names, got {len(names)}")
    if not allow_empty and not names:
        raise ValueError(f"{what} must name at least one variable")
    bad = [v for v in names if not isinstance(v, str) or not v]
    if bad:
        raise ValueError(f"{what} must be non-empty strings, got {bad!r}")
    dup = sorted({v for v in names if names.count(v) > 1})
    if dup:
        raise ValueError(f"{what} must be unique, repeated: {dup}")
    return names


class Model(ABC):
    """Discrete-time plant ``x1 = f(x0, u, t0, t1)``, ``y = h(x, u, t)`` by name."""

    state_names: tuple[str, ...] = ()
    input_names: tuple[str, ...] = ()
    output_names: tuple[str, ...] = ()

    # ---- sizes and metadata -------------------------------------------------
    @property
    def nx(self) -> int:
        return len(self.state_names)

    @property
    def nu(self) -> int:
        return len(self.input_names)

    @property
    def ny(self) -> int:
        return len(self.output_names)

    @property
    def state_nominals(self) -> np.ndarray:
        """Typical magnitude of each state; scales finite-difference steps."""
        return np.ones(self.nx)

    @property
    def state_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """``(lower, upper)`` bounds of each state (``-inf`` / ``inf`` where none)."""
        return np.full(self.nx, -np.inf), np.full(self.nx, np.inf)

    # ---- the contract ---------------------------------------------------------
    def propagate(self, X: np.ndarray, u: np.ndarray | None, t0: float, t1: float) -> np.ndarray:
        """State(s) at ``t1`` from state(s) ``X`` at ``t0`` with ``u`` held over ``[t0, t1]``."""
        Xb, single = _as_batch(X, self.nx, "state X")
        out = self._propagate_batch(Xb, self._check_u(u), float(t0), float(t1))
        return out[0] if single else out

    def output(self, X: np.ndarray, u: np.ndarray | None, t: float) -> np.ndarray:
        """Output(s) ``y = h(x, u, t)`` for one state or a batch."""
        Xb, single = _as_batch(X, self.nx, "state X")
        out = self._output_batch(Xb, self._check_u(u), float(t))
        return out[0] if single else out

    def propagate_jacobian(self, x: np.ndarray, u: np.ndarray | None, t0: float, t1: float,
                           method: FDMethod | None = None) -> tuple[np.ndarray, np.ndarray]:
        """``(x1, F)`` with ``F = d x1 / d x0`` (default: finite differences, one batch;
        ``method`` ``None``: the backend's own choice, central differences here)."""
        return fd_propagate_jacobian(self, x, u, t0, t1, method=method or "central")

    def output_jacobian(self, x: np.ndarray, u: np.ndarray | None, t: float,
                        method: FDMethod = "central") -> tuple[np.ndarray, np.ndarray]:
        """``(y, H)`` with ``H = d h / d x`` (default: finite differences, one batch)."""
        return fd_output_jacobian(self, x, u, t, method=method)

    def compiled_kernel(self):
        """The compiled core bound to this model (:mod:`fmukf.engine`), or ``None``.

        An object of the :class:`~fmukf.filters.compiled.CompiledKernel` protocol:
        filters run whole steps through it where it applies; a backend that has none
        keeps the Python path.
        """
        return None

    def compiled_refusal(self) -> str | None:
        """Why :meth:`compiled_kernel` is ``None``, in one phrase; ``None`` where it is not."""
        if self.compiled_kernel() is not None:
            return None
        return (f"the model is a {type(self).__name__}, not an FMU in Model Exchange (the "
                f"compiled core runs those)")

    def follow(self, x: np.ndarray, u: np.ndarray | None, t0: float, t1: float) -> None:
        """Carry the model's own hidden state (an FMU's discrete state) along the filter's
        mean ``x``, predicted from ``t0`` to ``t1`` with ``u`` held. Filters call it after
        each prediction; models without hidden state do nothing (the default)."""

    def restart_reference(self) -> None:
        """Put the hidden state that :meth:`follow` carries back to where it was after the
        model was set up, for a filter that starts again from its initial estimate; models
        without hidden state do nothing (the default)."""

    @abstractmethod
    def _propagate_batch(self, X: np.ndarray, u: np.ndarray, t0: float, t1: float) -> np.ndarray:
        """Propagate a ``(N, nx)`` batch; return ``(N, nx)``."""

    @abstractmethod
    def _output_batch(self, X: np.ndarray, u: np.ndarray, t: float) -> np.ndarray:
        """Outputs of a ``(N, nx)`` batch; return ``(N, ny)``."""

    # ---- helpers ------------------------------------------------------------
    def _check_u(self, u: np.ndarray | None) -> np.ndarray:
        if u is None:
            u = np.zeros(self.nu)
        u = np.asarray(u, dtype=float).reshape(-1)
        if u.shape[0] != self.nu:
            raise ValueError(
                f"input u must have {self.nu} elements ({', '.join(self.input_names) or 'none'}), "
                f"got {u.shape[0]}")
        return u


def fd_steps(x: np.ndarray, nominals: np.ndarray, method: FDMethod) -> np.ndarray:
    """Per-component finite-difference steps.

    ``h_i = eps^(1/2) * max(|x_i|, nominal_i)`` for forward differences and
    ``eps^(1/3) * max(|x_i|, nominal_i)`` for central ones (Nocedal & Wright,
    Numerical Optimization, 2nd ed., eqs. 8.6 and 8.8), rounded so that ``x + h``
    is exactly representable.
    """
    scale = np.maximum(np.abs(x), np.abs(nominals))
    scale = np.where(scale > 0, scale, 1.0)
    eps = np.finfo(float).eps
    h = (eps ** (0.5 if method == "forward" else 1.0 / 3.0)) * scale
    return (x + h) - x


def _fd_jacobian(fun, x: np.ndarray, nominals: np.ndarray, method: FDMethod):
    """``(f(x), J)`` by finite differences, all perturbations in one batched call."""
    if method not in ("forward", "central"):
        raise ValueError(f"finite-difference method must be 'forward' or 'central', got {method!r}")
    x = np.asarray(x, dtype=float)
    n = x.shape[0]
    h = fd_steps(x, nominals, method)
    E = np.diag(h)
    if method == "forward":
        Y = fun(np.vstack([x, x + E]))
        f0 = Y[0]
        J = (Y[1:] - f0).T / h
    else:
        Y = fun(np.vstack([x, x + E, x - E]))
        f0 = Y[0]
        J = (Y[1:n + 1] - Y[n + 1:]).T / (2.0 * h)
    return f0, J


def fd_propagate_jacobian(model: Model, x: np.ndarray, u, t0: float, t1: float,
                          method: FDMethod = "central") -> tuple[np.ndarray, np.ndarray]:
    """``(x1, F)`` of ``model`` by finite differences on the discrete map."""
    return _fd_jacobian(lambda X: model.propagate(X, u, t0, t1), x, model.state_nominals, method)


def fd_output_jacobian(model: Model, x: np.ndarray, u, t: float,
                       method: FDMethod = "central") -> tuple[np.ndarray, np.ndarray]:
    """``(y, H)`` of ``model`` by finite differences on the output map."""
    return _fd_jacobian(lambda X: model.output(X, u, t), x, model.state_nominals, method)


def jacobian_costs(nx: int) -> dict[str, float]:
    """Estimated cost of ``F = dx1/dx0`` per Runge-Kutta stage, in model evaluations.

    Counted from the calls each route makes (``fe_rk_sensitivity``, ``fe_rk_propagate``):
    sensitivities one right-hand side, ``nx`` directional-derivative calls (one unit seed
    each) and the product ``J dX`` (``nx^3`` multiply-adds); forward differences ``nx + 1``
    right-hand sides of one batch; central ones ``2 nx + 1``. A directional-derivative call
    counts as one evaluation (a column of an FMU's partials costs about what its right-hand
    side does: a solve for the crane, a row sweep for the chain) and ``FLOPS_PER_EVALUATION``
    multiply-adds as one more. Call counts and sizes only, so the choice never depends on
    the machine or its load.
    """
    return {"sensitivity": 1.0 + nx + nx ** 3 / FLOPS_PER_EVALUATION,
            "forward": nx + 1.0 + nx * (nx + 1.0) / FLOPS_PER_EVALUATION,
            "central": 2.0 * nx + 1.0 + nx * (2.0 * nx + 1.0) / FLOPS_PER_EVALUATION}


FLOPS_PER_EVALUATION = 256.0
"""Multiply-adds counted as one model evaluation in :func:`jacobian_costs`."""


def choose_jacobian(nx: int, *, sensitivity_applies: bool, forced: str | None,
                    name: str, fixed_step: bool = True) -> str:
    """The route of an FMU plant's ``propagate_jacobian``: ``forced`` where given (checked),
    else the cheapest by :func:`jacobian_costs` among the routes that apply (sensitivities
    only where ``sensitivity_applies``: directional derivatives work, the plant has no events
    and the integrator has a sensitivity). By that count forward differences cost less than
    sensitivities from ``nx = 2`` on (``nx + 1`` evaluations against ``nx + 1`` and the
    product) and less than central ones always. ``fixed_step`` false (an implicit method's
    Newton iteration or an adaptive one's error control, whose tolerance a difference
    quotient over ``h = eps^(1/2)`` would amplify): sensitivities where they apply, else
    central differences, without a count.

    Forward differences are ``O(sqrt(eps))`` relative (``h = eps^(1/2) max(|x|, nominal)``),
    central ones ``O(eps^(2/3))``, sensitivities exact to rounding for the RK map.
    """
    if forced is not None:
        if forced not in JACOBIAN_METHODS:
            raise ValueError(f"jacobian must be one of {', '.join(JACOBIAN_METHODS)} (or None: "
                             f"the cheaper route for the plant), got {forced!r}")
        if forced == "sensitivity" and not sensitivity_applies:
            raise ValueError(f"{name}: jacobian='sensitivity' needs working directional "
                             f"derivatives, no events and an integrator with a sensitivity "
                             f"(explicit Runge-Kutta); use 'forward' or 'central'")
        return forced
    if not fixed_step:
        return "sensitivity" if sensitivity_applies else "central"
    costs = jacobian_costs(nx)
    if not sensitivity_applies:
        costs.pop("sensitivity")
    return min(costs, key=costs.__getitem__)
