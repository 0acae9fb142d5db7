"""Nonlinear model: UKF == filterpy's UnscentedKalmanFilter, EKF == filterpy's
ExtendedKalmanFilter given the same Jacobians, square-root == plain twin."""

import numpy as np
import pytest
from filterpy.kalman import ExtendedKalmanFilter, MerweScaledSigmaPoints, UnscentedKalmanFilter

from fmukf.filters import EKF, UKF, SquareRootEKF, SquareRootUKF, run_filter
from test_filters_models import DT, Pendulum, simulate

K_STEPS = 200


def problem():
    model = Pendulum()
    x0 = np.array([0.6, -0.3, 0.05])
    P0 = np.diag([0.04, 0.09, 0.01])
    Q = np.array([[1e-5, 2e-6, 0.0], [2e-6, 4e-4, 0.0], [0.0, 0.0, 1e-6]])
    R = np.array([[4e-3, 1e-3], [1e-3, 9e-3]])
    u = 0.5 * np.cos(0.3 * np.arange(K_STEPS))[:, None]
    ys = simulate(model, x0, P0, Q, R, u, K_STEPS, seed=11)
    times = DT * np.arange(K_STEPS)
    return model, x0, P0, Q, R, times, u, ys


def filterpy_ukf(model, x0, P0, Q, R, u, ys, alpha, beta, kappa):
    points = MerweScaledSigmaPoints(3, alpha=alpha, beta=beta, kappa=kappa)
    ukf = UnscentedKalmanFilter(dim_x=3, dim_z=2, dt=DT, points=points,
                                fx=lambda x, dt, u: model.propagate(x, u, 0.0, dt),
                                hx=lambda x, u: model.output(x, u, 0.0))
    ukf.x, ukf.P, ukf.Q, ukf.R = x0.copy(), P0.copy(), Q, R
    means, covs = [], []
    ukf.sigmas_f = points.sigma_points(ukf.x, ukf.P)  # the first update uses the prior's points
    for k in range(len(ys)):
        if k:
            ukf.predict(u=u[k - 1])
        ukf.update(ys[k], u=u[k])
        means.append(ukf.x.copy())
        covs.append(ukf.P.copy())
    return np.array(means), np.array(covs)


class _NonlinearEKF(ExtendedKalmanFilter):
    def predict_x(self, u=0):
        self.x = self.fx(self.x, u)


def filterpy_ekf(model, x0, P0, Q, R, u, ys):
    ekf = _NonlinearEKF(dim_x=3, dim_z=2)
    ekf.fx = lambda x, uk: model.propagate(x, uk, 0.0, DT)
    ekf.x, ekf.P, ekf.Q, ekf.R = x0.copy(), P0.copy(), Q, R
    means, covs = [], []
    for k in range(len(ys)):
        if k:
            ekf.F = model.F_jac(ekf.x)
            ekf.predict(u=u[k - 1])
        ekf.update(ys[k], HJacobian=model.H_jac, Hx=lambda x, uk: model.output(x, uk, 0.0),
                   hx_args=(u[k],))
        means.append(ekf.x.copy())
        covs.append(ekf.P.copy())
    return np.array(means), np.array(covs)


@pytest.mark.parametrize("alpha, beta, kappa", [(0.5, 2.0, 0.0), (1.0, 0.0, 1.0)])
def test_ukf_matches_filterpy_unscented_kalman_filter(alpha, beta, kappa):
    model, x0, P0, Q, R, times, u, ys = problem()
    run = run_filter(UKF(model, x0, P0, Q, R, alpha=alpha, beta=beta, kappa=kappa), times, u, ys)
    means, covs = filterpy_ukf(model, x0, P0, Q, R, u, ys, alpha, beta, kappa)
    np.testing.assert_allclose(run.means, means, rtol=0, atol=1e-10)
    np.testing.assert_allclose(run.covs, covs, rtol=0, atol=1e-10)


def test_ukf_default_sigma_points_match_filterpy():
    """Defaults alpha=1, beta=2, kappa=0: positive weights ~1/n, no round-off amplification."""
    model, x0, P0, Q, R, times, u, ys = problem()
    run = run_filter(UKF(model, x0, P0, Q, R), times, u, ys)
    means, covs = filterpy_ukf(model, x0, P0, Q, R, u, ys, 1.0, 2.0, 0.0)
    np.testing.assert_allclose(run.means, means, rtol=0, atol=1e-10)
    np.testing.assert_allclose(run.covs, covs, rtol=0, atol=1e-10)


def test_ekf_matches_filterpy_extended_kalman_filter():
    model, x0, P0, Q, R, times, u, ys = problem()
    run = run_filter(EKF(model, x0, P0, Q, R), times, u, ys)
    means, covs = filterpy_ekf(model, x0, P0, Q, R, u, ys)
    np.testing.assert_allclose(run.means, means, rtol=0, atol=1e-10)
    np.testing.assert_allclose(run.covs, covs, rtol=0, atol=1e-10)


@pytest.mark.parametrize("plain, sqrt, options, tol", [
    (EKF, SquareRootEKF, {}, 1e-9),
    (UKF, SquareRootUKF, {"alpha": 0.5}, 1e-9),
    (UKF, SquareRootUKF, {}, 1e-9),
])
def test_square_root_matches_plain_twin(plain, sqrt, options, tol):
    model, x0, P0, Q, R, times, u, ys = problem()
    a = run_filter(plain(model, x0, P0, Q, R, **options), times, u, ys)
    b = run_filter(sqrt(model, x0, P0, Q, R, **options), times, u, ys)
    np.testing.assert_allclose(b.means, a.means, rtol=0, atol=tol)
    np.testing.assert_allclose(b.covs, a.covs, rtol=0, atol=tol)
    np.testing.assert_allclose(b.log_likelihoods, a.log_likelihoods, rtol=tol, atol=tol)


def test_ekf_uses_the_models_jacobians():
    """A model whose Jacobian methods are wrong on purpose must change the EKF result."""

    class WrongJacobian(Pendulum):
        def F_jac(self, x):
            return 0.5 * super().F_jac(x)

    model, x0, P0, Q, R, times, u, ys = problem()
    good = run_filter(EKF(model, x0, P0, Q, R), times[:3], u[:3], ys[:3])
    bad = run_filter(EKF(WrongJacobian(), x0, P0, Q, R), times[:3], u[:3], ys[:3])
    assert np.max(np.abs(good.covs[-1] - bad.covs[-1])) > 1e-3
    # and it is exactly filterpy's EKF given that wrong Jacobian
    means, covs = filterpy_ekf(WrongJacobian(), x0, P0, Q, R, u[:3], ys[:3])
    np.testing.assert_allclose(bad.means, means, rtol=0, atol=1e-12)
    np.testing.assert_allclose(bad.covs, covs, rtol=0, atol=1e-12)


def test_ukf_propagates_all_sigma_points_in_one_batched_call():
    calls = []

    class Counting(Pendulum):
        def _propagate_batch(self, X, u, t0, t1):
            calls.append(("f", X.shape))
            return super()._propagate_batch(X, u, t0, t1)

        def _output_batch(self, X, u, t):
            calls.append(("h", X.shape))
            return super()._output_batch(X, u, t)

    model, x0, P0, Q, R, times, u, ys = problem()
    f = UKF(Counting(), x0, P0, Q, R)
    calls.clear()       # construction checks R against H P0 H^T (one output Jacobian)
    f.step(0.0, DT, u[0], ys[1])
    assert calls == [("f", (7, 3)), ("h", (7, 3))]


def filterpy_predict_first(flt, model, u, ys, ekf: bool):
    """filterpy's own convention: ``x``, ``P`` before the first measurement, then predict
    and update for every sample (the input held over a step is the previous sample's, the
    first one held before it too)."""
    means, covs = [], []
    for k in range(len(ys)):
        uk = u[k - 1] if k else u[0]
        if ekf:
            flt.F = model.F_jac(flt.x)
            flt.predict(u=uk)
            flt.update(ys[k], HJacobian=model.H_jac, Hx=lambda x, u_: model.output(x, u_, 0.0),
                       hx_args=(u[k],))
        else:
            flt.predict(u=uk)
            flt.update(ys[k], u=u[k])
        means.append(flt.x.copy())
        covs.append(flt.P.copy())
    return np.array(means), np.array(covs)


@pytest.mark.parametrize("name", ["ukf", "ukf-sr", "ekf", "ekf-sr"])
def test_first_predict_matches_filterpy_predict_then_update(name):
    """``first="predict"`` with the filter's t0 one step before the first sample is
    filterpy's loop with no hand-made first row; the default differs from it."""
    model, x0, P0, Q, R, times, u, ys = problem()
    cls = {"ukf": UKF, "ukf-sr": SquareRootUKF, "ekf": EKF, "ekf-sr": SquareRootEKF}[name]
    run = run_filter(cls(model, x0, P0, Q, R, t0=times[0] - DT), times, u, ys, first="predict")
    if name.startswith("ukf"):
        ref = UnscentedKalmanFilter(dim_x=3, dim_z=2, dt=DT,
                                    points=MerweScaledSigmaPoints(3, alpha=1.0, beta=2.0,
                                                                  kappa=0.0),
                                    fx=lambda x, dt, u: model.propagate(x, u, 0.0, dt),
                                    hx=lambda x, u: model.output(x, u, 0.0))
    else:
        ref = _NonlinearEKF(dim_x=3, dim_z=2)
        ref.fx = lambda x, uk: model.propagate(x, uk, 0.0, DT)
    ref.x, ref.P, ref.Q, ref.R = x0.copy(), P0.copy(), Q, R
    means, covs = filterpy_predict_first(ref, model, u, ys, ekf=name.startswith("ekf"))
    tol = 1e-10 if name in ("ukf", "ekf") else 1e-9
    np.testing.assert_allclose(run.means, means, rtol=0, atol=tol)
    np.testing.assert_allclose(run.covs, covs, rtol=0, atol=tol)
    default = run_filter(cls(model, x0, P0, Q, R), times, u, ys)
    assert np.max(np.abs(default.means[0] - means[0])) > 1e-3


def test_first_predict_needs_the_filter_before_the_first_sample():
    model, x0, P0, Q, R, times, u, ys = problem()
    with pytest.raises(ValueError, match=r"first='predict' .* the filter's estimate is at "
                                         r"t = 0\.0; make the filter with an earlier t0"):
        run_filter(UKF(model, x0, P0, Q, R), times, u, ys, first="predict")
    with pytest.raises(ValueError, match="first must be 'update' or 'predict', got 'x'"):
        run_filter(UKF(model, x0, P0, Q, R), times, u, ys, first="x")
