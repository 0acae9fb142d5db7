"""A discrete-time linear model ``x1 = A x + B u``, ``y = C x + D u``."""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence

import numpy as np

from fmukf.models.base import Model, check_names
from fmukf.models.named_parameters import NamedParameters


def _matrix(M, shape: tuple[int, int], what: str) -> np.ndarray:
    M = np.array(M, dtype=float, copy=True)
    if M.shape != shape:
        raise ValueError(f"{what} must have shape {shape}, got {M.shape}")
    if not np.all(np.isfinite(M)):
        raise ValueError(f"{what} must be finite")
    M.flags.writeable = False
    return M


def _names(names, n: int, prefix: str, what: str) -> tuple[str, ...]:
    """``names`` checked, or ``prefix1 ... prefixn`` when not given."""
    if names is None:
        return tuple(f"{prefix}{i + 1}" for i in range(n))
    return check_names(names, what, n=n)


class LinearModel(NamedParameters, Model):
    """``x(k+1) = A x(k) + B u(k)``, ``y(k) = C x(k) + D u(k)``: one map per ``propagate`` call.

    The map does not depend on ``t0``, ``t1``: each call advances one sample (a
    discrete-time system; discretize a continuous one before, e.g. with
    ``scipy.signal.cont2discrete``). Jacobians are exact (``A``, ``C``).
    ``B`` and ``D`` default to zero columns when there are no inputs.

    With ``parameters`` (``{name: value}``) any of ``A``, ``B``, ``C``, ``D`` may be a
    callable ``M(p)`` of the parameters (a dict by name) returning the matrix; the
    attributes ``A`` ... ``D`` are the matrices at the parameters in force, and the
    parameters can be estimated with the states (:mod:`fmukf.models.named_parameters`,
    ``estimate=`` of :meth:`fmukf.Estimator.for_model`).
    """

    def __init__(self, A, C, B=None, D=None, *, state_names: Sequence[str] | None = None,
                 input_names: Sequence[str] | None = None,
                 output_names: Sequence[str] | None = None,
                 parameters: Mapping[str, float] | None = None):
        given = {"A": A, "B": B, "C": C, "D": D}
        self._makers: dict[str, Callable] = {k: M for k, M in given.items() if callable(M)}
        if self._makers and parameters is None:
            raise ValueError(f"{', '.join(self._makers)} given as function(s) of the "
                             f"parameters: give parameters={{name: value}} too")
        p = dict(parameters or {})
        A, B, C, D = (self._makers[k](dict(p)) if k in self._makers else M
                      for k, M in given.items())
        A = np.asarray(A, dtype=float)
        C = np.asarray(C, dtype=float)
        if A.ndim != 2 or A.shape[0] != A.shape[1]:
            raise ValueError(f"A must be square (nx, nx), got shape {A.shape}")
        nx = A.shape[0]
        if C.ndim != 2 or C.shape[1] != nx:
            raise ValueError(f"C must have shape (ny, {nx}), got {C.shape}")
        ny = C.shape[0]
        B = None if B is None else self._column_block(B, nx, "B", "nx")
        D = None if D is None else self._column_block(D, ny, "D", "ny")
        nu = B.shape[1] if B is not None else (D.shape[1] if D is not None else 0)
        self._shapes = {"A": (nx, nx), "B": (nx, nu), "C": (ny, nx), "D": (ny, nu)}
        self._fixed = {"A": _matrix(A, (nx, nx), "A"), "C": _matrix(C, (ny, nx), "C"),
                       "B": _matrix(np.zeros((nx, nu)) if B is None else B, (nx, nu), "B"),
                       "D": _matrix(np.zeros((ny, nu)) if D is None else D, (ny, nu), "D")}
        self.state_names = _names(state_names, nx, "x", "state_names")
        self.input_names = _names(input_names, nu, "u", "input_names")
        self.output_names = _names(output_names, ny, "y", "output_names")
        self._init_parameters(parameters)
        self._current: dict[str, np.ndarray] | None = None

    @staticmethod
    def _column_block(M, rows: int, what: str, dim: str) -> np.ndarray:
        M = np.asarray(M, dtype=float)
        if M.ndim == 1 and M.shape[0] == rows:
            M = M[:, None]
        if M.ndim != 2 or M.shape[0] != rows:
            raise ValueError(f"{what} must have shape ({dim}, nu) = ({rows}, nu), got {M.shape}")
        return M

    def _parameters_changed(self) -> None:
        self._current = None

    def _matrices(self) -> dict[str, np.ndarray]:
        """``A``, ``B``, ``C``, ``D`` at the parameters in force (each function of them
        called once per set of values)."""
        if not self._makers:
            return self._fixed
        if self._current is None:
            current = dict(self._fixed)
            for k, make in self._makers.items():
                M = make(dict(self._parameters))
                if k in ("B", "D"):
                    M = self._column_block(M, self._shapes[k][0], k, "nx" if k == "B" else "ny")
                current[k] = _matrix(M, self._shapes[k], f"{k}(p)")
            self._current = current
        return self._current

    @property
    def A(self) -> np.ndarray:
        return self._matrices()["A"]

    @property
    def B(self) -> np.ndarray:
        return self._matrices()["B"]

    @property
    def C(self) -> np.ndarray:
        return self._matrices()["C"]

    @property
    def D(self) -> np.ndarray:
        return self._matrices()["D"]

    def _propagate_batch(self, X, u, t0, t1):
        m = self._matrices()
        return X @ m["A"].T + m["B"] @ u

    def _output_batch(self, X, u, t):
        m = self._matrices()
        return X @ m["C"].T + m["D"] @ u

    def propagate_jacobian(self, x, u, t0, t1, method="central"):
        return self.propagate(x, u, t0, t1), self.A.copy()

    def output_jacobian(self, x, u, t, method="central"):
        return self.output(x, u, t), self.C.copy()
