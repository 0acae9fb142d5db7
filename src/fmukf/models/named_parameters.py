"""Named parameters of a plant written in Python (:class:`~fmukf.models.PythonModel`,
:class:`~fmukf.models.LinearModel`), and their estimation with the states.

A model built with ``parameters={name: value}`` hands them to its callables; declared
estimated (:meth:`NamedParameters.estimate_parameters`, which
:class:`~fmukf.models.parameters.ParameterAugmentedModel` calls), their values are set
per batch member: :meth:`NamedParameters.propagate_with` groups the rows of a batch by
their parameter values and runs each group with its values in force, as an FMU plant
does (:class:`~fmukf.models.fmu_plant.FmuPlant`).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence

import numpy as np

__all__ = ["NamedParameters"]


class NamedParameters:
    """The parameters part of a Python plant (see the module); a mixin of a
    :class:`~fmukf.models.Model`."""

    _parameters: dict[str, float]
    _estimated: tuple[str, ...] = ()

    def _init_parameters(self, parameters: Mapping[str, float] | None) -> None:
        values = {}
        for name, value in dict(parameters or {}).items():
            if not isinstance(name, str) or not name:
                raise ValueError(f"parameters: names must be non-empty strings, got {name!r}")
            try:
                v = float(value)
            except (TypeError, ValueError):
                raise ValueError(f"parameters: {name!r} must be a number, got {value!r}") \
                    from None
            if not math.isfinite(v):
                raise ValueError(f"parameters: {name!r} must be finite, got {v!r}")
            values[name] = v
        clash = [n for n in values if n in self.state_names]
        if clash:
            raise ValueError(f"parameters: {clash} are also state names")
        self._parameters = values
        self._estimated = ()

    @property
    def parameters(self) -> dict[str, float]:
        """The parameters' values in force, by name."""
        return dict(self._parameters)

    def estimate_parameters(self, names: Sequence[str]) -> str:
        """Declare ``names`` estimated: :meth:`set_parameters` takes their values in this
        order and :meth:`propagate_with` / :meth:`output_with` run each batch member with
        its own. Returns how the values reach the model (one line)."""
        names = tuple(names)
        unknown = [n for n in names if n not in self._parameters]
        if unknown:
            valid = ", ".join(self._parameters) or (
                f"none: give {type(self).__name__}(..., parameters={{name: value}})")
            raise ValueError(f"{type(self).__name__} has no parameter(s) "
                             f"{', '.join(map(repr, unknown))} to estimate; its parameters: "
                             f"{valid}")
        if len(set(names)) != len(names):
            raise ValueError(f"estimated parameters listed twice: {list(names)}")
        self._estimated = names
        return self.parameter_route()

    def parameter_route(self) -> str:
        """How the estimated parameters reach the model (one line)."""
        if not self._estimated:
            return "no parameters are estimated"
        return (f"{type(self).__name__}: the estimated parameters "
                f"{', '.join(self._estimated)} reach its functions in p, per batch member")

    def set_parameters(self, values) -> None:
        """Put the estimated parameters' ``values`` (declaration order) in force."""
        if not self._estimated:
            raise ValueError(f"{type(self).__name__}: no estimated parameters declared "
                             f"(call estimate_parameters first)")
        values = np.asarray(values, dtype=float).reshape(len(self._estimated))
        if not np.isfinite(values).all():
            raise ValueError(f"{type(self).__name__}: estimated parameter(s) "
                             f"{list(self._estimated)} would be set to {values.tolist()}, "
                             f"not finite")
        changed = False
        for name, v in zip(self._estimated, values):
            if self._parameters[name] != v:
                self._parameters[name] = float(v)
                changed = True
        if changed:
            self._parameters_changed()

    def _parameters_changed(self) -> None:
        """Called after the parameters in force change (a cache to drop)."""

    def _in_force(self) -> np.ndarray:
        return np.array([self._parameters[n] for n in self._estimated])

    def propagate_with(self, X: np.ndarray, theta: np.ndarray, u, t0: float, t1: float
                       ) -> np.ndarray:
        """``propagate`` of each row of ``X`` with the estimated parameters at the same row
        of ``theta`` ``(N, np)``."""
        return self._grouped(X, theta, lambda Xg: self.propagate(Xg, u, t0, t1), self.nx)

    def output_with(self, X: np.ndarray, theta: np.ndarray, u, t: float) -> np.ndarray:
        """``output`` of each row of ``X`` with its own row of ``theta``."""
        return self._grouped(X, theta, lambda Xg: self.output(Xg, u, t), self.ny)

    def _grouped(self, X, theta, fun: Callable[[np.ndarray], np.ndarray],
                 width: int) -> np.ndarray:
        X, values, which = theta_groups(X, theta, len(self._estimated))
        out = np.empty((X.shape[0], width))
        saved = self._in_force()
        try:
            for g in range(values.shape[0]):
                rows = which == g
                self.set_parameters(values[g])
                out[rows] = np.asarray(fun(X[rows])).reshape(int(rows.sum()), width)
        finally:
            self.set_parameters(saved)
        return out


def theta_groups(X, theta, estimated: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``X`` as rows, the distinct rows of ``theta`` and the group of each row of ``X``
    (``np.unique``): what a ``*_with`` call runs with each set of parameter values.
    ``ValueError`` unless ``theta`` holds ``estimated`` values per row of ``X``."""
    X = np.atleast_2d(np.asarray(X, dtype=float))
    theta = np.atleast_2d(np.asarray(theta, dtype=float))
    if theta.shape != (X.shape[0], estimated):
        raise ValueError(f"theta must have shape ({X.shape[0]}, {estimated}), got {theta.shape}")
    values, which = np.unique(theta, axis=0, return_inverse=True)
    return X, values, which.reshape(-1)
