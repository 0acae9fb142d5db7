"""Cost of one filter step (predict + update) on the crane FMU, per method.

Run: ``python benchmarks/bench_filters.py``. Prints wall time per step for EKF, SR-EKF,
UKF and SR-UKF over 100 samples of 0.05 s (FMI 2 Model Exchange, RK4 with h = 0.01), and
the part of it spent outside the model (the filter's own linear algebra).
"""

from __future__ import annotations

import time

import numpy as np

from fmukf.examples import double_pendulum
from fmukf.filters import FILTERS, make_filter, run_filter
from fmukf.models import load_fmu_model


class _Timed:
    """Wraps a model's batched calls to add up the time spent inside them."""

    def __init__(self, model):
        self.model, self.seconds = model, 0.0
        for name in ("propagate", "output", "propagate_jacobian", "output_jacobian"):
            setattr(self, name, self._timed(getattr(model, name)))

    def _timed(self, fun):
        def call(*args, **kwargs):
            t = time.perf_counter()
            try:
                return fun(*args, **kwargs)
            finally:
                self.seconds += time.perf_counter() - t
        return call


def main() -> None:
    model = load_fmu_model(double_pendulum(2), integrator="rk4", step=0.01)
    K = 100
    times = 0.05 * np.arange(K)
    u = 5.0 * np.sin(1.3 * times)[:, None]
    x0 = np.array([0.0, 0.0, -np.pi / 2 + 0.05, 0.0, -0.03, 0.0])
    y = model.output(np.tile(x0, (K, 1)), [0.0], 0.0)
    P0, Q, R = np.full(6, 1e-4), np.full(6, 1e-6), np.full(2, 2.5e-5)
    for name in FILTERS:
        f = make_filter(name, model, x0, P0, Q, R)
        timer = _Timed(model)
        for attr in ("propagate", "output", "propagate_jacobian", "output_jacobian"):
            setattr(model, attr, getattr(timer, attr))
        t = time.perf_counter()
        run_filter(f, times, u, y)
        total = (time.perf_counter() - t) / K
        for attr in ("propagate", "output", "propagate_jacobian", "output_jacobian"):
            delattr(model, attr)
        print(f"{name:7s} {total * 1e3:7.2f} ms/step  "
              f"({(total - timer.seconds / K) * 1e3:5.2f} ms outside the model)")


if __name__ == "__main__":
    main()
