"""Discrete state that follows the estimate: a stick-slip oscillator (tests/fmus/stick_slip).

Whether the mass is stuck depends on its history (hysteresis): near v = 0 with
|F - k x| between F_k and F_s it may be either. The truth is simulated with the
default CVODE truth integrator, which carries the FMU's discrete state along the
true trajectory; the filters run RK4 on a second instance. With the reference
FMU state advanced along the filter's mean (the default), the estimate and the
model's mode follow the truth; restarting every batch member from the FMU state
after initialization (``follow_estimate=False``, the old behaviour) freezes the
mode, and the same criterion fails.
"""

from __future__ import annotations

import warnings
from functools import lru_cache

import numpy as np
import pytest

from conftest import build_test_fmu
from fmukf.filters import make_filter
from fmukf.models import load_fmu_model
from fmukf.simulate import simulate

SAMPLE_TIME = 0.02
STOP = 4.0
NOISE = 0.002
SETTLE = 0.3       # fraction of the run skipped


@lru_cache(maxsize=None)
def _truth(fmi_version: int):
    """``(times, F, y, X, stuck)`` of the true plant."""
    path = build_test_fmu("stick_slip", fmi_version)
    table = simulate(path, stop=STOP, sample_time=SAMPLE_TIME, seed=3,
                     inputs={"F": "sine(amplitude=3, frequency=0.25)"}, noise={"y": NOISE})
    times, F = table["time"], table["F"][:, None]
    X = np.column_stack([table["x:true"], table["v:true"]])
    stuck = np.empty(times.size)
    with load_fmu_model(path, integrator="cvode", rtol=1e-11, atol=1e-13) as plant:
        for k in range(times.size):
            stuck[k] = plant.variables_at(X[k], F[k], times[k], ["stuck"])[0]
            if k + 1 < times.size:
                plant.advance(X[k], F[k], times[k], times[k + 1])
    return times, F, table["y"][:, None], X, stuck


def _filter_run(fmi_version: int, algorithm: str, follow: bool):
    """``(share of samples with both errors inside 3 sd, share with the truth's mode)``."""
    times, F, y, X, stuck = _truth(fmi_version)
    with load_fmu_model(build_test_fmu("stick_slip", fmi_version), step=2e-3) as model:
        model.follow_estimate = follow
        flt = make_filter(algorithm, model, x0=[0.0, 0.0], P0=[1e-4, 1e-4], Q=[1e-8, 1e-6],
                          R=[NOISE ** 2], t0=times[0])
        means, stds, modes = [], [], []
        for k in range(times.size):
            if k:
                flt.predict(F[k - 1], times[k - 1], times[k])
            flt.update(y[k], F[k], times[k])
            means.append(flt.mean)
            stds.append(flt.std)
            modes.append(model.variables_at(flt.mean, F[k], times[k], ["stuck"])[0])
    s = int(SETTLE * times.size)
    inside = np.all(np.abs(np.array(means) - X)[s:] <= 3 * np.array(stds)[s:], axis=1)
    return float(np.mean(inside)), float(np.mean(np.array(modes)[s:] == stuck[s:]))


def test_the_truth_sticks_and_slips():
    *_, stuck = _truth(2)
    assert 0.05 < stuck.mean() < 0.5 and np.count_nonzero(np.diff(stuck)) >= 4


@pytest.mark.parametrize("fmi_version", [2, 3])
@pytest.mark.parametrize("algorithm", ["ukf", "ekf"])
def test_estimate_following_discrete_state_tracks_stick_slip(fmi_version, algorithm):
    inside, same_mode = _filter_run(fmi_version, algorithm, follow=True)
    assert inside >= 0.95 and same_mode >= 0.95, (inside, same_mode)


@pytest.mark.parametrize("fmi_version", [2, 3])
def test_restarting_from_the_initial_fmu_state_fails_the_same_criterion(fmi_version):
    inside, same_mode = _filter_run(fmi_version, "ukf", follow=False)
    assert inside < 0.95 or same_mode < 0.95, (inside, same_mode)
    assert inside < 0.5, (inside, same_mode)


def test_stick_slip_loads_without_a_capability_notice():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        load_fmu_model(build_test_fmu("stick_slip", 3)).close()


@pytest.mark.parametrize("engine", ["on", "off"])
def test_every_run_of_an_estimator_starts_from_the_reference_after_initialization(
        monkeypatch, engine):
    """The reference FMU state follows the mean to the end of a run; the next run of the
    same estimator starts again from the one after initialization. On the time-event
    plant a stale reference holds the step s = 1 at t = 0 (x' = -a x + b instead of
    -a x), so a second run would differ; here it equals the first, and the first follows
    the closed form x = exp(-a t) before T_step = 0.35, b/a + (x(T) - b/a) exp(-a (t - T))
    after it (a = 2, b = 3)."""
    from fmukf.estimator import Estimator
    from fmukf.spec import FilterSpec

    monkeypatch.setenv("FMUKF_ENGINE", engine)
    est = Estimator(FilterSpec.from_fmu(build_test_fmu("time_event", 2), sample_time=0.02,
                                        integrator="rk4", step=0.005))
    t = np.arange(60) * 0.02
    a, b, T = 2.0, 3.0, 0.35
    x = np.where(t < T, np.exp(-a * t), b / a + (np.exp(-a * T) - b / a) * np.exp(-a * (t - T)))
    data = {"time": t, "y": x + np.random.default_rng(2).normal(0.0, 0.01, t.size)}
    first = est.run(data).result
    second = est.run(data).result
    assert np.array_equal(first.means, second.means)
    assert np.max(np.abs(first.means[10:, 0] - x[10:]) / first.stds[10:, 0]) < 4.0
