"""One interface for all filters: argument validation, registry, runner, missing data, bounds."""

import warnings

import numpy as np
import pytest

from fmukf.errors import DataError
from fmukf.filters import FILTERS, EKF, UKF, FilterRun, make_filter, run_filter
from fmukf.models.linear import LinearModel
from test_filters_models import DT, Pendulum, simulate

Q = np.diag([1e-5, 4e-4, 1e-6])
R = np.array([[4e-3, 1e-3], [1e-3, 9e-3]])
P0 = np.diag([0.04, 0.09, 0.01])
X0 = np.array([0.6, -0.3, 0.05])


class PendulumFirstOutput(Pendulum):
    """The same plant measuring only ``y_sin``."""

    output_names = ("y_sin",)

    def _output_batch(self, X, u, t):
        return super()._output_batch(X, u, t)[:, :1]

    def output_jacobian(self, x, u, t, method="central"):
        y, H = super().output_jacobian(x, u, t)
        return y[:1], H[:1]


def opts(name):
    """alpha = 0.5 for the unscented filters, a spread other than the default alpha = 1."""
    return {"alpha": 0.5} if name.startswith("ukf") else {}


def data(K=40):
    u = 0.5 * np.cos(0.3 * np.arange(K))[:, None]
    ys = simulate(Pendulum(), X0, P0, Q, R, u, K, seed=5)
    return DT * np.arange(K), u, ys


# ---- missing data ------------------------------------------------------------------------------
@pytest.mark.parametrize("name", list(FILTERS))
def test_nan_output_updates_only_the_others(name):
    times, u, ys = data()
    ys = ys.copy()
    ys[:, 1] = np.nan
    full = run_filter(make_filter(name, Pendulum(), X0, P0, Q, R, **opts(name)), times, u, ys)
    reduced = run_filter(make_filter(name, PendulumFirstOutput(), X0, P0, Q, R[:1, :1],
                                     **opts(name)), times, u, ys[:, :1])
    np.testing.assert_allclose(full.means, reduced.means, rtol=0, atol=1e-12)
    np.testing.assert_allclose(full.covs, reduced.covs, rtol=0, atol=1e-12)
    np.testing.assert_allclose(full.nis, reduced.nis, rtol=1e-10)
    np.testing.assert_allclose(full.log_likelihoods, reduced.log_likelihoods, rtol=1e-10)
    np.testing.assert_array_equal(full.nis_dof, 1)
    assert np.all(np.isnan(full.innovations[:, 1]))
    assert np.all(np.isnan(full.innovation_covs[:, 1, :]))
    assert np.all(np.isnan(full.innovation_covs[:, :, 1]))
    np.testing.assert_allclose(full.innovations[:, 0], reduced.innovations[:, 0], atol=1e-12)


@pytest.mark.parametrize("name", list(FILTERS))
def test_all_nan_row_is_a_pure_prediction(name):
    times, u, ys = data(3)
    a = make_filter(name, Pendulum(), X0, P0, Q, R)
    b = make_filter(name, Pendulum(), X0, P0, Q, R)
    res = a.step(0.0, DT, u[0], [np.nan, np.nan])
    b.predict(u[0], 0.0, DT)
    np.testing.assert_array_equal(a.mean, b.mean)
    np.testing.assert_array_equal(a.cov, b.cov)
    assert np.isnan(res.nis) and res.nis_dof == 0 and res.log_likelihood == 0.0
    assert np.all(np.isnan(res.innovation)) and not res.measured.any()


# ---- validation ----------------------------------------------------------------------------------
@pytest.mark.parametrize("kwargs, match", [
    ({"P0": [0.1, -1.0, 0.1]}, "P0: variance of state 'omega' must be > 0, got -1.0"),
    ({"P0": [0.1, 0.0, 0.1]}, "P0: variance of state 'omega' must be > 0"),
    ({"Q": [1.0, 1.0]}, r"Q must have 3 variances, one per state \(theta, omega, b\), got 2"),
    ({"Q": [1.0, np.inf, 1.0]}, "Q: variance of state 'omega' must be finite"),
    ({"R": [1.0, 1.0, 1.0]}, r"R must have 2 variances, one per output \(y_sin, y_mix\)"),
    ({"R": [[1.0, 0.5], [0.4, 1.0]]}, "R must be symmetric: \\['y_sin', 'y_mix'\\]"),
    ({"R": [[1.0, 2.0], [2.0, 1.0]]}, "R must be positive definite"),
    ({"P0": np.ones((3, 3))}, "P0 must be positive definite"),
    ({"R": {"y_sin": 1.0}}, r"R: mapping must give one variance per output .* missing \['y_mix'\]"),
    ({"x0": [0.0, np.nan, 0.0]}, "x0: initial value of state 'omega' must be finite"),
    ({"x0": [0.0, 0.0]}, "x0 must have 3 elements"),
    ({"repair": "fix"}, "repair must be 'raise' or 'clip'"),
    ({"bounds": ([0, 0, 0], [1, -1, 1])}, "bounds of state 'omega' must satisfy lower <= upper"),
    ({"bounds": ([-1, -1, -1], [0.1, 1, 1])}, "x0: state 'theta' = 0.6 lies outside its bounds"),
])
def test_bad_arguments_are_named(kwargs, match):
    args = {"x0": X0, "P0": P0, "Q": Q, "R": R} | kwargs
    with pytest.raises(ValueError, match=match):
        EKF(Pendulum(), args.pop("x0"), args.pop("P0"), args.pop("Q"), args.pop("R"), **args)


def test_covariances_by_name_and_diagonal_forms_agree():
    a = EKF(Pendulum(), X0, {"theta": 0.04, "omega": 0.09, "b": 0.01}, np.diag(Q), R)
    b = EKF(Pendulum(), X0, P0, Q, R)
    np.testing.assert_array_equal(a.cov, b.cov)
    np.testing.assert_array_equal(a.Q, b.Q)


def test_bad_step_arguments_are_named():
    f = UKF(Pendulum(), X0, P0, Q, R)
    with pytest.raises(ValueError, match=r"input u is required: 1 values \(torque\)"):
        f.predict(None, 0.0, DT)
    with pytest.raises(ValueError, match="t1 must be later than t0"):
        f.predict([0.0], 1.0, 1.0)
    with pytest.raises(ValueError, match=r"measurement y must have 2 elements \(y_sin, y_mix\)"):
        f.update([0.0], [0.0], 0.0)
    with pytest.raises(ValueError, match="output 'y_mix' is infinite; use NaN"):
        f.update([0.0, np.inf], [0.0], 0.0)
    with pytest.raises(ValueError, match="input 'torque' must be finite"):
        f.update([0.0, 0.0], [np.nan], 0.0)


# ---- registry ---------------------------------------------------------------------------------
def test_registry_names_and_errors():
    assert set(FILTERS) == {"ekf", "ekf-sr", "ukf", "ukf-sr"}
    for name, cls in FILTERS.items():
        assert isinstance(make_filter(name, Pendulum(), X0, P0, Q, R), cls)
        assert cls.name == name
    with pytest.raises(ValueError,
                       match="unknown filter 'kf'; valid names are ekf, ekf-sr, ukf, ukf-sr"):
        make_filter("kf", Pendulum(), X0, P0, Q, R)
    with pytest.raises(TypeError, match=r"unknown filter option\(s\) \['alpah'\]"):
        make_filter("ukf", Pendulum(), X0, P0, Q, R, alpha=0.5, alpah=0.5)
    with pytest.warns(UserWarning, match=r"filter 'ekf' ignores option\(s\) \['alpha'\]"):
        f = make_filter("ekf", Pendulum(), X0, P0, Q, R, alpha=0.5)
    assert isinstance(f, EKF)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        g = make_filter(UKF, Pendulum(), X0, P0, Q, R, alpha=0.5, repair="clip")
    assert g.points.alpha == 0.5 and g.repair == "clip"


# ---- runner -------------------------------------------------------------------------------
def test_run_filter_first_sample_is_update_only_and_table_columns():
    times, u, ys = data(5)
    run = run_filter(EKF(Pendulum(), X0, P0, Q, R), times, u, ys)
    f = EKF(Pendulum(), X0, P0, Q, R)
    f.update(ys[0], u[0], times[0])
    np.testing.assert_array_equal(run.means[0], f.mean)
    assert isinstance(run, FilterRun)
    table = run.to_table()
    assert list(table) == ["time", "theta", "omega", "b", "theta:sd", "omega:sd", "b:sd",
                           "y_sin", "y_mix", "y_sin:innovation", "y_mix:innovation",
                           "y_sin:gated", "y_mix:gated", "nis"]
    assert all(v.shape == (5,) for v in table.values())
    np.testing.assert_array_equal(table["omega:sd"], np.sqrt(run.covs[:, 1, 1]))
    with pytest.raises(ValueError, match="read-only"):
        run.means[0, 0] = 1.0


@pytest.mark.parametrize("times, inputs, meas, match", [
    ([0.0, 0.1, 0.1], np.zeros((3, 1)), np.zeros((3, 2)), r"strictly increasing: times\[1\] = 0.1"),
    ([0.0, 0.1, 0.2], np.zeros((2, 1)), np.zeros((3, 2)), r"inputs must have shape \(3, 1\)"),
    ([0.0, 0.1, 0.2], None, np.zeros((3, 2)), r"inputs are required: 1 column\(s\) \(torque\)"),
    ([0.0, 0.1, 0.2], np.zeros((3, 1)), np.zeros((3, 3)), r"measurements must have shape \(3, 2\)"),
    ([0.0, 0.1, 0.2], np.full((3, 1), np.nan), np.zeros((3, 2)), "column 'torque' row 0 is nan"),
    ([], np.zeros((0, 1)), np.zeros((0, 2)), "times is empty"),
])
def test_run_filter_rejects_bad_data(times, inputs, meas, match):
    with pytest.raises(DataError, match=match):
        run_filter(EKF(Pendulum(), X0, P0, Q, R), times, inputs, meas)


# ---- bounds -------------------------------------------------------------------------------------
@pytest.mark.parametrize("name", ["ekf", "ukf", "ukf-sr"])
def test_bounds_clip_the_mean_and_the_sigma_points(name):
    """x1 = x, y = x: a measurement far below the bound pulls the mean under it; it is clipped."""
    seen = []

    class Recording(LinearModel):
        def _propagate_batch(self, X, u, t0, t1):
            seen.append(X.copy())
            return super()._propagate_batch(X, u, t0, t1)

    model = Recording(np.eye(1), np.eye(1))
    f = make_filter(name, model, [0.5], [1.0], [0.1], [0.01], bounds=([0.0], [np.inf]))
    f.update([-3.0], None, 0.0)
    assert f.mean[0] == 0.0
    f.predict(None, 0.0, 1.0)
    assert min(X.min() for X in seen) >= 0.0
    free = make_filter(name, LinearModel(np.eye(1), np.eye(1)), [0.5], [1.0], [0.1], [0.01])
    free.update([-3.0], None, 0.0)
    # scalar Kalman update: x = x0 + P0 / (P0 + R) (y - x0) = 0.5 - 3.5 / 1.01, P = P0 R / (P0 + R)
    assert free.mean[0] == pytest.approx(0.5 - 3.5 / 1.01, rel=1e-9)
    assert free.cov[0, 0] == pytest.approx(0.01 / 1.01, rel=1e-8)


def test_output_estimate_is_the_output_at_the_mean():
    f = UKF(Pendulum(), X0, P0, Q, R)
    f.step(0.0, DT, [0.2], [0.5, 0.6])
    np.testing.assert_allclose(f.output_estimate, Pendulum().output(f.mean, [0.2], DT), atol=0)


# ---- numerical trouble is reported ----------------------------------------------------------
def test_non_finite_covariance_and_state_are_reported_with_step_and_time():
    from fmukf.errors import CovarianceError, IntegrationError

    class NanJacobian(Pendulum):
        def propagate_jacobian(self, x, u, t0, t1, method="central"):
            x1, F = super().propagate_jacobian(x, u, t0, t1)
            return x1, F * np.nan

    class NanState(Pendulum):
        def _propagate_batch(self, X, u, t0, t1):
            return X * np.nan

    f = EKF(NanJacobian(), X0, P0, Q, R)
    with pytest.raises(CovarianceError, match=r"ekf predict from t = 0.0 to t = 0.05: predicted "
                                              r"covariance has non-finite entries"):
        f.predict([0.0], 0.0, DT)
    g = UKF(NanState(), X0, P0, Q, R)
    with pytest.raises(IntegrationError, match=r"ukf predict: model.propagate returned a "
                                               r"non-finite state for sigma point 0 \(at t = 0.05"):
        g.predict([0.0], 0.0, DT)


def test_square_root_ekf_rejects_the_joseph_switch():
    from fmukf.filters import SquareRootEKF

    with pytest.raises(TypeError, match="joseph"):
        SquareRootEKF(Pendulum(), X0, P0, Q, R, joseph=False)
    with pytest.warns(UserWarning, match=r"filter 'ekf-sr' ignores option\(s\) \['joseph'\]"):
        make_filter("ekf-sr", Pendulum(), X0, P0, Q, R, joseph=False)


def test_table_keeps_an_output_named_like_a_state():
    model = LinearModel(np.eye(2), np.eye(2)[:1], state_names=["a", "b"], output_names=["a"])
    run = run_filter(EKF(model, [0.0, 0.0], [1.0, 1.0], [0.1, 0.1], [0.1]), [0.0, 1.0], None,
                     [[1.0], [2.0]])
    table = run.to_table()
    assert list(table) == ["time", "a", "b", "a:sd", "b:sd", "a:output", "a:output:innovation",
                           "a:output:gated", "nis"]
    np.testing.assert_array_equal(table["a"], run.means[:, 0])
    np.testing.assert_array_equal(table["a:output"], run.outputs[:, 0])
