"""Estimated parameters across a gap in the data (``Estimator.run(..., allow_gaps=True)``).

The crane (FMI 2, ME, RK4 at 50 ms, m_load = 20 kg) logged twice, 4 s each under a 5 N
sine, the second log 30 s after the first ends: the filter (m_load from 15 kg,
``P0 = 25``, ``min = 1``, ``Q = 1e-3`` kg^2 per period) restarts there. Derived in the
test, not read from the code:

* m_load, a property of the plant, carries over: its mean at the first sample after the
  gap equals the last one before it (1e-12; at the restart the parameter is uncorrelated
  with the states and the outputs s, phi do not depend on it, so that sample's update
  leaves it alone), and its variance grew by the random walk over the gap,
  ``Q_zeta dt / period`` with ``Q_zeta = Q / g'(zeta0)^2`` and ``g'(zeta) = m - 1`` (log
  transform): ``var_after = var_before + (dt / period) Q ((m - 1) / (init - 1))^2``;
* the plant states restart at the spec's init and P0: their estimate there equals that
  of a fresh filter on the second log alone (whose m_load differs, which the first
  update does not see, for the same reason);
* the compiled core (every row of both segments there) equals the Python path.
"""

import dataclasses

import numpy as np
import pytest

import fmukf.estimator as estimator_module
from fmukf.estimator import Estimator
from fmukf.examples import double_pendulum
from fmukf.simulate import simulate
from fmukf.spec import FilterSpec, ParameterSpec

DT, STOP, GAP = 0.05, 4.0, 30.0
INIT, P0, Q = 15.0, 25.0, 1e-3


@pytest.fixture(scope="module")
def gap_problem():
    fmu = double_pendulum(2)
    logs = [simulate(fmu, stop=STOP, sample_time=DT, inputs={"u": "sine(amplitude=5, frequency=0.2)"},
                     noise={"s": 0.005, "phi": 0.005}, seed=seed, integrator="rk4", step=DT,
                     parameters={"m_load": 20.0}) for seed in (3, 4)]
    second = dict(logs[1])
    second["time"] = logs[1]["time"] + STOP + GAP
    data = {k: np.concatenate([logs[0][k], second[k]]) for k in ("time", "u", "s", "phi")}
    base = FilterSpec.from_fmu(fmu, sample_time=DT, integrator="rk4", step=DT,
                               estimate=("m_load",))
    return base, data, {k: second[k] for k in ("time", "u", "s", "phi")}


def _run(monkeypatch, spec, data, engine):
    monkeypatch.setenv("FMUKF_ENGINE", engine)
    made = []

    def recording(*args, **kwargs):
        made.append(make(*args, **kwargs))
        return made[-1]

    make = estimator_module.make_filter
    monkeypatch.setattr(estimator_module, "make_filter", recording)
    est = Estimator(spec)
    try:
        run = est.run(data, allow_gaps=True)
    finally:
        est.model.close()
        monkeypatch.setattr(estimator_module, "make_filter", make)
    return run, made


@pytest.mark.parametrize("algorithm", ["ekf", "ukf-sr"])
def test_parameter_carries_over_a_gap_and_the_states_restart(monkeypatch, gap_problem, algorithm):
    base, data, second = gap_problem
    spec = dataclasses.replace(base, algorithm=algorithm,
                               estimated=(ParameterSpec("m_load", INIT, P0, Q, min=1.0),))
    runs = {}
    for engine in ("off", "on"):
        run, filters = _run(monkeypatch, spec, data, engine)
        runs[engine] = run
        assert len(filters) == 2                                   # restarted once
        rows = [int(np.sum(data["time"] < STOP + GAP)), second["time"].size]
        assert [f.engine_rows for f in filters] == (rows if engine == "on" else [0, 0])
    run = runs["on"].to_table()
    b = int(np.searchsorted(data["time"], STOP + GAP))   # the first sample after the gap
    a = b - 1
    m, sd = run["m_load"], run["m_load:sd"]
    assert abs(m[a] - 20.0) < 1.0 and abs(m[a] - INIT) > 3.0         # learnt before the gap
    assert m[b] == pytest.approx(m[a], rel=1e-12, abs=0)
    periods = (data["time"][b] - data["time"][a]) / DT
    var_b = sd[a] ** 2 + periods * Q * ((m[a] - 1.0) / (INIT - 1.0)) ** 2
    assert sd[b] ** 2 == pytest.approx(var_b, rel=1e-12, abs=0)
    assert sd[b] ** 2 > 1.5 * sd[a] ** 2                               # the walk is seen
    # the plant states restart at the spec's init and P0, as a fresh filter there
    fresh, _ = _run(monkeypatch, spec, second, "on")
    fresh = fresh.to_table()
    for name in spec.state_names:
        for col in (name, f"{name}:sd"):
            assert run[col][b] == pytest.approx(fresh[col][0], rel=1e-12, abs=1e-15), col
    assert fresh["m_load"][0] == pytest.approx(INIT)
    # the compiled core equals the Python path over both segments
    py = runs["off"].to_table()
    # the EKF's F by forward differences (the crane's default): an ulp of the mean is
    # ~sqrt(eps) of F, as in tests/test_engine_ekf_routes.py
    tol = 5e-6 if algorithm == "ekf" else 1e-10
    for col in [*spec.state_names, "m_load", "m_load:sd"]:
        np.testing.assert_allclose(run[col], py[col], rtol=tol, atol=tol * np.max(np.abs(py[col])),
                                   err_msg=col)
