"""Joint state and parameter estimation on the crane: the cost of the augmented state.

Run: ``python benchmarks/bench_parameters.py``. The crane FMU (FMI 2 Model Exchange,
RK4 at 50 ms), 10 s at 20 Hz (201 samples) of a 5 N sine force, s and phi measured.
Per filter (EKF, UKF): the plain 6-state filter and the 7-state filter estimating m_load
(log transform, tunable: written in event mode per sigma point / difference column), each
on the compiled core and on the Python path (``FMUKF_ENGINE=off``). Interleaved, 3
repetitions, median wall time per filter step.
"""

from __future__ import annotations

import os
import statistics
import time

import numpy as np

from fmukf.examples import double_pendulum
from fmukf.filters import make_filter, run_filter
from fmukf.models import load_fmu_model
from fmukf.models.parameters import ParameterAugmentedModel, ParameterTransform

DT, K, STEP = 0.05, 201, 0.05
Q6 = np.diag([1e-8, 1e-6, 1e-8, 1e-6, 1e-8, 1e-6])
R = np.diag([0.005 ** 2, 0.005 ** 2])
X0 = np.array([0.0, 0.0, -np.pi / 2 + 0.05, 0.0, -0.03, 0.0])


def main() -> None:
    plant = load_fmu_model(double_pendulum(2), integrator="rk4", step=STEP)
    times = DT * np.arange(K)
    u = 5.0 * np.sin(1.3 * times)[:, None]
    x = [X0]
    for k in range(1, K):
        x.append(plant.propagate(x[-1], u[k - 1], times[k - 1], times[k]))
    Y = plant.output(np.array(x), u[0], 0.0)
    base = load_fmu_model(double_pendulum(2), integrator="rk4", step=STEP,
                          parameters={"m_load": 15.0})
    augmented = ParameterAugmentedModel(base, ["m_load"], [ParameterTransform(min=1.0)])
    z0 = augmented.unconstrained([15.0])
    x7, P7, Q7 = (np.concatenate([X0, z0]), np.diag([1e-4] * 6 + [25.0 / 14.0 ** 2]),
                  np.diag(list(np.diag(Q6)) + [0.0]))
    cases = {
        "compiled core, 6 states": (plant, X0, np.eye(6) * 1e-4, Q6, "on"),
        "Python path, 6 states": (plant, X0, np.eye(6) * 1e-4, Q6, "off"),
        "m_load estimated, compiled": (augmented, x7, P7, Q7, "on"),
        "m_load estimated, Python": (augmented, x7, P7, Q7, "off"),
    }
    for name in ("ekf", "ukf"):
        times_us = {case: [] for case in cases}
        for _ in range(3):
            for case, (model, x0, P0, Q, engine) in cases.items():
                os.environ["FMUKF_ENGINE"] = engine
                flt = make_filter(name, model, x0, P0, Q, R)
                t0 = time.perf_counter()
                run_filter(flt, times, u, Y)
                times_us[case].append((time.perf_counter() - t0) / K * 1e6)
        for case, values in times_us.items():
            print(f"{name}  {case:28s} {statistics.median(values):9.0f} us per step")
    os.environ.pop("FMUKF_ENGINE", None)


if __name__ == "__main__":
    main()
