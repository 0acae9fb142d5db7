"""Cost of running the FMU in a worker process (``isolate=True``), per UKF step.

Run: ``python benchmarks/bench_isolation.py``. On the crane (FMI 2 Model Exchange,
RK4 with h = 5 ms over a 20 ms sample, 13 sigma points), times in one run, in process
and isolated:

* one batched propagate of the 13 sigma points (isolated: one round trip, the batch
  and its arguments through shared memory, one byte each way through a pipe);
* a UKF step (predict + update) of :func:`fmukf.filters.run_filter` on the model
  (isolated: three round trips, propagate, output of the sigma points, output at
  the mean);
* a UKF step of ``Estimator.run`` (isolated: the whole run in the worker, one
  round trip per run);

and prints the extra time of the isolated propagate as a fraction of the
in-process UKF step (the project's bound: below 20 %), and the ratios of the whole
steps. Then the watchdog's cost (``call_timeout``, :mod:`fmukf.isolation.watchdog`):
the round trip of an empty propagate (``t1 == t0``, no FMI call) with the default
limit (the caller polls the pipe) and with ``call_timeout=0`` (a plain blocking
read); the worker's side pays nothing per FMI call for it. Last, the breadcrumb's
cost, paid in process too: the FMI calls of one propagate times the time of one
breadcrumb write. Each figure is the median of 5 repeats of 200 steps, the variants
interleaved so that a loaded machine affects them alike.
"""

from __future__ import annotations

import statistics
import time

import numpy as np

from fmukf.examples import double_pendulum
from fmukf.filters import make_filter, run_filter
from fmukf.models import load_fmu_model
from fmukf.isolation import breadcrumb

SAMPLE, STEP, K, REPEATS = 0.02, 0.005, 200, 5


def _propagate_time(model, X, u) -> float:
    t = time.perf_counter()
    for k in range(K):
        model.propagate(X, u, k * SAMPLE, (k + 1) * SAMPLE)
    return (time.perf_counter() - t) / K


def _ukf_step_time(model, times, u, y, x0) -> float:
    f = make_filter("ukf", model, x0, np.full(6, 1e-4), np.full(6, 1e-6), np.full(2, 2.5e-5))
    t = time.perf_counter()
    run_filter(f, times, u, y)
    return (time.perf_counter() - t) / K


def _round_trip_time(model, x) -> float:
    t = time.perf_counter()
    for _ in range(20 * K):
        model.propagate(x, [0.0], 1.0, 1.0)
    return (time.perf_counter() - t) / (20 * K)


def _estimator_step_time(estimator, data) -> float:
    t = time.perf_counter()
    estimator.run(data)
    return (time.perf_counter() - t) / K


def main() -> None:
    import dataclasses

    from fmukf import Estimator
    from fmukf.spec import FilterSpec

    fmu = double_pendulum(2)
    local = load_fmu_model(fmu, integrator="rk4", step=STEP)
    remote = load_fmu_model(fmu, integrator="rk4", step=STEP, isolate=True)
    x0 = np.array([0.0, 0.0, -np.pi / 2 + 0.05, 0.0, -0.03, 0.0])
    X = x0 + 1e-2 * np.random.default_rng(0).standard_normal((13, 6))
    times = SAMPLE * np.arange(K)
    u = 5.0 * np.sin(1.3 * times)[:, None]
    y = local.output(np.tile(x0, (K, 1)), [0.0], 0.0)
    spec = FilterSpec.from_fmu(fmu, algorithm="ukf", sample_time=SAMPLE, integrator="rk4",
                               step=STEP)
    data = {"time": times, "u": u[:, 0], "s": y[:, 0], "phi": y[:, 1]}
    est_local = Estimator(spec)
    est_remote = Estimator(dataclasses.replace(spec, isolate=True))
    runs = {
        "propagate": (lambda: _propagate_time(local, X, u[0]),
                      lambda: _propagate_time(remote, X, u[0])),
        "UKF step, filter on the model": (lambda: _ukf_step_time(local, times, u, y, x0),
                                          lambda: _ukf_step_time(remote, times, u, y, x0)),
        "UKF step, Estimator.run": (lambda: _estimator_step_time(est_local, data),
                                    lambda: _estimator_step_time(est_remote, data)),
    }
    results = {key: ([], []) for key in runs}
    for _ in range(REPEATS):
        for key, (a, b) in runs.items():
            results[key][0].append(a())
            results[key][1].append(b())
    remote.close()
    est_remote.model.close()
    watched = load_fmu_model(fmu, integrator="rk4", step=STEP, isolate=True)
    unwatched = load_fmu_model(fmu, integrator="rk4", step=STEP, isolate=True, call_timeout=0)
    trips = ([], [])
    for _ in range(REPEATS):
        trips[0].append(_round_trip_time(unwatched, x0))
        trips[1].append(_round_trip_time(watched, x0))
    watched.close()
    unwatched.close()
    med = {key: (statistics.median(a), statistics.median(b)) for key, (a, b) in results.items()}
    for key, (a, b) in med.items():
        print(f"{key:30s} {a * 1e6:8.1f} us in process, {b * 1e6:8.1f} us isolated "
              f"(ratio {b / a:.3f})")
    extra = med["propagate"][1] - med["propagate"][0]
    step = med["UKF step, filter on the model"][0]
    print(f"isolated propagate: +{extra * 1e6:.1f} us = {100 * extra / step:.1f} % of an "
          f"in-process UKF step")
    plain, polled = (statistics.median(v) for v in trips)
    print(f"round trip (empty propagate): {plain * 1e6:.1f} us without the watchdog, "
          f"{polled * 1e6:.1f} us with it (+{(polled - plain) * 1e6:.2f} us = "
          f"{100 * (polled - plain) / step:.1f} % of an in-process UKF step)")
    calls = local.n_fmu_calls
    local.propagate(X, u[0], 0.0, SAMPLE)
    calls = local.n_fmu_calls - calls
    mark = breadcrumb.current().function
    t = time.perf_counter()
    for _ in range(100_000):
        mark[0] = 1
    write = (time.perf_counter() - t) / 100_000
    print(f"breadcrumb: {calls} FMI calls per propagate x {write * 1e9:.0f} ns = "
          f"{calls * write * 1e6:.1f} us = {100 * calls * write / step:.1f} % of a UKF step")


if __name__ == "__main__":
    main()
