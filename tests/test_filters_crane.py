"""The double pendulum crane FMU (FMI 2, Model Exchange, RK4): consistency and convergence.

Plant: ``fmukf.examples.double_pendulum()`` loaded with ``load_fmu_model`` (6 states,
input u [N], outputs s and phi). Two checks:

* statistical consistency over 50 Monte Carlo runs with small swings and noise that
  matches Q and R: average NEES and NIS inside their 95% chi-square bounds, and each
  state's error inside its 3-sigma band >= 99% of the time after 1 s;
* the original library's case: only s and phi measured, a wrong initial guess, and a
  truth integrated independently (SciPy DOP853 on the sympy-derived equations of
  tests/crane_reference.py): all six states converge.
"""

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.stats import chi2

from crane_reference import X0, crane_outputs, crane_rhs
from fmukf.examples import double_pendulum
from fmukf.models import load_fmu_model
from fmukf.filters import make_filter, run_filter

pytestmark = pytest.mark.usefixtures("filter_path")   # compiled core and Python path

DT = 0.05
Q = np.diag([1e-8, 1e-6, 1e-8, 1e-6, 1e-8, 1e-6])      # per 0.05 s sample
R = np.diag([0.005**2, 0.005**2])                       # s [m], phi [rad]


@pytest.fixture(scope="module")
def crane():
    model = load_fmu_model(double_pendulum(2), integrator="rk4", step=0.01)
    assert model.state_names == ("prismatic.s", "prismatic.v", "rev.phi", "rev.w",
                                 "revolute2.phi", "revolute2.w")
    assert model.output_names == ("s", "phi")
    return model


# ---- Monte Carlo consistency -------------------------------------------------------------------
N_RUNS, K_MC = 50, 61                                   # 50 runs of 3 s
X_MC = np.array([0.0, 0.0, -np.pi / 2 + 0.05, 0.0, -0.03, 0.0])   # small swings about hanging
P0_MC = np.eye(6) * 0.01**2


@pytest.fixture(scope="module")
def monte_carlo(crane):
    """Truths x(k) = f(x(k-1), u) + w with w ~ N(0, Q) and x(0) ~ N(X_MC, P0_MC);
    measurements y = h(x) + v with v ~ N(0, R).

    All 50 truths go through the FMU as one batch per sample.
    """
    rng = np.random.default_rng(2)
    times = DT * np.arange(K_MC)
    u = 5.0 * np.sin(1.3 * times)[:, None]
    X = np.empty((K_MC, N_RUNS, 6))
    X[0] = X_MC + rng.standard_normal((N_RUNS, 6)) @ np.linalg.cholesky(P0_MC).T
    for k in range(1, K_MC):
        X[k] = (crane.propagate(X[k - 1], u[k - 1], times[k - 1], times[k])
                + rng.standard_normal((N_RUNS, 6)) @ np.linalg.cholesky(Q).T)
    Y = np.stack([crane.output(X[k], u[k], times[k]) for k in range(K_MC)])
    Y += rng.standard_normal(Y.shape) * np.sqrt(np.diag(R))
    return times, u, X, Y


@pytest.mark.parametrize("name", ["ekf", "ukf"])
def test_crane_monte_carlo_consistency(crane, monte_carlo, name):
    times, u, X, Y = monte_carlo
    nees = np.empty((N_RUNS, K_MC))
    nis = np.empty((N_RUNS, K_MC))
    z = np.empty((N_RUNS, K_MC, 6))
    for j in range(N_RUNS):
        run = run_filter(make_filter(name, crane, X_MC, P0_MC, Q, R), times, u, Y[:, j])
        e = X[:, j] - run.means
        nees[j] = np.einsum("ki,ki->k", e, np.linalg.solve(run.covs, e[..., None])[..., 0])
        nis[j] = run.nis
        z[j] = e / run.stds
    # The 95% bounds of one sample's N-run average; averaging over time as well only narrows
    # the spread, so these bounds are conservative for the time-and-run average.
    lo, hi = chi2.ppf([0.025, 0.975], N_RUNS * 6) / N_RUNS
    assert lo < nees.mean() < hi, (nees.mean(), lo, hi)
    lo, hi = chi2.ppf([0.025, 0.975], N_RUNS * 2) / N_RUNS
    assert lo < nis.mean() < hi, (nis.mean(), lo, hi)
    settled = times >= 1.0
    inside = np.mean(np.abs(z[:, settled]) < 3.0, axis=(0, 1))
    assert np.all(inside >= 0.99), dict(zip(crane.state_names, inside))


# ---- convergence from a wrong initial guess -------------------------------------------------
K_CONV = 121                                            # 6 s


@pytest.fixture(scope="module")
def swinging_truth():
    """The FMU's start state (rod 1 at -80 deg, rod 2 at +10 deg), driven by u = 8 sin(0.9 t) N,
    integrated sample by sample with u held, by SciPy on the independent equations of motion."""
    times = DT * np.arange(K_CONV)
    u = 8.0 * np.sin(0.9 * times)[:, None]
    x = [X0]
    for k in range(1, K_CONV):
        sol = solve_ivp(crane_rhs, (times[k - 1], times[k]), x[-1], args=(u[k - 1, 0],),
                        method="DOP853", rtol=1e-10, atol=1e-12)
        x.append(sol.y[:, -1])
    x = np.array(x)
    y = crane_outputs(x) + np.random.default_rng(4).standard_normal((K_CONV, 2)) * 0.01
    return times, u, x, y


@pytest.mark.parametrize("name", ["ekf", "ukf", "ekf-sr", "ukf-sr"])
def test_crane_converges_from_wrong_initial_guess(crane, swinging_truth, name, filter_path):
    times, u, x, y = swinging_truth
    guess = np.array([0.2, 0.0, -np.pi / 2, 0.0, 0.0, 0.0])     # at rest, hanging, 0.2 m off
    P0 = np.diag([0.3, 0.3, 0.3, 0.5, 0.3, 0.5]) ** 2
    filt = make_filter(name, crane, guess, P0, Q, np.diag([0.01**2] * 2))
    run = run_filter(filt, times, u, y)
    assert (filt.engine_steps > 0) == (filter_path == "compiled")
    late = times >= 2.0
    rmse = np.sqrt(np.mean((x[late] - run.means[late]) ** 2, axis=0))
    sd = run.stds[late].mean(axis=0)
    # A consistent filter's RMS error is about its own sd; 2 sd leaves room for the finite
    # window and the truth's (unmodelled) integration difference, and is far below the
    # initial errors of 0.2 m and 10 deg.
    assert np.all(rmse < 2.0 * sd), dict(zip(crane.state_names, rmse / sd))
    assert rmse[2] < 0.05 * abs(x[0, 2] - guess[2]) and rmse[4] < 0.05 * abs(x[0, 4] - guess[4])
    assert rmse[0] < 0.05 * 0.2
