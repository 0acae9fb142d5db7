"""On a linear Gaussian model every filter is the Kalman filter.

References: the closed-form Kalman recursion written out below (with a direct
``np.linalg.solve`` for the gain and SciPy's Gaussian log-density), and
filterpy's ``KalmanFilter`` on the same problem.
"""

import numpy as np
import pytest
from filterpy.kalman import KalmanFilter
from scipy.stats import multivariate_normal

from fmukf.filters import FILTERS, make_filter, run_filter
from fmukf.models.linear import LinearModel

K_STEPS = 200
TOL = 1e-10
# alpha = 0.5, a spread other than the default alpha = 1 (which tests/test_filters_robust.py
# holds to the closed form far from zero); alpha = 1e-3 would carry ~1e6 eps of round-off.
UKF_OPTIONS = {"alpha": 0.5, "beta": 2.0, "kappa": 0.0}


def options(name):
    return UKF_OPTIONS if name.startswith("ukf") else {}


def problem(feedthrough: bool):
    rng = np.random.default_rng(2024)
    dt = 0.1
    A = np.array([[1.0, dt, 0.5 * dt**2], [0.0, 1.0, dt], [0.0, 0.0, 0.95]])
    B = np.array([[0.0], [dt], [0.2]])
    C = np.array([[1.0, 0.0, 0.0], [0.3, 1.0, -0.5]])
    D = np.array([[0.4], [0.0]]) if feedthrough else np.zeros((2, 1))
    G = rng.standard_normal((3, 3)) * 0.05
    Q = G @ G.T + 1e-4 * np.eye(3)
    R = np.array([[0.04, 0.01], [0.01, 0.09]])
    P0 = np.diag([1.0, 0.5, 0.25])
    x0 = np.array([0.3, -0.2, 0.1])
    u = np.sin(0.05 * np.arange(K_STEPS))[:, None]
    x = rng.multivariate_normal(x0, P0)
    ys = []
    for k in range(K_STEPS):
        if k:
            x = A @ x + B @ u[k - 1] + rng.multivariate_normal(np.zeros(3), Q)
        ys.append(C @ x + D @ u[k] + rng.multivariate_normal(np.zeros(2), R))
    model = LinearModel(A, C, B, D, state_names=["p", "v", "a"], input_names=["f"],
                        output_names=["yp", "ymix"])
    times = dt * np.arange(K_STEPS)
    return model, x0, P0, Q, R, times, u, np.array(ys)


def closed_form_kf(model, x0, P0, Q, R, u, ys):
    """x- = A x + B u;  P- = A P A^T + Q;  K = P- C^T (C P- C^T + R)^-1;  P = (I - K C) P-."""
    A, B, C, D = model.A, model.B, model.C, model.D
    x, P = x0.copy(), P0.copy()
    means, covs, nis, ll = [], [], [], []
    for k in range(len(ys)):
        if k:
            x = A @ x + B @ u[k - 1]
            P = A @ P @ A.T + Q
        S = C @ P @ C.T + R
        K = np.linalg.solve(S, C @ P).T
        nu = ys[k] - C @ x - D @ u[k]
        nis.append(nu @ np.linalg.solve(S, nu))
        ll.append(multivariate_normal(np.zeros(2), S).logpdf(nu))
        x = x + K @ nu
        P = (np.eye(3) - K @ C) @ P
        means.append(x)
        covs.append(P)
    return np.array(means), np.array(covs), np.array(nis), np.array(ll)


def filterpy_kf(model, x0, P0, Q, R, u, ys):
    kf = KalmanFilter(dim_x=3, dim_z=2, dim_u=1)
    kf.F, kf.B, kf.H, kf.Q, kf.R = model.A, model.B, model.C, Q, R
    kf.x, kf.P = x0.copy(), P0.copy()
    means, covs = [], []
    for k in range(len(ys)):
        if k:
            kf.predict(u=u[k - 1])
        kf.update(ys[k] - model.D @ u[k])
        means.append(kf.x.copy())
        covs.append(kf.P.copy())
    return np.array(means), np.array(covs)


@pytest.mark.parametrize("name", list(FILTERS))
def test_matches_closed_form_kalman_filter(name):
    model, x0, P0, Q, R, times, u, ys = problem(feedthrough=True)
    run = run_filter(make_filter(name, model, x0, P0, Q, R, **options(name)),
                     times, u, ys)
    means, covs, nis, ll = closed_form_kf(model, x0, P0, Q, R, u, ys)
    np.testing.assert_allclose(run.means, means, rtol=0, atol=TOL)
    np.testing.assert_allclose(run.covs, covs, rtol=0, atol=TOL)
    np.testing.assert_allclose(run.stds, np.sqrt(np.einsum("kii->ki", covs)), rtol=0, atol=TOL)
    np.testing.assert_allclose(run.nis, nis, rtol=1e-9, atol=1e-10)
    np.testing.assert_allclose(run.log_likelihoods, ll, rtol=1e-10, atol=1e-10)
    assert run.log_likelihood == pytest.approx(ll.sum(), rel=1e-12)
    np.testing.assert_array_equal(run.nis_dof, 2)
    # estimated outputs are the model outputs at the posterior means
    np.testing.assert_allclose(run.outputs, means @ model.C.T + u @ model.D.T, atol=TOL)


@pytest.mark.parametrize("name", list(FILTERS))
def test_matches_filterpy_kalman_filter(name):
    model, x0, P0, Q, R, times, u, ys = problem(feedthrough=False)
    run = run_filter(make_filter(name, model, x0, P0, Q, R, **options(name)), times, u, ys)
    means, covs = filterpy_kf(model, x0, P0, Q, R, u, ys)
    np.testing.assert_allclose(run.means, means, rtol=0, atol=TOL)
    np.testing.assert_allclose(run.covs, covs, rtol=0, atol=TOL)


@pytest.mark.parametrize("name", list(FILTERS))
def test_first_predict_matches_filterpy_batch_filter(name):
    """``first="predict"`` is filterpy's ``batch_filter`` (predict, then update, for every
    measurement; no hand-made first row), given the inputs fmukf holds over each step:
    the previous sample's, and the first one's before it."""
    model, x0, P0, Q, R, times, u, ys = problem(feedthrough=False)
    dt = times[1] - times[0]
    flt = make_filter(name, model, x0, P0, Q, R, t0=times[0] - dt, **options(name))
    run = run_filter(flt, times, u, ys, first="predict")
    kf = KalmanFilter(dim_x=3, dim_z=2, dim_u=1)
    kf.F, kf.B, kf.H, kf.Q, kf.R = model.A, model.B, model.C, Q, R
    kf.x, kf.P = x0.copy(), P0.copy()
    held = np.concatenate([u[:1], u[:-1]])
    means, covs, _, _ = kf.batch_filter(list(ys), us=list(held))
    np.testing.assert_allclose(run.means, means, rtol=0, atol=TOL)
    np.testing.assert_allclose(run.covs, covs, rtol=0, atol=TOL)


def test_nis_is_chi_square_on_average():
    """The data follow the model, so the mean NIS over 200 steps lies in the 99.9% chi2 band."""
    from scipy.stats import chi2

    model, x0, P0, Q, R, times, u, ys = problem(feedthrough=True)
    run = run_filter(make_filter("ekf", model, x0, P0, Q, R), times, u, ys)
    lo, hi = chi2.ppf([0.0005, 0.9995], K_STEPS * 2) / K_STEPS
    assert lo < run.nis.mean() < hi


def test_step_equals_predict_then_update():
    model, x0, P0, Q, R, times, u, ys = problem(feedthrough=True)
    a = make_filter("ukf", model, x0, P0, Q, R)
    b = make_filter("ukf", model, x0, P0, Q, R)
    ra = a.step(0.0, 0.1, u[0], ys[1], u[1])
    b.predict(u[0], 0.0, 0.1)
    rb = b.update(ys[1], u[1], 0.1)
    np.testing.assert_array_equal(a.mean, b.mean)
    np.testing.assert_array_equal(a.cov, b.cov)
    assert ra.nis == rb.nis and ra.log_likelihood == rb.log_likelihood
    assert a.time == 0.1
