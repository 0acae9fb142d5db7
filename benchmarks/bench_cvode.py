"""A UKF step on the crane with CVODE (batch as one system, and member by member) vs RK4.

Run: ``python benchmarks/bench_cvode.py``. The crane FMU (FMI 2 Model Exchange, 6
states, 13 sigma points), 50 samples of 20 ms, UKF with alpha = 0.5; RK4 at 5 ms,
CVODE (BDF) with the spec defaults rtol = 1e-6, atol = 1e-8. Interleaved, 3
repetitions, median wall time per filter step and its ratio to RK4. Then the
accuracy of one propagation of a sigma-point batch over 20 ms: the largest error
of any member against CVODE at rtol = 1e-12, relative to that member's state
scale (max(|x|, 1)).
"""

from __future__ import annotations

import statistics
import time

import numpy as np

from fmukf.examples import double_pendulum
from fmukf.filters import make_filter, run_filter
from fmukf.models import load_fmu_model

CASES = {
    "rk4 h=5ms": ("rk4", dict(step=0.005)),
    "cvode joint": ("cvode", dict(rtol=1e-6, atol=1e-8)),
    "cvode members": ("cvode", dict(rtol=1e-6, atol=1e-8, batch="members")),
}


def _model(integrator: str, options: dict):
    batch = options.pop("batch", None)
    model = load_fmu_model(double_pendulum(2), integrator=integrator, **options)
    if batch is not None:
        model.integrator.batch = batch
    return model


def main(samples: int = 50, repeats: int = 3) -> None:
    dt = 0.02
    times = dt * np.arange(samples)
    u = 5.0 * np.sin(1.3 * times)[:, None]
    x0 = np.array([0.0, 0.0, -np.pi / 2 + 0.05, 0.0, -0.03, 0.0])
    P0, Q, R = np.full(6, 1e-4), np.full(6, 1e-6), np.full(2, 2.5e-5)
    models = {name: _model(i, dict(o)) for name, (i, o) in CASES.items()}
    y = models["rk4 h=5ms"].output(np.tile(x0, (samples, 1)), [0.0], 0.0)
    for model in models.values():  # warm up: first FMU calls, the SUNDIALS import
        run_filter(make_filter("ukf", model, x0, P0, Q, R, alpha=0.5), times[:2], u[:2], y[:2])
    walls: dict[str, list[float]] = {name: [] for name in models}
    for _ in range(repeats):
        for name, model in models.items():
            f = make_filter("ukf", model, x0, P0, Q, R, alpha=0.5)
            t = time.perf_counter()
            run_filter(f, times, u, y)
            walls[name].append((time.perf_counter() - t) / samples)
    base = statistics.median(walls["rk4 h=5ms"])
    X = x0 + 1e-2 * np.random.default_rng(0).standard_normal((13, 6))
    ref = _model("cvode", dict(rtol=1e-12, atol=1e-14, batch="members")).propagate(
        X, [2.0], 0.0, dt)
    scale = np.maximum(np.abs(ref), 1.0)
    print(f"UKF step on the crane, {samples} samples of {dt * 1e3:g} ms, median of {repeats}:")
    for name, model in models.items():
        wall = statistics.median(walls[name])
        err = np.max(np.abs(model.propagate(X, [2.0], 0.0, dt) - ref) / scale)
        print(f"  {name:14s} {wall * 1e3:7.2f} ms/step  {wall / base:5.1f}x rk4   "
              f"propagation error {err:.1e}")


if __name__ == "__main__":
    main()
