"""Joint state and parameter estimation (fmukf.models.parameters) on real test FMUs.

The plant x' = -a x + b u, y = x + c (tests/fmus/gain_tunable, gain_fixed). With
b and c estimated (identity transforms) the augmented system z = (x, b, c) is
linear for a known input:

    z1 = [[phi, gamma u, 0], [0, 1, 0], [0, 0, 1]] z,   y = [1, 0, 1] z,
    phi = exp(-a T), gamma = (1 - phi) / a,

so every filter must equal the closed-form Kalman filter written below. With a
log-transformed a the map is nonlinear; the EKF is then derived here by hand
(chain rule through theta = exp(zeta)).
"""

import warnings

import numpy as np
import pytest

from conftest import build_test_fmu
from fmukf.errors import FMICallError, FMUError
from fmukf.filters import make_filter, run_filter
from fmukf.models import load_fmu_model
from fmukf.fmu.probe import FmuCapabilityWarning
from fmukf.models.parameters import ParameterAugmentedModel, ParameterTransform

T, K = 0.1, 40
A, B, C = 1.0, 2.0, 0.5
Q_X, R = 1e-4, 0.02 ** 2


@pytest.fixture(scope="module")
def gain_fmus():
    return build_test_fmu("gain_tunable", 2), build_test_fmu("gain_fixed", 2)


@pytest.fixture(scope="module")
def data():
    rng = np.random.default_rng(3)
    times = T * np.arange(K)
    u = np.sin(0.9 * times) + 0.5
    phi = np.exp(-A * T)
    x = np.empty(K)
    x[0] = 0.2
    for k in range(1, K):
        x[k] = phi * x[k - 1] + (1 - phi) / A * B * u[k - 1] + rng.normal(0, np.sqrt(Q_X))
    y = x + C + rng.normal(0, np.sqrt(R), K)
    return times, u, y


def kalman_reference(times, u, y, z0, P0, Q):
    """Closed-form Kalman filter of the augmented linear system (module docstring)."""
    phi = np.exp(-A * T)
    gamma = (1 - phi) / A
    H = np.array([[1.0, 0.0, 1.0]])
    z, P = z0.copy(), P0.copy()
    means, covs = [], []
    for k in range(len(times)):
        if k:
            F = np.array([[phi, gamma * u[k - 1], 0.0], [0, 1, 0], [0, 0, 1]])
            z, P = F @ z, F @ P @ F.T + Q
        S = H @ P @ H.T + R
        G = P @ H.T / S
        z = z + (G * (y[k] - H @ z)).ravel()
        P = P - G @ S @ G.T
        means.append(z)
        covs.append(P)
    return np.array(means), np.array(covs)


def augmented(path, names, transforms, **load):
    base = load_fmu_model(path, integrator="rk4", step=0.01, **load)
    return ParameterAugmentedModel(base, names, transforms)


@pytest.mark.parametrize("name", ["ekf", "ekf-sr", "ukf", "ukf-sr"])
def test_linear_augmented_problem_equals_kalman_filter(gain_fmus, data, name):
    times, u, y = data
    z0, P0 = np.array([0.0, 1.5, 0.3]), np.diag([0.1, 0.5, 0.2])
    Q = np.diag([Q_X, 1e-6, 0.0])
    ref_m, ref_P = kalman_reference(times, u, y, z0, P0, Q)
    with augmented(gain_fmus[0], ["b", "c"], [ParameterTransform()] * 2) as model:
        run = run_filter(make_filter(name, model, z0, P0, Q, np.array([[R]])), times,
                         u[:, None], y[:, None])
    np.testing.assert_allclose(run.means, ref_m, rtol=0, atol=1e-8)
    np.testing.assert_allclose(run.covs, ref_P, rtol=0, atol=1e-9)
    assert abs(run.means[-1, 1] - B) < 3 * run.stds[-1, 1]


def ekf_reference_log_a(times, u, y, z0, P0, Q):
    """EKF of z = (x, zeta_a, b) with a = exp(zeta_a), y = x + C, derived by hand."""
    H = np.array([1.0, 0.0, 0.0])
    z, P = z0.copy(), P0.copy()
    means = []
    for k in range(len(times)):
        if k:
            x, za, b = z
            a = np.exp(za)
            phi = np.exp(-a * T)
            gamma = (1 - phi) / a
            dphi_da = -T * phi
            dgamma_da = (T * phi * a - (1 - phi)) / a ** 2
            F = np.array([[phi, (dphi_da * x + dgamma_da * b * u[k - 1]) * a, gamma * u[k - 1]],
                          [0, 1, 0], [0, 0, 1]])
            z = np.array([phi * x + gamma * b * u[k - 1], za, b])
            P = F @ P @ F.T + Q
        S = H @ P @ H + R
        G = P @ H / S
        z = z + G * (y[k] - z[0] - C)
        P = P - np.outer(G, G) * S
        means.append(z)
    return np.array(means)


@pytest.mark.parametrize("name", ["ekf", "ekf-sr"])
def test_ekf_with_log_transformed_parameter_equals_hand_derivation(gain_fmus, data, name):
    times, u, y = data
    z0 = np.array([0.0, np.log(0.7), 1.8])
    P0, Q = np.diag([0.1, 0.3, 0.3]), np.diag([Q_X, 0.0, 0.0])
    ref = ekf_reference_log_a(times, u, y, z0, P0, Q)
    with augmented(gain_fmus[0], ["a", "b"], [ParameterTransform(min=0.0),
                                              ParameterTransform()]) as model:
        run = run_filter(make_filter(name, model, z0, P0, Q, np.array([[R]])), times,
                         u[:, None], y[:, None])
    # finite-difference parameter columns: agreement to ~1e-8 of the scales
    np.testing.assert_allclose(run.means, ref, rtol=0, atol=1e-7)


def test_transforms_round_trip_derivative_and_bounds():
    rng = np.random.default_rng(0)
    for tr, inside in ((ParameterTransform(), rng.normal(0, 10, 50)),
                       (ParameterTransform(min=1.0), 1.0 + rng.exponential(5, 50)),
                       (ParameterTransform(max=-2.0), -2.0 - rng.exponential(5, 50)),
                       (ParameterTransform(min=0.1, max=0.3), rng.uniform(0.1001, 0.2999, 50))):
        z = tr.to_unconstrained(inside)
        np.testing.assert_allclose(tr.to_physical(z), inside, rtol=1e-12, atol=1e-14)
        h = 1e-6
        fd = (tr.to_physical(z + h) - tr.to_physical(z - h)) / (2 * h)
        np.testing.assert_allclose(tr.derivative(z), fd, rtol=1e-6, atol=1e-12)
        far = np.array([-1e3, -50.0, 0.0, 50.0, 700.0])
        theta = tr.to_physical(far)
        lo = -np.inf if tr.min is None else tr.min
        hi = np.inf if tr.max is None else tr.max
        assert np.all((theta >= lo) & (theta <= hi)), (tr, theta)
    assert ParameterTransform(min=0.1, max=0.3).to_physical(40.0) <= 0.3   # rounding clipped
    with pytest.raises(ValueError, match="strictly inside"):
        ParameterTransform(min=1.0).to_unconstrained(1.0)
    with pytest.raises(ValueError, match="must exceed"):
        ParameterTransform(min=1.0, max=1.0)


def test_delta_method_physical_units(gain_fmus):
    with augmented(gain_fmus[0], ["a"], [ParameterTransform(min=0.5)]) as model:
        mean = np.array([0.3, np.log(1.5)])
        cov = np.array([[0.04, 0.01], [0.01, 0.09]])
        m, P = model.to_physical(mean, cov)
    # theta = 0.5 + exp(zeta) = 2.0, g' = exp(zeta) = 1.5
    np.testing.assert_allclose(m, [0.3, 2.0])
    np.testing.assert_allclose(P, [[0.04, 0.015], [0.015, 0.09 * 2.25]])


def test_fixed_parameter_is_estimated_by_reinitializing(gain_fmus, data):
    """gain_fixed refuses b after initialization (FMI's rule for a fixed parameter); the
    re-initializing route gives the numbers of the tunable FMU, and says so at load."""
    times, u, y = data
    plain = load_fmu_model(gain_fmus[1], integrator="rk4", step=0.01)
    with pytest.raises(FMICallError, match="fixed parameter"):
        plain._inst.set_reals([plain.description.variables["b"].value_reference], [1.0])
    plain.close()
    z0, P0, Q = np.array([0.0, 1.5, 0.3]), np.diag([0.1, 0.5, 0.2]), np.diag([Q_X, 1e-6, 0])
    runs = []
    for path in gain_fmus:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            model = augmented(path, ["b", "c"], [ParameterTransform()] * 2)
        notes = [str(w.message) for w in caught if issubclass(w.category, FmuCapabilityWarning)]
        with model:
            runs.append(run_filter(make_filter("ukf", model, z0, P0, Q, np.array([[R]])),
                                   times, u[:, None], y[:, None]))
            if path == gain_fmus[1]:
                assert len(notes) == 1 and "re-initializes the instance" in notes[0], notes
                assert "fixed b" in model.route and model.route_warned
                assert model.base.n_parameter_writes > K
            else:
                assert notes == [] and "event mode" in model.route and not model.route_warned
    np.testing.assert_allclose(runs[1].means, runs[0].means, rtol=0, atol=1e-12)


def test_tunable_parameter_is_refused_in_continuous_time_mode(gain_fmus):
    """The test FMUs keep FMI's rule, so the event-mode route is what makes it work."""
    with load_fmu_model(gain_fmus[0], integrator="rk4", step=0.01) as plain:
        with pytest.raises(FMICallError, match="event mode"):
            plain._inst.set_reals([plain.description.variables["b"].value_reference], [1.0])


def test_co_simulation_tunable_route_and_fixed_refused(gain_fmus, data):
    times, u, y = data
    z0, P0, Q = np.array([0.0, 1.5, 0.3]), np.diag([0.1, 0.5, 0.2]), np.diag([Q_X, 1e-6, 0])
    ref_m, _ = kalman_reference(times, u, y, z0, P0, Q)
    base = load_fmu_model(gain_fmus[0], mode="cs-set-states", step=T)
    with ParameterAugmentedModel(base, ["b", "c"], [ParameterTransform()] * 2) as model:
        assert "communication point" in model.route
        run = run_filter(make_filter("ukf", model, z0, P0, Q, np.array([[R]])), times,
                         u[:, None], y[:, None])
    # the FMU's own RK4 (cs_step 1 ms) against the exact exponential
    np.testing.assert_allclose(run.means, ref_m, rtol=0, atol=1e-7)
    with load_fmu_model(gain_fmus[1], mode="cs-set-states", step=T) as fixed:
        with pytest.raises(FMUError, match="fixed parameter.*What would work.*Model Exchange"):
            fixed.estimate_parameters(["b"])


def test_unknown_or_non_parameter_is_refused(gain_fmus):
    with load_fmu_model(gain_fmus[0], integrator="rk4", step=0.01) as plain:
        with pytest.raises(FMUError, match="no real parameter named 'x'.*a, b, c"):
            plain.estimate_parameters(["x"])


def test_isolated_model_gives_the_same_numbers(monkeypatch, gain_fmus, data):
    monkeypatch.setenv("FMUKF_ENGINE", "off")   # both on the Python path: bit for bit
    times, u, y = data
    z0, P0, Q = np.array([0.0, 1.5, 0.3]), np.diag([0.1, 0.5, 0.2]), np.diag([Q_X, 1e-6, 0])
    runs = []
    for isolate in (False, True):
        with augmented(gain_fmus[0], ["b", "c"], [ParameterTransform()] * 2,
                       isolate=isolate) as model:
            runs.append(run_filter(make_filter("ekf", model, z0, P0, Q, np.array([[R]])),
                                   times[:10], u[:10, None], y[:10, None]))
    np.testing.assert_array_equal(runs[1].means, runs[0].means)


def test_the_fixed_route_warns_once_per_load_also_through_isolation(gain_fmus, data):
    """The re-initializing route's warning comes once, at load: not again from each
    ``Estimator.run`` on an isolated model (whose worker wraps its model again), and the
    second run gives the first run's numbers."""
    from dataclasses import replace

    from fmukf.estimator import Estimator
    from fmukf.spec import FilterSpec

    times, u, y = data
    spec = FilterSpec.from_fmu(gain_fmus[1], sample_time=T, integrator="rk4", step=0.01,
                               estimate=("b",))
    table = {"time": times[:10], "u": u[:10], "y": y[:10]}
    for isolate in (False, True):
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            est = Estimator(replace(spec, isolate=isolate))
            try:
                runs = [est.run(table), est.run(table)]
                assert est.model.route_warned   # said: a caller need not print it again
            finally:
                est.model.close()
        routes = [w for w in caught if issubclass(w.category, FmuCapabilityWarning)]
        assert len(routes) == 1, (isolate, [str(w.message) for w in routes])
        assert "re-initializes the instance" in str(routes[0].message)
        np.testing.assert_array_equal(runs[1].result.means, runs[0].result.means)


@pytest.mark.parametrize("isolate", [False, True])
def test_run_says_the_parameter_route_once(gain_fmus, tmp_path, isolate):
    """``fmukf run`` with an estimated parameter says how its values reach the FMU once:
    the fixed parameter's costly route as the one warning on stderr (not again on stdout),
    the tunable one's on stdout; with ``[fmu] isolate = true`` too."""
    import shutil

    from test_cli import fmukf

    for fmu, name in zip(gain_fmus, ("tunable", "fixed")):
        shutil.copy(fmu, tmp_path / f"{name}.fmu")
        fmukf("init", f"{name}.fmu", "-o", f"{name}.toml", "--estimate", "b", cwd=tmp_path)
        if isolate:
            spec = tmp_path / f"{name}.toml"
            spec.write_text(spec.read_text().replace("[fmu]\n", "[fmu]\nisolate = true\n", 1))
    fmukf("simulate", "tunable.fmu", "--stop", 2, "--sample-time", T, "--noise", "y=0.02",
          "--input", "u=sine(amplitude=1, frequency=0.5)", "--seed", 1, "-o", "d.csv",
          cwd=tmp_path)
    fixed = fmukf("run", "fixed.toml", "d.csv", "-o", "e.csv", cwd=tmp_path)
    assert (fixed.stdout + fixed.stderr).count("re-initializes the instance") == 1
    assert fixed.stderr.count("fmukf: warning: fixed.fmu: estimated parameter(s) include "
                              "fixed b: each new value re-initializes the instance") == 1
    tunable = fmukf("run", "tunable.toml", "d.csv", "-o", "e.csv", cwd=tmp_path)
    assert tunable.stdout.count("estimated tunable parameter(s) b are written in event "
                                "mode") == 1
    assert "warning" not in tunable.stderr


def test_nees_covers_the_states_and_the_parameters_whose_truth_is_known(gain_fmus, data):
    """With ``x:true`` and ``b:true`` in the data and ``c``'s truth unknown, NEES is that of
    the marginal on (x, b): ``e^T P_xb^-1 e`` from the run's physical means and covariances,
    ``chi2(2)`` in the summary; ``rmse`` for x and b only."""
    from scipy.stats import chi2

    from fmukf.estimator import Estimator
    from fmukf.spec import FilterSpec

    times, u, y = data
    spec = FilterSpec.from_fmu(gain_fmus[0], sample_time=T, integrator="rk4", step=0.01,
                               estimate=("b", "c"))
    x_true = np.linspace(0.2, 0.9, K)
    table = {"time": times, "u": u, "y": y, "x:true": x_true, "b:true": np.full(K, B)}
    est = Estimator(spec)
    try:
        run = est.run(table, smooth=True)
    finally:
        est.model.close()
    assert run.result.state_names == ("x", "b", "c")
    means, covs = run.result.means, run.result.covs
    err = np.column_stack([x_true - means[:, 0], B - means[:, 1]])
    expected = np.array([e @ np.linalg.solve(P[:2, :2], e) for e, P in zip(err, covs)])
    np.testing.assert_allclose(run.nees, expected, rtol=1e-10)
    summary = run.summary(settle_time=0.0)
    lo, hi = chi2.ppf([0.025, 0.975], 2)
    assert summary["nees_in_95"] == pytest.approx(np.mean((expected >= lo) & (expected <= hi)))
    assert summary["rmse:b"] == pytest.approx(np.sqrt(np.mean((means[:, 1] - B) ** 2)))
    assert summary["rmse_smoothed:b"] == pytest.approx(
        np.sqrt(np.mean((run.result.smoothed.means[:, 1] - B) ** 2)))
    assert "rmse:c" not in summary


@pytest.mark.parametrize("fmu", ["gain_tunable", "gain_fixed"])
def test_fmi3_event_mode_and_reinitialization_routes(data, fmu):
    times, u, y = data
    z0, P0 = np.array([0.0, 1.5, 0.3]), np.diag([0.1, 0.5, 0.2])
    Q = np.diag([Q_X, 1e-6, 0.0])
    ref_m, ref_P = kalman_reference(times, u, y, z0, P0, Q)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FmuCapabilityWarning)   # the fixed route's note
        model = augmented(build_test_fmu(fmu, 3), ["b", "c"], [ParameterTransform()] * 2)
    with model:
        assert ("re-initializes" if fmu == "gain_fixed" else "event mode") in model.route
        run = run_filter(make_filter("ekf", model, z0, P0, Q, np.array([[R]])), times,
                         u[:, None], y[:, None])
    np.testing.assert_allclose(run.means, ref_m, rtol=0, atol=1e-8)
    np.testing.assert_allclose(run.covs, ref_P, rtol=0, atol=1e-9)


@pytest.mark.parametrize("fmu,parameter,values", [
    ("thermostat", "k", [0.3, 0.5]),      # discrete state: the snapshot restored per member,
    ("stick_slip", "F_k", [1.0, 1.8]),    # the member's value written after it
    ("gain_fixed", "b", [1.0, 3.0]),      # re-initialized per value
])
def test_each_member_runs_with_its_own_value(fmu, parameter, values):
    """propagate_with / output_with on one mixed batch equal, member by member, a model
    loaded with that value as its override (set before initialization)."""
    path = build_test_fmu(fmu, 2)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FmuCapabilityWarning)
        model = load_fmu_model(path, integrator="rk4", step=0.01)
        model.estimate_parameters([parameter])
    with model:
        x0 = model.initial_state
        X = np.vstack([x0, x0 * 0.9 + 0.1, x0])
        theta = np.array([[values[0]], [values[1]], [values[0]]])   # two share a value
        u = np.zeros(model.nu)
        X1 = model.propagate_with(X, theta, u, 0.0, 0.7)
        Y = model.output_with(X1, theta, u, 0.7)
        for i in range(3):
            with load_fmu_model(path, integrator="rk4", step=0.01,
                                parameters={parameter: float(theta[i, 0])}) as ref:
                np.testing.assert_allclose(X1[i], ref.propagate(X[i], u, 0.0, 0.7),
                                           rtol=1e-13, atol=1e-13)
                np.testing.assert_allclose(Y[i], ref.output(X1[i], u, 0.7), rtol=1e-13,
                                           atol=1e-13)
        lo, hi = model.parameter_range_written
        assert (lo[0], hi[0]) == (min(values), max(values))
        with pytest.raises(ValueError, match=r"theta must have shape \(3, 1\), got \(3, 2\)"):
            model.propagate_with(X, np.hstack([theta, theta]), u, 0.0, 0.7)


def test_a_python_model_runs_each_member_with_its_own_value():
    """LinearModel x1 = a x (u = 0), a estimated: each member with its own a, and a theta of
    the wrong shape named."""
    from fmukf.models import LinearModel

    model = LinearModel(lambda p: [[p["a"]]], np.array([[1.0]]), parameters={"a": 2.0})
    model.estimate_parameters(["a"])
    X = np.array([[1.0], [2.0], [3.0]])
    theta = np.array([[0.5], [3.0], [0.5]])
    X1 = model.propagate_with(X, theta, np.zeros(0), 0.0, 1.0)
    np.testing.assert_array_equal(X1, X * theta)   # x1 = a x, per member
    np.testing.assert_array_equal(model.propagate(X, np.zeros(0), 0.0, 1.0), 2.0 * X)
    with pytest.raises(ValueError, match=r"theta must have shape \(3, 1\), got \(2, 1\)"):
        model.propagate_with(X, theta[:2], np.zeros(0), 0.0, 1.0)

