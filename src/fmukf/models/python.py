"""A plant from plain Python callables: ``f`` (continuous) or ``F`` (discrete), and ``h``.

Continuous form: ``xdot = f(t, x, u)``, integrated over ``[t0, t1]`` with ``u`` held
(zero-order hold) by an :mod:`fmukf.integrators` method. Discrete form:
``x1 = F(x, u, t0, t1)``. Output in both: ``y = h(t, x, u)``. Note the argument
order: ``f`` and ``h`` take ``t`` first, ``F`` takes the interval last.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence

import numpy as np

from fmukf.errors import IntegrationError
from fmukf.integrators import Integrator, get_integrator
from fmukf.models.base import FDMethod, Model, check_names
from fmukf.models.named_parameters import NamedParameters


def _per_state(values, names: tuple[str, ...], what: str) -> np.ndarray:
    """A per-state vector from a sequence of ``nx`` numbers or a ``{name: value}`` mapping."""
    if isinstance(values, Mapping):
        unknown = sorted(set(values) - set(names))
        if unknown:
            raise ValueError(f"{what}: unknown state names {unknown}; states are {list(names)}")
        out = np.array([float(values.get(n, np.nan)) for n in names])
        return out
    out = np.asarray(values, dtype=float).reshape(-1)
    if out.shape[0] != len(names):
        raise ValueError(f"{what} must have {len(names)} values ({', '.join(names)}), "
                         f"got {out.shape[0]}")
    return out


class PythonModel(NamedParameters, Model):
    """Model from user callables.

    Exactly one of ``f(t, x, u) -> xdot`` and ``F(x, u, t0, t1) -> x1`` must be
    given, and ``h(t, x, u) -> y``. With ``vectorized=True``, ``f`` (or ``F``)
    takes a batch ``X`` ``(N, nx)`` and returns ``(N, nx)``; otherwise it is
    called row by row. ``integrator`` is a registry name (configured with
    ``step``, ``rtol``, ``atol``) or an :class:`~fmukf.integrators.Integrator`.
    With ``jac(t, x, u) -> df/dx`` and an integrator that supports it,
    :meth:`propagate_jacobian` integrates the sensitivity instead of finite
    differences. With ``h_jac(t, x, u) -> dh/dx`` (``(ny, nx)``),
    :meth:`output_jacobian` returns it instead of finite differences (check it once
    with :func:`fmukf.models.check_jacobian`). ``nominals`` and
    ``bounds = (lower, upper)`` are per state, as sequences or ``{name: value}`` mappings.

    With ``parameters`` (``{name: value}``) every callable takes them as a last argument
    ``p``, a dict by name: ``f(t, x, u, p)``, ``F(x, u, t0, t1, p)``, ``h(t, x, u, p)``,
    ``jac(t, x, u, p)``, ``h_jac(t, x, u, p)``; they can then be estimated with the
    states (:mod:`fmukf.models.named_parameters`, ``estimate=`` of
    :meth:`fmukf.Estimator.for_model`).
    """

    def __init__(self, *, state_names: Sequence[str], output_names: Sequence[str],
                 h: Callable, f: Callable | None = None, F: Callable | None = None,
                 input_names: Sequence[str] = (), integrator: str | Integrator = "rk4",
                 step: float | None = None, rtol: float | None = None, atol: float | None = None,
                 jac: Callable | None = None, h_jac: Callable | None = None,
                 vectorized: bool = False,
                 nominals=None, bounds=None,
                 parameters: Mapping[str, float] | None = None) -> None:
        self.state_names = check_names(state_names, "state_names", allow_empty=False)
        self.output_names = check_names(output_names, "output_names")
        self.input_names = check_names(input_names, "input_names")
        if (f is None) == (F is None):
            raise ValueError("give exactly one of f(t, x, u) -> xdot (continuous) and "
                             "F(x, u, t0, t1) -> x1 (discrete), got "
                             + ("both" if f is not None else "neither"))
        for fun, what in ((f, "f"), (F, "F"), (h, "h"), (jac, "jac"), (h_jac, "h_jac")):
            if fun is not None and not callable(fun):
                raise TypeError(f"{what} must be callable, got {type(fun).__name__}")
        if h is None:
            raise ValueError("h(t, x, u) -> y is required")
        self.f, self.F, self.h, self.jac, self.h_jac = f, F, h, jac, h_jac
        self.vectorized = bool(vectorized)
        self._init_parameters(parameters)
        self._takes_p = parameters is not None

        if F is not None:
            if jac is not None:
                raise ValueError("jac(t, x, u) is the Jacobian of f; it cannot be used with F")
            if step is not None or rtol is not None or atol is not None or not (
                    isinstance(integrator, str) and integrator == "rk4"):
                raise ValueError("integrator, step, rtol and atol configure the integration of "
                                 "f; the discrete form F(x, u, t0, t1) takes none of them")
            self.integrator = None
        elif isinstance(integrator, Integrator):
            if step is not None or rtol is not None or atol is not None:
                raise ValueError("step, rtol and atol configure an integrator given by name; "
                                 "pass them to the Integrator instance instead")
            self.integrator = integrator
        elif isinstance(integrator, str):
            self.integrator = get_integrator(integrator, step=step, rtol=rtol, atol=atol)
        else:
            raise TypeError(f"integrator must be a name or an Integrator, got {integrator!r}")

        nx = len(self.state_names)
        self._nominals = np.ones(nx)
        if nominals is not None:
            nom = _per_state(nominals, self.state_names, "nominals")
            nom = np.where(np.isnan(nom), 1.0, nom) if isinstance(nominals, Mapping) else nom
            if not np.all(np.isfinite(nom) & (nom > 0)):
                raise ValueError(f"nominals must be positive and finite, got {nom}")
            self._nominals = nom
        self._bounds = (np.full(nx, -np.inf), np.full(nx, np.inf))
        if bounds is not None:
            try:
                lo, hi = bounds
            except (TypeError, ValueError):
                raise ValueError("bounds must be a pair (lower, upper)") from None
            lo = _per_state(lo, self.state_names, "bounds lower")
            hi = _per_state(hi, self.state_names, "bounds upper")
            if isinstance(bounds[0], Mapping):
                lo = np.where(np.isnan(lo), -np.inf, lo)
            if isinstance(bounds[1], Mapping):
                hi = np.where(np.isnan(hi), np.inf, hi)
            if np.any(np.isnan(lo)) or np.any(np.isnan(hi)) or np.any(lo > hi):
                raise ValueError(f"bounds need lower <= upper for every state, got {lo}, {hi}")
            self._bounds = (lo, hi)

    # ---- metadata ----------------------------------------------------------------
    @property
    def state_nominals(self) -> np.ndarray:
        return self._nominals.copy()

    @property
    def state_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        return self._bounds[0].copy(), self._bounds[1].copy()

    @property
    def continuous(self) -> bool:
        """True for the ``f`` form (integrated), False for the discrete ``F`` form."""
        return self.f is not None

    # ---- checked calls of the user functions ---------------------------------------
    @staticmethod
    def _checked(out, shape: tuple[int, ...], what: str, t: float, x: np.ndarray) -> np.ndarray:
        """``out`` as a float array of ``shape``; raise naming ``what`` otherwise."""
        out = np.asarray(out, dtype=float)
        if out.shape != shape:
            raise ValueError(f"{what} must return an array of shape {shape}, got shape "
                             f"{out.shape}")
        if not np.all(np.isfinite(out)):
            if x.ndim == 2:  # a batch: report the first member with a non-finite row
                x = x[int(np.flatnonzero(~np.all(np.isfinite(out), axis=1))[0])]
            raise IntegrationError(f"{what} returned a non-finite value", time=t, state=x)
        return out

    def _p(self) -> tuple:
        """The callables' last argument: the parameters by name, where the model has them."""
        return (dict(self._parameters),) if self._takes_p else ()

    def _rhs(self, u: np.ndarray) -> Callable[[float, np.ndarray], np.ndarray]:
        f, nx, p = self.f, self.nx, self._p()
        if self.vectorized:
            return lambda t, X: self._checked(f(t, X, u, *p), X.shape, "f(t, X, u)", t, X)
        return lambda t, X: np.stack([self._checked(f(t, x, u, *p), (nx,), "f(t, x, u)", t, x)
                                      for x in X])

    def _jac(self, u: np.ndarray):
        nx, p = self.nx, self._p()
        return lambda t, x: self._checked(self.jac(t, x, u, *p), (nx, nx), "jac(t, x, u)",
                                          t, x)

    # ---- the contract --------------------------------------------------------------
    def _propagate_batch(self, X: np.ndarray, u: np.ndarray, t0: float, t1: float) -> np.ndarray:
        if t1 == t0:
            return X.copy()
        if self.F is not None:
            p = self._p()
            if self.vectorized:
                return self._checked(self.F(X, u, t0, t1, *p), X.shape, "F(X, u, t0, t1)", t0,
                                     X)
            return np.stack([self._checked(self.F(x, u, t0, t1, *p), (self.nx,),
                                           "F(x, u, t0, t1)", t0, x) for x in X])
        jac = None if self.jac is None else self._jac(u)
        return self.integrator.integrate(self._rhs(u), t0, t1, X, jac=jac).X

    def _output_batch(self, X: np.ndarray, u: np.ndarray, t: float) -> np.ndarray:
        p = self._p()
        return np.stack([self._checked(self.h(t, x, u, *p), (self.ny,), "h(t, x, u)", t, x)
                         for x in X]).reshape(X.shape[0], self.ny)

    def output_jacobian(self, x: np.ndarray, u: np.ndarray | None, t: float,
                        method: FDMethod = "central") -> tuple[np.ndarray, np.ndarray]:
        """``(y, H)``; ``H = h_jac(t, x, u)`` when given, else finite differences."""
        if self.h_jac is None:
            return super().output_jacobian(x, u, t, method=method)
        x = np.asarray(x, dtype=float)
        if x.shape != (self.nx,):
            raise ValueError(f"state x must have {self.nx} elements, got shape {x.shape}")
        u = self._check_u(u)
        t = float(t)
        y = self._output_batch(x[None, :], u, t)[0]
        H = self._checked(self.h_jac(t, x, u, *self._p()), (self.ny, self.nx),
                          "h_jac(t, x, u)", t, x)
        return y, H

    def propagate_jacobian(self, x: np.ndarray, u: np.ndarray | None, t0: float, t1: float,
                           method: FDMethod | None = None) -> tuple[np.ndarray, np.ndarray]:
        """``(x1, F)``; by the integrator's sensitivity when ``jac`` is given and supported."""
        if (self.jac is None or self.integrator is None
                or not self.integrator.supports_sensitivity or t1 == t0):
            return super().propagate_jacobian(x, u, t0, t1, method=method)
        x = np.asarray(x, dtype=float)
        if x.shape != (self.nx,):
            raise ValueError(f"state x must have {self.nx} elements, got shape {x.shape}")
        u = self._check_u(u)
        return self.integrator.integrate_sensitivity(self._rhs(u), self._jac(u), float(t0),
                                                     float(t1), x)
