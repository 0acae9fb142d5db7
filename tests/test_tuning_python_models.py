"""Tuning and joint parameter estimation on plants written in Python, given in Python.

* Tuning: a scalar random walk ``x(k+1) = x(k) + w``, ``y = x + v`` (q* = 0.01,
  r* = 0.25, 200 samples) as a :class:`LinearModel` and as a discrete
  :class:`PythonModel`; :func:`fmukf.tune` on ``Estimator.for_model`` finds the maximum
  of the innovation log-likelihood that SciPy's Nelder-Mead finds on a Kalman filter
  written out here (same ``x0``, ``P0``), to 2 % in each variance and 2e-3 in the
  log-likelihood.
* Estimation: ``x(k+1) = 0.9 x(k) + b u(k)``, ``y = x + v`` with the gain ``b`` unknown,
  as a :class:`LinearModel` whose ``B`` is a function of the parameters and as a
  :class:`PythonModel` with ``F(x, u, t0, t1, p)``. Augmented with ``b``, the system is
  linear in ``(x, b)`` (``u`` known): the exact filter is the time-varying Kalman filter
  on ``z = (x, b)`` with ``F_k = [[0.9, u_k], [0, 1]]``, written out here, which the EKF
  and the UKF on the augmented model match at every sample (mean and sd to 1e-9).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.optimize import minimize

import fmukf
from fmukf.errors import SpecError
from fmukf.estimator import Estimator
from fmukf.models import LinearModel, PythonModel
from fmukf.spec import FilterSpec

Q_TRUE, R_TRUE, K = 0.01, 0.25, 200
X0, P0 = 0.0, 1.0


@pytest.fixture(scope="module")
def walk():
    rng = np.random.default_rng(4)
    x = np.cumsum(np.sqrt(Q_TRUE) * rng.standard_normal(K))
    y = x + np.sqrt(R_TRUE) * rng.standard_normal(K)
    return {"time": np.arange(K, dtype=float), "y": y}


def _kalman_log_likelihood(y: np.ndarray, q: float, r: float) -> float:
    """The scalar Kalman filter of the random walk from ``(X0, P0)``: sum of the
    innovations' log densities (sample 0 an update only, as ``run_filter`` does)."""
    x, P, ll = X0, P0, 0.0
    for k, yk in enumerate(y):
        if k:
            P = P + q
        S = P + r
        nu = yk - x
        ll += -0.5 * (nu * nu / S + math.log(2 * math.pi * S))
        G = P / S
        x, P = x + G * nu, (1 - G) * P
    return ll


def _walk_model(kind: str):
    if kind == "linear":
        return LinearModel([[1.0]], [[1.0]], state_names=["x"], output_names=["y"])
    return PythonModel(state_names=["x"], output_names=["y"], F=lambda x, u, t0, t1: x,
                       h=lambda t, x, u: x)


@pytest.mark.parametrize("kind", ["linear", "python"])
def test_tune_on_a_python_plant_finds_the_kalman_filters_maximum(walk, kind):
    est = Estimator.for_model(_walk_model(kind), algorithm="ekf", sample_time=1.0, init=X0,
                              P0=P0, Q=10 * Q_TRUE, R=0.1 * R_TRUE)
    res = fmukf.tune(est, walk)
    assert [str(e) for e in res.entries] == ["Q:x", "R:y"]
    ref = minimize(lambda t: -_kalman_log_likelihood(walk["y"], *np.exp(t)),
                   np.log([Q_TRUE, R_TRUE]), method="Nelder-Mead",
                   options={"xatol": 1e-6, "fatol": 1e-9, "maxfev": 2000})
    q, r = np.exp(ref.x)
    assert res.optimum["Q:x"] == pytest.approx(q, rel=0.02)
    assert res.optimum["R:y"] == pytest.approx(r, rel=0.02)
    assert res.objective == pytest.approx(-ref.fun, abs=2e-3)
    assert res.log_likelihood_after == pytest.approx(
        _kalman_log_likelihood(walk["y"], res.after["Q:x"], res.after["R:y"]), abs=1e-9)
    assert res.spec.python_model and res.spec.output("y").R == res.after["R:y"]


A_GAIN, B_TRUE, Q_X, R_Y, N = 0.9, 0.5, 0.01, 0.04, 200


@pytest.fixture(scope="module")
def gain_data():
    rng = np.random.default_rng(0)
    u = np.sin(0.2 * np.arange(N)) + 0.5 * rng.standard_normal(N)
    x = np.zeros(N)
    for k in range(1, N):
        x[k] = A_GAIN * x[k - 1] + B_TRUE * u[k - 1] + math.sqrt(Q_X) * rng.standard_normal()
    y = x + math.sqrt(R_Y) * rng.standard_normal(N)
    return {"time": np.arange(N, dtype=float), "u": u, "y": y}


def _gain_reference(data):
    """The time-varying Kalman filter on ``z = (x, b)``: means and sds per sample."""
    u, y = data["u"], data["y"]
    z, P, H = np.zeros(2), np.diag([1.0, 1.0]), np.array([[1.0, 0.0]])
    means, sds = [], []
    for k in range(N):
        if k:
            F = np.array([[A_GAIN, u[k - 1]], [0.0, 1.0]])
            z, P = F @ z, F @ P @ F.T + np.diag([Q_X, 0.0])
        S = P[0, 0] + R_Y
        G = (P @ H.T / S).ravel()
        z = z + G * (y[k] - z[0])
        P = P - np.outer(G, P[0])
        means.append(z.copy())
        sds.append(np.sqrt(np.diag(P)))
    return np.array(means), np.array(sds)


def _gain_model(kind: str):
    if kind == "linear":
        return LinearModel([[A_GAIN]], [[1.0]], B=lambda p: [[p["b"]]], state_names=["x"],
                           input_names=["u"], output_names=["y"], parameters={"b": 0.0})
    return PythonModel(state_names=["x"], input_names=["u"], output_names=["y"],
                       F=lambda x, u, t0, t1, p: A_GAIN * x + p["b"] * u,
                       h=lambda t, x, u, p: x, parameters={"b": 0.0})


@pytest.mark.parametrize("algorithm", ["ekf", "ukf"])
@pytest.mark.parametrize("kind", ["linear", "python"])
def test_estimating_a_parameter_of_a_python_plant_is_the_exact_filter(gain_data, kind,
                                                                      algorithm):
    est = Estimator.for_model(_gain_model(kind), algorithm=algorithm, sample_time=1.0,
                              init=0.0, P0=1.0, Q=Q_X, R=R_Y,
                              estimate={"b": {"init": 0.0, "P0": 1.0}})
    assert est.state_names == ("x", "b") and est.parameter_names == ("b",)
    run = est.run(gain_data).result
    means, sds = _gain_reference(gain_data)
    np.testing.assert_allclose(run.means, means, rtol=0, atol=1e-9)
    np.testing.assert_allclose(run.stds, sds, rtol=0, atol=1e-9)
    assert abs(run.means[-1, 1] - B_TRUE) < 3 * run.stds[-1, 1]


def test_a_python_plants_spec_saves_and_names_its_model(gain_data, tmp_path):
    model = _gain_model("linear")
    spec = FilterSpec.for_model(model, algorithm="ekf", sample_time=1.0, init=0.0, P0=1.0,
                                Q=Q_X, R=R_Y, estimate={"b": {"init": 0.0, "P0": 1.0}})
    assert spec.fmu == "python:LinearModel"
    spec.save(tmp_path / "linear.toml")
    loaded = FilterSpec.load(tmp_path / "linear.toml")
    assert loaded == spec
    a = Estimator(loaded, model=model).run(gain_data).result
    np.testing.assert_array_equal(a.means, Estimator(spec, model=model).run(gain_data)
                                  .result.means)
    with pytest.raises(SpecError, match=r"names a Python model, which a spec cannot load: "
                                        r"pass the model with it, Estimator\(spec, model="):
        Estimator.from_spec(tmp_path / "linear.toml")
    with pytest.raises(ValueError, match=r"LinearModel has no parameter\(s\) 'b' to estimate; "
                                         r"its parameters: none: give LinearModel\(\.\.\., "
                                         r"parameters="):
        Estimator.for_model(LinearModel([[A_GAIN]], [[1.0]], B=[[1.0]], output_names=["y"],
                                        input_names=["u"], state_names=["x"]),
                            init=0.0, P0=1.0, Q=Q_X, R=R_Y,
                            estimate={"b": {"init": 0.0, "P0": 1.0}})
    with pytest.raises(SpecError, match=r"^R: outputs are y; unknown: z; missing: y$"):
        FilterSpec.for_model(model, init=0.0, P0=1.0, Q=Q_X, R={"z": 1.0})
