"""Smoothers on a linear Gaussian model: every filter's smoother is the RTS smoother.

References: the closed-form Kalman filter and Rauch-Tung-Striebel recursion written
out below (direct ``np.linalg.solve`` / ``inv`` for gains), and filterpy's
``KalmanFilter.rts_smoother`` on the same problem.
"""

import numpy as np
import pytest
from filterpy.kalman import KalmanFilter

from fmukf.filters import FILTERS, make_filter, run_filter, smooth
from test_filters_linear import problem

TOL = 1e-10
UKF_OPTIONS = {"alpha": 1.0, "beta": 2.0, "kappa": 0.0}


def closed_form_rts(model, x0, P0, Q, R, u, ys):
    """Forward KF, then ms_k = m_k + G_k (ms_k+1 - m-_k+1),
    Ps_k = P_k + G_k (Ps_k+1 - P-_k+1) G_k^T, G_k = P_k A^T inv(P-_k+1)."""
    A, B, C, D = model.A, model.B, model.C, model.D
    x, P = x0.copy(), P0.copy()
    m, Pk, mp, Pp = [], [], [None], [None]
    for k in range(len(ys)):
        if k:
            x = A @ x + B @ u[k - 1]
            P = A @ P @ A.T + Q
            mp.append(x.copy())
            Pp.append(P.copy())
        S = C @ P @ C.T + R
        K = P @ C.T @ np.linalg.inv(S)
        x = x + K @ (ys[k] - C @ x - D @ u[k])
        P = (np.eye(3) - K @ C) @ P
        m.append(x.copy())
        Pk.append(P.copy())
    ms, Ps = [m[-1]], [Pk[-1]]
    for k in range(len(ys) - 2, -1, -1):
        G = Pk[k] @ A.T @ np.linalg.inv(Pp[k + 1])
        ms.insert(0, m[k] + G @ (ms[0] - mp[k + 1]))
        Ps.insert(0, Pk[k] + G @ (Ps[0] - Pp[k + 1]) @ G.T)
    return np.array(ms), np.array(Ps)


def filterpy_rts(model, x0, P0, Q, R, u, ys):
    """filterpy's rts_smoother over filterpy's own filter (it has no input term, so the
    comparison runs without inputs). fmukf's run starts with an update at t0, so the
    filter loop is written out (update first) rather than filterpy's batch_filter."""
    kf = KalmanFilter(dim_x=3, dim_z=2)
    kf.F, kf.H, kf.Q, kf.R = model.A, model.C, Q, R
    kf.x, kf.P = x0.copy(), P0.copy()
    Xs, Ps, Fs, Qs = [], [], [], []
    for k in range(len(ys)):
        if k:
            kf.predict()
        kf.update(ys[k])
        Xs.append(kf.x.copy())
        Ps.append(kf.P.copy())
        Fs.append(model.A)
        Qs.append(Q)
    xs, Pss, _, _ = kf.rts_smoother(np.array(Xs), np.array(Ps), Fs, Qs)
    return xs, Pss


def options(name):
    return UKF_OPTIONS if name.startswith("ukf") else {}


@pytest.mark.parametrize("name", list(FILTERS))
def test_smoother_matches_closed_form_rts(name):
    model, x0, P0, Q, R, times, u, ys = problem(feedthrough=True)
    run = run_filter(make_filter(name, model, x0, P0, Q, R, **options(name)), times, u, ys,
                     smooth=True)
    ms, Ps = closed_form_rts(model, x0, P0, Q, R, u, ys)
    np.testing.assert_allclose(run.smoothed.means, ms, rtol=0, atol=TOL)
    np.testing.assert_allclose(run.smoothed.covs, Ps, rtol=0, atol=TOL)
    np.testing.assert_allclose(run.smoothed.stds, np.sqrt(np.einsum("kii->ki", Ps)), atol=TOL)
    np.testing.assert_array_equal(run.smoothed.times, times)
    # the smoother reduces every state's variance somewhere and never raises it
    assert np.all(run.smoothed.stds <= run.stds + 1e-12)
    table = run.to_table()
    np.testing.assert_array_equal(table["v:smoothed"], run.smoothed.means[:, 1])
    np.testing.assert_array_equal(table["a:smoothed_sd"], run.smoothed.stds[:, 2])


@pytest.mark.parametrize("name", ["ekf", "ukf"])
def test_smoother_matches_filterpy_rts(name):
    model, x0, P0, Q, R, times, u, ys = problem(feedthrough=False)
    u = np.zeros_like(u)
    run = run_filter(make_filter(name, model, x0, P0, Q, R, **options(name)), times, u, ys,
                     smooth=True)
    xs, Ps = filterpy_rts(model, x0, P0, Q, R, u, ys)
    np.testing.assert_allclose(run.smoothed.means, xs, rtol=0, atol=TOL)
    np.testing.assert_allclose(run.smoothed.covs, Ps, rtol=0, atol=TOL)


@pytest.mark.parametrize("name", ["ekf", "ukf-sr"])
def test_first_predict_smoother_matches_filterpy_batch_filter_and_rts(name):
    """With ``first="predict"`` the run is filterpy's own ``batch_filter`` (predict first),
    and its smoother filterpy's ``rts_smoother`` over that: the step into sample 0 is no
    smoothing link."""
    model, x0, P0, Q, R, times, u, ys = problem(feedthrough=False)
    u = np.zeros_like(u)
    flt = make_filter(name, model, x0, P0, Q, R, t0=times[0] - (times[1] - times[0]),
                      **options(name))
    run = run_filter(flt, times, u, ys, smooth=True, first="predict")
    kf = KalmanFilter(dim_x=3, dim_z=2)
    kf.F, kf.H, kf.Q, kf.R = model.A, model.C, Q, R
    kf.x, kf.P = x0.copy(), P0.copy()
    means, covs, _, _ = kf.batch_filter(list(ys))
    xs, Ps, _, _ = kf.rts_smoother(means, covs)
    np.testing.assert_allclose(run.means, means, rtol=0, atol=TOL)
    np.testing.assert_allclose(run.smoothed.means, xs, rtol=0, atol=TOL)
    np.testing.assert_allclose(run.smoothed.covs, Ps, rtol=0, atol=TOL)


def test_run_filter_lag_is_the_fixed_lag_smoother_of_its_record():
    """``run_filter(..., lag=N)`` (no ``smooth`` needed) holds ``smooth(record, lag=N)``."""
    model, x0, P0, Q, R, times, u, ys = problem(feedthrough=True)
    run = run_filter(make_filter("ekf", model, x0, P0, Q, R), times[:40], u[:40], ys[:40],
                     lag=5)
    ref = smooth(run.smoothing_record, lag=5)
    np.testing.assert_array_equal(run.smoothed.means, ref.means)
    np.testing.assert_array_equal(run.smoothed.covs, ref.covs)
    assert run.smoothed.lag == 5 and smooth(run).lag is None
    assert np.max(np.abs(run.smoothed.means - smooth(run).means)) > 1e-3
    with pytest.raises(ValueError, match="lag must be a whole number of samples >= 0, got 2.5"):
        run_filter(make_filter("ekf", model, x0, P0, Q, R), times[:5], u[:5], ys[:5], lag=2.5)


@pytest.mark.parametrize("dense, sqrt", [("ekf", "ekf-sr"), ("ukf", "ukf-sr")])
def test_square_root_smoother_equals_dense(dense, sqrt):
    """Off the linear case too: a UKF with alpha = 0.5 (negative Wc_0 downdate path)."""
    model, x0, P0, Q, R, times, u, ys = problem(feedthrough=True)
    opts = {"alpha": 0.5} if dense == "ukf" else {}
    a = run_filter(make_filter(dense, model, x0, P0, Q, R, **opts), times, u, ys, smooth=True)
    b = run_filter(make_filter(sqrt, model, x0, P0, Q, R, **opts), times, u, ys,
                   keep_for_smoothing=True)
    assert b.smoothed is None
    sb = smooth(b)
    np.testing.assert_allclose(sb.means, a.smoothed.means, rtol=0, atol=1e-12)
    np.testing.assert_allclose(sb.covs, a.smoothed.covs, rtol=0, atol=1e-12)


def test_smooth_without_record_is_refused():
    model, x0, P0, Q, R, times, u, ys = problem(feedthrough=True)
    run = run_filter(make_filter("ekf", model, x0, P0, Q, R), times[:5], u[:5], ys[:5])
    assert run.smoothing_record is None
    with pytest.raises(ValueError, match="keep_for_smoothing=True"):
        smooth(run)


def test_one_sample_smooths_to_the_posterior():
    model, x0, P0, Q, R, times, u, ys = problem(feedthrough=True)
    run = run_filter(make_filter("ukf-sr", model, x0, P0, Q, R), times[:1], u[:1], ys[:1],
                     smooth=True)
    np.testing.assert_array_equal(run.smoothed.means, run.means)
    np.testing.assert_allclose(run.smoothed.covs, run.covs, atol=1e-15)


@pytest.mark.parametrize("name", ["ekf", "ukf-sr"])
def test_fixed_lag_is_the_smoother_of_the_data_up_to_k_plus_lag(name):
    """Reference: the closed-form RTS smoother over the first k + N + 1 samples, at k."""
    model, x0, P0, Q, R, times, u, ys = problem(feedthrough=True)
    K, N = 40, 5
    run = run_filter(make_filter(name, model, x0, P0, Q, R, **options(name)), times[:K], u[:K],
                     ys[:K], keep_for_smoothing=True)
    lagged = smooth(run, lag=N)
    for k in range(K):
        j = min(k + N, K - 1)
        ms, Ps = closed_form_rts(model, x0, P0, Q, R, u[:j + 1], ys[:j + 1])
        np.testing.assert_allclose(lagged.means[k], ms[k], rtol=0, atol=TOL)
        np.testing.assert_allclose(lagged.covs[k], Ps[k], rtol=0, atol=TOL)
    np.testing.assert_allclose(smooth(run, lag=0).means, run.means, atol=1e-12)
    full = smooth(run)
    np.testing.assert_array_equal(smooth(run, lag=K).means, full.means)
    np.testing.assert_array_equal(lagged.gains, full.gains)
    with pytest.raises(ValueError, match="lag must be a whole number of samples >= 0, got -1"):
        smooth(run, lag=-1)


@pytest.mark.parametrize("name", ["ekf", "ukf-sr"])
def test_gains_of_a_run_with_gaps_follow_the_steps_and_are_nan_across_a_gap(name):
    """``Estimator.run(allow_gaps=True, smooth=True)`` restarts the filter and its smoother
    after a gap. ``gains[k]`` is the gain of step k -> k + 1: the closed-form
    ``G_k = P_k A^T (P-_k+1)^-1`` of the KF restarted from the spec's ``x0``, ``P0`` in
    each segment (gains of a linear model do not depend on the data), and NaN for the
    step across the gap, which no smoother takes."""
    from fmukf.estimator import Estimator
    from fmukf.spec import FilterSpec, InputSpec, OutputSpec, StateSpec

    model, _, _, _, _, _, u, ys = problem(feedthrough=True)
    A, C = model.A, model.C
    x0, P0 = np.array([0.3, -0.2, 0.1]), np.array([1.0, 0.5, 0.25])
    Q, R = np.array([1e-3, 2e-3, 5e-4]), np.array([0.04, 0.09])
    spec = FilterSpec(
        fmu="linear.fmu", algorithm=name, sample_time=0.1, options=options(name),
        states=tuple(StateSpec(n, float(a), float(q), float(p))
                     for n, a, q, p in zip(model.state_names, x0, Q, P0)),
        outputs=tuple(OutputSpec(n, float(r), n, gate=False)
                      for n, r in zip(model.output_names, R)),
        inputs=(InputSpec("f", "f"),))
    K1, K2 = 12, 9
    K = K1 + K2
    t = np.concatenate([0.1 * np.arange(K1), 1000.0 + 0.1 * np.arange(K2)])
    data = {"time": t, "f": u[:K, 0], "yp": ys[:K, 0], "ymix": ys[:K, 1]}
    run = Estimator(spec, model=model).run(data, allow_gaps=True, smooth=True)

    def segment_gains(n):
        P, post, prior = np.diag(P0), [], [None]
        for k in range(n):
            if k:
                P = A @ P @ A.T + np.diag(Q)
                prior.append(P)
            gain = P @ C.T @ np.linalg.inv(C @ P @ C.T + np.diag(R))
            P = (np.eye(3) - gain @ C) @ P
            post.append(P)
        return [post[k] @ A.T @ np.linalg.inv(prior[k + 1]) for k in range(n - 1)]

    expected = np.array(segment_gains(K1) + [np.full((3, 3), np.nan)] + segment_gains(K2))
    gains = run.result.smoothed.gains
    assert gains.shape == (K - 1, 3, 3)
    np.testing.assert_allclose(gains, expected, rtol=0, atol=1e-10)   # NaN where expected NaN
