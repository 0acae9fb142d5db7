"""Smoothers on the double pendulum crane FMU (FMI 2, Model Exchange, RK4).

Only s and phi are measured; truths are drawn with process noise w ~ N(0, Q) and
x(0) ~ N(X_MC, P0), so Q and P0 match. Over 20 Monte Carlo runs of 3 s:

* the smoothed RMSE of every unmeasured state over the whole run is at least 30 %
  below the filter's (a smoother uses the later measurements the filter has not seen);
* the run-averaged NEES of the smoothed estimate lies inside the 95 % chi-square
  bounds of 20 x 6 degrees of freedom (as tests/test_filters_crane.py does for the filter).
"""

import numpy as np
import pytest
from scipy.stats import chi2

from fmukf.examples import double_pendulum
from fmukf.filters import make_filter, run_filter
from fmukf.models import load_fmu_model

DT = 0.05
Q = np.diag([1e-8, 1e-6, 1e-8, 1e-6, 1e-8, 1e-6])
R = np.diag([0.005**2, 0.005**2])
N_RUNS, K = 20, 61
X_MC = np.array([0.0, 0.0, -np.pi / 2 + 0.05, 0.0, -0.03, 0.0])
P0 = np.eye(6) * 0.01**2
UNMEASURED = [1, 3, 4, 5]        # prismatic.v, rev.w, revolute2.phi, revolute2.w


@pytest.fixture(scope="module")
def crane():
    return load_fmu_model(double_pendulum(2), integrator="rk4", step=0.01)


@pytest.fixture(scope="module")
def monte_carlo(crane):
    rng = np.random.default_rng(11)
    times = DT * np.arange(K)
    u = 5.0 * np.sin(1.3 * times)[:, None]
    X = np.empty((K, N_RUNS, 6))
    X[0] = X_MC + rng.standard_normal((N_RUNS, 6)) @ np.linalg.cholesky(P0).T
    for k in range(1, K):
        X[k] = (crane.propagate(X[k - 1], u[k - 1], times[k - 1], times[k])
                + rng.standard_normal((N_RUNS, 6)) @ np.linalg.cholesky(Q).T)
    Y = np.stack([crane.output(X[k], u[k], times[k]) for k in range(K)])
    Y += rng.standard_normal(Y.shape) * np.sqrt(np.diag(R))
    return times, u, X, Y


@pytest.mark.parametrize("name", ["ekf", "ekf-sr", "ukf", "ukf-sr"])
def test_crane_smoother_beats_filter_and_is_consistent(crane, monte_carlo, name):
    times, u, X, Y = monte_carlo
    err_f = np.empty((N_RUNS, K, 6))
    err_s = np.empty((N_RUNS, K, 6))
    nees = np.empty((N_RUNS, K))
    for j in range(N_RUNS):
        run = run_filter(make_filter(name, crane, X_MC, P0, Q, R), times, u, Y[:, j], smooth=True)
        err_f[j] = X[:, j] - run.means
        e = err_s[j] = X[:, j] - run.smoothed.means
        nees[j] = np.einsum("ki,ki->k", e, np.linalg.solve(run.smoothed.covs, e[..., None])[..., 0])
    rmse_f = np.sqrt(np.mean(err_f ** 2, axis=(0, 1)))
    rmse_s = np.sqrt(np.mean(err_s ** 2, axis=(0, 1)))
    ratio = rmse_s / rmse_f
    assert np.all(ratio[UNMEASURED] <= 0.7), dict(zip(crane.state_names, ratio))
    lo, hi = chi2.ppf([0.025, 0.975], N_RUNS * 6) / N_RUNS
    assert lo < nees.mean() < hi, (nees.mean(), lo, hi)
