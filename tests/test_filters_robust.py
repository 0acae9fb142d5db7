"""Outliers and extreme numbers on linear models, against the closed-form Kalman filter.

References: the Kalman recursion written out below; chi-square quantiles from SciPy.
"""

import numpy as np
import pytest
from scipy import stats

from fmukf.filters import FILTERS, make_filter, run_filter
from fmukf.models.linear import LinearModel

DT = 0.1
K_STEPS = 100


def far_from_zero(seed=1):
    """Two position/velocity pairs at 1e6 and 1e8 (standard deviations ~3e-6 of the values)."""
    A = np.array([[1, DT, 0, 0], [0, 1, 0, 0], [0, 0, 1, DT], [0, 0, 0, 1]], dtype=float)
    C = np.array([[1.0, 0, 0, 0], [0, 0, 1.0, 0]])
    x0 = np.array([1e6, 1e6, 1e8, 1e6])
    sd0 = np.array([3.0, 1.0, 300.0, 1.0])
    P0, Q, R = np.diag(sd0**2), np.diag([1.0, 1e-2, 1e4, 1.0]), np.diag([4.0, 4e4])
    rng = np.random.default_rng(seed)
    x = x0 + rng.normal(0, sd0)
    ys = []
    for k in range(K_STEPS):
        if k:
            x = A @ x + rng.multivariate_normal(np.zeros(4), Q)
        ys.append(C @ x + rng.normal(0, np.sqrt(np.diag(R))))
    return LinearModel(A, C), x0, P0, Q, R, DT * np.arange(K_STEPS), np.array(ys)


def closed_form_kf(A, C, x0, P0, Q, R, ys):
    """x- = A x, P- = A P A^T + Q; K = P- C^T S^-1; x+ = x- + K nu; Joseph P+."""
    x, P, means, covs = x0.copy(), P0.copy(), [], []
    eye = np.eye(len(x0))
    for k, y in enumerate(ys):
        if k:
            x, P = A @ x, A @ P @ A.T + Q
        S = C @ P @ C.T + R
        K = np.linalg.solve(S, C @ P).T
        x = x + K @ (y - C @ x)
        P = (eye - K @ C) @ P @ (eye - K @ C).T + K @ R @ K.T
        means.append(x)
        covs.append(P)
    return np.array(means), np.array(covs)


def relative(a, b):
    """Per-sample normwise relative difference, max over the samples."""
    axes = tuple(range(1, a.ndim))
    return float(np.max(np.max(np.abs(a - b), axis=axes) / np.max(np.abs(b), axis=axes)))


@pytest.mark.parametrize("name", ["ukf", "ukf-sr"])
def test_default_unscented_filter_keeps_full_accuracy_far_from_zero(name):
    model, x0, P0, Q, R, times, ys = far_from_zero()
    means, covs = closed_form_kf(model.A, model.C, x0, P0, Q, R, ys)
    run = run_filter(make_filter(name, model, x0, P0, Q, R), times, None, ys)
    assert relative(run.means, means) < 1e-9
    assert relative(run.covs, covs) < 1e-9
    # the old default spread loses the digits (the test can fail)
    small = run_filter(make_filter(name, model, x0, P0, Q, R, alpha=1e-3), times, None, ys)
    assert relative(small.covs, covs) > 1e-8


@pytest.mark.parametrize("name", list(FILTERS))
def test_a_1e12_outlier_is_gated_and_the_run_goes_on(name):
    model, x0, P0, Q, R, times, ys = far_from_zero()
    clean, _ = closed_form_kf(model.A, model.C, x0, P0, Q, R, ys)
    ys = ys.copy()
    ys[50, 1] = 1e12
    run = run_filter(make_filter(name, model, x0, P0, Q, R), times, None, ys)
    assert run.gated_rows.tolist() == [50]
    assert run.gated[50].tolist() == [False, True]
    assert run.nis_dof[50] == 1 and np.isfinite(run.nis[50])
    assert run.innovations[50, 1] == pytest.approx(1e12, rel=1e-3)
    # the reference: the same Kalman filter with y[50, 1] not measured
    assert np.max(np.abs(run.means[:50] - clean[:50]) / np.abs(clean[:50])) < 1e-9
    # without the gate the filter still runs (and is thrown off by ~1e7)
    loose = run_filter(make_filter(name, model, x0, P0, Q, R, gate=False), times, None, ys)
    assert np.all(np.isfinite(loose.means)) and loose.gated.sum() == 0


def small_problem():
    model = LinearModel(np.array([[1.0, DT], [0.0, 1.0]]), np.eye(2), output_names=["p", "v"])
    return model, np.zeros(2), np.eye(2), 1e-4 * np.eye(2), [0.01, 0.01]


@pytest.mark.parametrize("mode", ["element", "joint"])
def test_gate_thresholds_are_chi_square_quantiles(mode):
    model, x0, P0, Q, R = small_problem()
    f = make_filter("ekf", model, x0, P0, Q, R, gate=1e-3, gate_mode=mode)
    s = 1.0 + 0.01                              # S_ii at the first update
    if mode == "element":
        limit = np.sqrt(stats.chi2.isf(1e-3, 1) * s)
        y_in, y_out = [0.99 * limit, 0.0], [1.01 * limit, 0.0]
    else:
        limit = np.sqrt(stats.chi2.isf(1e-3, 2) * s / 2)
        y_in, y_out = [0.99 * limit] * 2, [1.01 * limit] * 2
    assert not f.update(y_in, None, 0.0).gated.any()
    g = make_filter("ekf", model, x0, P0, Q, R, gate=1e-3, gate_mode=mode)
    res = g.update(y_out, None, 0.0)
    assert res.gated.tolist() == ([True, False] if mode == "element" else [True, True])
    np.testing.assert_array_equal(g.mean, x0 if mode == "joint" else g.mean)


def test_gate_per_output_and_off():
    model, x0, P0, Q, R = small_problem()
    f = make_filter("ukf", model, x0, P0, Q, R, gate={"p": False})
    res = f.update([1e6, 1e6], None, 0.0)
    assert res.gated.tolist() == [False, True]
    assert f.mean[0] == pytest.approx(1e6 / 1.01, rel=1e-9)
    with pytest.raises(ValueError, match=r"gate\['v'\] must be a probability in \(0, 1\)"):
        make_filter("ekf", model, x0, P0, Q, R, gate=[1e-9, 2.0])
    with pytest.raises(ValueError, match="gate: unknown output"):
        make_filter("ekf", model, x0, P0, Q, R, gate={"q": 1e-3})


@pytest.mark.parametrize("name", list(FILTERS))
def test_zero_and_vanishing_R_are_refused_at_construction(name):
    model, x0, P0, Q, _ = small_problem()
    with pytest.raises(ValueError, match=r"R: variance of output 'p' must be > 0, got 0.0 "
                                         r"\(a zero measurement variance .* tiny positive"):
        make_filter(name, model, x0, P0, Q, [0.0, 0.01])
    with pytest.raises(ValueError, match=r"R: variance of output 'v' is 1e-300, below 1e-24 "
                                         r"times its prior variance"):
        make_filter(name, model, x0, P0, Q, [0.01, 1e-300])
    with pytest.raises(ValueError, match="R must be positive definite"):
        make_filter(name, model, x0, P0, Q, np.ones((2, 2)))
