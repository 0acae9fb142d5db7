"""The innovation gate cannot lock a filter out: an output rejected gate_limit samples in a
row is taken ungated until its innovation lies inside the gate again, with a warning, on
the Python path and in the compiled core alike; single outliers are still rejected."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from conftest import build_test_fmu
from fmukf.filters import make_filter, run_filter
from fmukf.models import LinearModel, load_fmu_model

A = np.array([[1.0, 1.0], [0.0, 1.0]])   # constant velocity, 1 s samples
C = np.array([[1.0, 0.0]])
K = 100
TRUTH = np.array([[k * 1.0, 1.0] for k in range(K)])


def _lost_track_data():
    """Position measured with noise sd 20 while the filter assumes R = 5 (sd 2.2): seed 3
    drives the velocity estimate off early, after which every innovation looks like an
    outlier to a gate without the recovery rule."""
    rng = np.random.default_rng(3)
    return TRUTH[:, :1] + rng.normal(0.0, 20.0, (K, 1))


def _run(y, **options):
    f = make_filter("ekf", LinearModel(A, C), x0=[0.0, 0.0], P0=np.eye(2) * 100.0,
                    Q=np.zeros((2, 2)), R=[[5.0]], **options)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        run = run_filter(f, np.arange(K) * 1.0, None, y)
    return run, [str(w.message) for w in caught if issubclass(w.category, RuntimeWarning)]


def test_a_lost_track_is_recovered_and_said():
    y = _lost_track_data()
    locked, said = _run(y, gate_limit=10**9)      # the gate as it was: no recovery
    assert locked.gated.sum() > 90 and abs(locked.means[-1, 0] - TRUTH[-1, 0]) > 1000
    assert said == []
    run, said = _run(y)
    assert said and "rejected 'y1' 50 samples in a row" in said[0]
    assert "taken ungated until one lies inside the gate again" in said[0]
    # at most 50 (the default gate_limit) rejections in a row, anywhere
    runs, longest = 0, 0
    for g in run.gated[:, 0]:
        runs = runs + 1 if g else 0
        longest = max(longest, runs)
    assert longest == 50
    # back on the track: within two noise sds of the truth, as the ungated filter is
    ungated, _ = _run(y, gate=False)
    assert abs(ungated.means[-1, 0] - TRUTH[-1, 0]) < 40.0
    assert abs(run.means[-1, 0] - TRUTH[-1, 0]) < 40.0


def test_single_outliers_are_still_rejected():
    rng = np.random.default_rng(0)
    y = TRUTH[:, :1] + rng.normal(0.0, 2.0, (K, 1))
    spikes = [20, 50, 51, 52, 80]
    y[spikes, 0] += 1e4
    run, said = _run(y)
    assert said == [] and sorted(np.flatnonzero(run.gated[:, 0])) == spikes


def test_gate_limit_is_validated():
    with pytest.raises(ValueError, match="gate_limit must be a whole number >= 1"):
        make_filter("ekf", LinearModel(A, C), x0=[0.0, 0.0], P0=np.eye(2), Q=np.eye(2),
                    R=[[1.0]], gate_limit=0)


@pytest.mark.parametrize("algorithm", ["ekf", "ekf-sr", "ukf", "ukf-sr"])
@pytest.mark.parametrize("gate_mode", ["element", "joint"])
def test_the_compiled_core_follows_the_same_rule(monkeypatch, algorithm, gate_mode):
    """An oscillator FMU measured with noise sd 0.5 by a filter that assumes sd 0.03: the
    compiled run and the Python path gate the same samples, warn the same, and agree."""
    rng = np.random.default_rng(1)
    t = np.arange(0.0, 10.0, 0.05)
    y = (np.cos(2 * t) * np.exp(-0.2 * t) + rng.normal(0.0, 0.5, t.size))[:, None]
    results = {}
    for engine in ("on", "off"):
        monkeypatch.setenv("FMUKF_ENGINE", engine)
        model = load_fmu_model(build_test_fmu("non_finite", 2), integrator="rk4", step=0.01,
                               jacobian="sensitivity")   # the Python path's F to rounding
        f = make_filter(algorithm, model, x0=[1.0, 0.0], P0=np.eye(2) * 1e-4,
                        Q=np.eye(2) * 1e-8, R=[[1e-3]], gate_mode=gate_mode, gate_limit=10)
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            run = run_filter(f, t, np.zeros((t.size, 1)), y)
        results[engine] = (run, [str(w.message) for w in caught], f.engine_rows)
        model.close()
    (on, said_on, rows), (off, said_off, _) = results["on"], results["off"]
    assert rows == t.size   # the whole run ran in the core's loop
    assert said_on == said_off and any("10 samples in a row" in s for s in said_on)
    np.testing.assert_array_equal(on.gated, off.gated)
    sd = np.sqrt(np.einsum("kii->ki", off.covs))
    assert np.max(np.abs(on.means - off.means) / sd) < 1e-9
