"""Cost of one propagation of the crane FMU: sigma-point batches through Model Exchange and CS.

Run: ``python benchmarks/bench_propagate.py``. Prints wall time per propagate call and the
FMI calls it made, for a UKF-sized batch (2 n + 1 = 13 members) over one 0.01 s sample.
"""

from __future__ import annotations

import time

import numpy as np

from fmukf.examples import double_pendulum
from fmukf.models import load_fmu_model


def _time(label: str, model, X, u, repeats: int = 20) -> None:
    model.propagate(X, u, 0.0, 0.01)
    calls = model.n_fmu_calls
    t = time.perf_counter()
    for _ in range(repeats):
        model.propagate(X, u, 0.0, 0.01)
    dt = (time.perf_counter() - t) / repeats
    per = (model.n_fmu_calls - calls) / repeats
    print(f"{label:34s} {dt * 1e3:8.2f} ms/propagate  {per:8.0f} FMI calls  "
          f"{dt / per * 1e6:6.2f} us/call")


def main() -> None:
    for version in (2, 3):
        path = double_pendulum(version)
        me = load_fmu_model(path, step=1e-3)
        X = me.initial_state + 1e-3 * np.random.default_rng(0).standard_normal((13, 6))
        _time(f"FMI {version} ME rk4 h=1e-3, N=13", me, X, [1.0])
        _time(f"FMI {version} ME cvode, N=13", load_fmu_model(path, integrator="cvode"), X, [1.0])
        _time(f"FMI {version} CS written states, N=13",
              load_fmu_model(path, mode="cs-set-states"), X, [1.0])


if __name__ == "__main__":
    main()
