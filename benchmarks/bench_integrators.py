"""Cost of the integrators on a UKF-sized batch: Van der Pol, 13 members, 100 samples of 0.01 s.

Run: ``python benchmarks/bench_integrators.py``. Prints wall time per sample and the right-hand
side calls (batched calls count once; CVODE integrates the batch as one system) and Jacobians per
sample.
"""

from __future__ import annotations

import time

import numpy as np

from fmukf.integrators import INTEGRATORS, get_integrator


def van_der_pol(t, X, mu=1.0):
    return np.column_stack([X[:, 1], mu * (1 - X[:, 0] ** 2) * X[:, 1] - X[:, 0]])


def main(samples: int = 100, dt: float = 0.01, step: float = 0.001) -> None:
    X0 = np.random.default_rng(0).normal(size=(13, 2)) + np.array([2.0, 0.0])
    for name in INTEGRATORS:
        integ = get_integrator(name, step=None if name == "cvode" else step)
        X = X0.copy()
        t0 = time.perf_counter()
        for k in range(samples):
            X = integ.integrate(van_der_pol, k * dt, (k + 1) * dt, X).X
        wall = (time.perf_counter() - t0) / samples
        print(f"{name:15s} {wall * 1e3:8.3f} ms/sample  {integ.n_rhs / samples:8.1f} rhs calls  "
              f"{integ.n_jac / samples:6.1f} Jacobians per sample")


if __name__ == "__main__":
    main()
