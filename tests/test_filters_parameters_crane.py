"""Joint state and parameter estimation on the double pendulum crane (FMI 2, ME, RK4).

Truths: m_load = 20 kg, d_prismatic = 2 N.s/m, a sine force, process noise w ~ N(0, Q)
and x(0) ~ N(X_MC, P0_X) matched by the filter, s and phi measured with 5 mm / 5 mrad
noise, 10 s at 20 Hz. Each Monte Carlo run estimates one parameter with the other at
its true value:

* m_load from 15 kg, P0 = 25 kg^2, min = 1 (log transform);
* d_prismatic from 4 N.s/m (twice the truth), P0 = 4, [min, max] = [0, 10] (logit).

After 10 s the estimate must lie within 0.4 (kg, N.s/m) of the truth and within 3 of
its standard deviations in >= 90 % of the runs (measured: largest errors 0.11 kg at
sd 0.04-0.05 kg, 0.32 N.s/m at sd 0.21 N.s/m), for the EKF and the UKF (10 runs each;
the square-root forms on 3 runs), and no value written into the FMU (every sigma
point and finite-difference column) may leave [min, max]: the FMU model records the
lowest and highest value written. For d_prismatic an identity transform would have
left it: its first sigma points reach init - sqrt(n P0) = 4 - 5.3 < 0.
"""

import numpy as np
import pytest

from fmukf.examples import double_pendulum
from fmukf.filters import make_filter, run_filter
from fmukf.models import load_fmu_model
from fmukf.models.parameters import ParameterAugmentedModel, ParameterTransform

DT, K, STEP = 0.05, 201, 0.05
TRUE = {"m_load": 20.0, "d_prismatic": 2.0}
Q_X = np.diag([1e-8, 1e-6, 1e-8, 1e-6, 1e-8, 1e-6])
R = np.diag([0.005 ** 2, 0.005 ** 2])
X_MC = np.array([0.0, 0.0, -np.pi / 2 + 0.05, 0.0, -0.03, 0.0])
P0_X = np.eye(6) * 0.01 ** 2
N_RUNS = 10
CASES = {   # init, P0, bounds
    "m_load": (15.0, 25.0, (1.0, None)),
    "d_prismatic": (4.0, 4.0, (0.0, 10.0)),
}


@pytest.fixture(scope="module")
def monte_carlo():
    truth = load_fmu_model(double_pendulum(2), integrator="rk4", step=STEP, parameters=TRUE)
    rng = np.random.default_rng(5)
    times = DT * np.arange(K)
    u = 5.0 * np.sin(1.3 * times)[:, None]
    X = np.empty((K, N_RUNS, 6))
    X[0] = X_MC + rng.standard_normal((N_RUNS, 6)) @ np.linalg.cholesky(P0_X).T
    for k in range(1, K):
        X[k] = (truth.propagate(X[k - 1], u[k - 1], times[k - 1], times[k])
                + rng.standard_normal((N_RUNS, 6)) @ np.linalg.cholesky(Q_X).T)
    Y = np.stack([truth.output(X[k], u[k], times[k]) for k in range(K)])
    Y += rng.standard_normal(Y.shape) * np.sqrt(np.diag(R))
    truth.close()
    return times, u, Y


def estimate(name, parameter, runs, monte_carlo):
    """Final estimates and sds of ``parameter`` over ``runs`` runs, and the range written."""
    times, u, Y = monte_carlo
    init, P0, (lo, hi) = CASES[parameter]
    others = {k: v for k, v in TRUE.items() if k != parameter}
    base = load_fmu_model(double_pendulum(2), integrator="rk4", step=STEP,
                          parameters={**others, parameter: init})
    transform = ParameterTransform(lo, hi)
    with ParameterAugmentedModel(base, [parameter], [transform]) as model:
        zeta0 = model.unconstrained([init])
        gain2 = model.derivative(zeta0)[0] ** 2
        x0 = np.concatenate([X_MC, zeta0])
        P0_aug = np.zeros((7, 7))
        P0_aug[:6, :6], P0_aug[6, 6] = P0_X, P0 / gain2
        Q = np.zeros((7, 7))
        Q[:6, :6] = Q_X
        final = []
        for j in range(runs):
            run = run_filter(make_filter(name, model, x0, P0_aug, Q, R), times, u, Y[:, j])
            mean, cov = model.to_physical(run.means[-1], run.covs[-1])
            final.append((mean[6], np.sqrt(cov[6, 6])))
        written = base.parameter_range_written
    return np.array(final), written, (lo, hi), (init, P0)


@pytest.mark.parametrize("parameter", list(CASES))
@pytest.mark.parametrize("name,runs", [("ekf", N_RUNS), ("ukf", N_RUNS), ("ekf-sr", 3),
                                       ("ukf-sr", 3)])
def test_crane_parameter_is_recovered_within_bounds(monte_carlo, name, runs, parameter):
    final, (low, high), (lo, hi), (init, P0) = estimate(name, parameter, runs, monte_carlo)
    err = final[:, 0] - TRUE[parameter]
    close = (np.abs(err) < 0.4) & (np.abs(err) < 3 * final[:, 1])
    assert close.mean() >= 0.9, (parameter, name, final)
    assert lo <= low[0] and (hi is None or high[0] <= hi), (low, high)
    if parameter == "d_prismatic":   # the bounds matter: identity sigma points leave them
        assert init - np.sqrt(7 * P0) < lo
