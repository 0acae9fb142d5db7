"""Model Exchange FMUs as plants: against SciPy on independent equations, closed forms, FD."""

from __future__ import annotations

from functools import lru_cache

import numpy as np
import pytest
import scipy.linalg
from conftest import build_test_fmu
from crane_reference import X0, crane_outputs, crane_rhs
from scipy.integrate import solve_ivp

from fmukf.errors import FMUError, IntegrationError
from fmukf.models import load_fmu_model
from fmukf.models.fmu_me import FmuMEModel
from fmukf.models.jacobian_check import check_jacobian

DT = 0.1
N_SAMPLES = 100  # 10 s


def _u(k: int) -> float:
    """Zero-order-hold input sequence: a force that rises, reverses and relaxes."""
    t = k * DT
    return 20.0 * np.sin(0.7 * t) * np.exp(-0.1 * t)


@lru_cache(maxsize=None)
def _crane_reference(params: tuple = ()) -> np.ndarray:
    """States at the 101 sample instants, solve_ivp (DOP853, rtol 1e-10, atol 1e-12)."""
    p = dict(params)
    x = X0.copy()
    out = [x]
    for k in range(N_SAMPLES):
        u = _u(k)
        sol = solve_ivp(lambda t, y: crane_rhs(t, y, u, p), (k * DT, (k + 1) * DT), x,
                        method="DOP853", rtol=1e-10, atol=1e-12)
        x = sol.y[:, -1]
        out.append(x)
    return np.array(out)


def _simulate(model, x0) -> np.ndarray:
    x = np.asarray(x0, dtype=float)
    out = [x]
    for k in range(N_SAMPLES):
        x = model.propagate(x, [_u(k)], k * DT, (k + 1) * DT)
        out.append(x)
    return np.array(out)


@pytest.mark.parametrize("integrator, options", [
    ("rk4", dict(step=1e-3)),
    ("cvode", dict(rtol=1e-11, atol=1e-13)),
], ids=["rk4", "cvode"])
def test_crane_matches_scipy_on_sympy_equations(crane_fmu, integrator, options):
    model = load_fmu_model(crane_fmu, integrator=integrator, **options)
    assert isinstance(model, FmuMEModel)
    np.testing.assert_array_equal(model.initial_state, X0)
    traj = _simulate(model, model.initial_state)
    ref = _crane_reference()
    err = np.abs(traj - ref).max()
    assert err < 1e-6, err
    y = model.output(traj, [0.0], 10.0)
    np.testing.assert_allclose(y, crane_outputs(traj), rtol=0, atol=1e-14)


def test_parameter_override_before_initialization(crane_fmu2):
    model = load_fmu_model(crane_fmu2, step=1e-3, parameters={"m_load": 10.0, "d_rev": 0.5})
    x = model.propagate(X0, [5.0], 0.0, 1.0)
    sol = solve_ivp(lambda t, y: crane_rhs(t, y, 5.0, {"m_load": 10.0, "d_rev": 0.5}), (0, 1),
                    X0, method="DOP853", rtol=1e-10, atol=1e-12)
    assert np.abs(x - sol.y[:, -1]).max() < 1e-8
    default = load_fmu_model(crane_fmu2, step=1e-3).propagate(X0, [5.0], 0.0, 1.0)
    assert np.abs(default - x).max() > 1e-2  # the override changed the dynamics


def test_batch_equals_member_by_member_exactly(crane_fmu):
    model = load_fmu_model(crane_fmu, step=1e-3)
    rng = np.random.default_rng(1)
    X = X0 + 0.1 * rng.standard_normal((13, 6))
    calls = model.n_fmu_calls
    batch = model.propagate(X, [3.0], 0.2, 0.5)
    assert model.n_fmu_calls > calls
    single = np.array([model.propagate(x, [3.0], 0.2, 0.5) for x in X])
    assert np.array_equal(batch, single)
    assert np.array_equal(model.output(X, [3.0], 0.5), np.array([model.output(x, [3.0], 0.5)
                                                                  for x in X]))


@pytest.mark.parametrize("integrator", ["rk4", "cvode"])
def test_sensitivity_jacobian_agrees_with_central_differences(crane_fmu, integrator):
    options = dict(step=1e-3) if integrator == "rk4" else dict(rtol=1e-11, atol=1e-13)
    model = load_fmu_model(crane_fmu, integrator=integrator, **options)
    x = X0 + np.array([0.1, 0.2, 0.05, -0.3, 0.02, 0.1])
    x1, F = model.propagate_jacobian(x, [2.0], 0.0, 0.2)
    np.testing.assert_allclose(x1, model.propagate(x, [2.0], 0.0, 0.2), rtol=0, atol=1e-8)
    report = check_jacobian(model, x, [2.0], 0.0, 0.2)
    assert report.propagate.max_relative_error < 1e-6, str(report)
    assert report.output.max_relative_error < 1e-9, str(report)
    # the sensitivity path is used, not finite differences: F is not the FD matrix itself
    assert not np.array_equal(F, report.propagate.J_fd)
    # and the variational equation agrees with the sympy Jacobian at t0 for a tiny step
    from crane_reference import crane_jacobian
    A, _ = crane_jacobian(x, 2.0)
    _, F_small = model.propagate_jacobian(x, [2.0], 0.0, 1e-3)
    np.testing.assert_allclose((F_small - np.eye(6)) / 1e-3, A, rtol=0, atol=5e-3 * np.abs(A).max())


def test_fd_jacobians_without_directional_derivatives():
    model = load_fmu_model(build_test_fmu("no_directional", 2), step=1e-3)
    assert not model.description.capabilities.provides_directional_derivatives
    x = np.array([1.0, -0.5])
    assert model.jacobian_method == "forward"
    x1, F = model.propagate_jacobian(x, [0.3], 0.0, 0.5)
    # x' = A x + B u with omega = 2, zeta = 0.1: closed form expm(A t); the RK map is linear,
    # so only rounding: 16 eps |x1| / h with h = sqrt(eps) for forward differences (2.4e-7
    # at |x1| ~ 1), eps / h ~ eps^(2/3) for central ones
    A = np.array([[0.0, 1.0], [-4.0, -0.4]])
    np.testing.assert_allclose(F, scipy.linalg.expm(A * 0.5), rtol=0, atol=2.4e-7)
    _, F = model.propagate_jacobian(x, [0.3], 0.0, 0.5, method="central")
    np.testing.assert_allclose(F, scipy.linalg.expm(A * 0.5), rtol=0, atol=1e-8)
    _, H = model.output_jacobian(x, [0.3], 0.0)
    np.testing.assert_allclose(H, [[1.0, 0.0]], atol=1e-9)


@pytest.mark.parametrize("fmi_version", [2, 3])
def test_implicit_integrators_stable_on_stiff_where_rk4_blows_up(fmi_version):
    path = build_test_fmu("stiff_linear", fmi_version)
    l1, l2, l3 = -1.0, -1e3, -1e5
    A = np.array([[l1, 0, 0], [l1 - l2, l2, 0], [l1 - l2, l2 - l3, l3]])
    x0 = np.array([1.0, 0.5, -0.5])
    t1 = 1.0
    exact = scipy.linalg.expm(A * t1) @ x0
    tolerances = {"implicit-euler": 1e-3, "sdirk2": 1e-7, "radau5": 1e-12}
    for name, tol in tolerances.items():
        model = load_fmu_model(path, integrator=name, step=1e-3, rtol=1e-12, atol=1e-14)
        x = model.propagate(x0, [0.0], 0.0, t1)
        assert np.abs(x - exact).max() < tol, (name, x, exact)
    cv = load_fmu_model(path, integrator="cvode", rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(cv.propagate(x0, [0.0], 0.0, t1), exact, rtol=0, atol=1e-8)
    rk4 = load_fmu_model(path, integrator="rk4", step=1e-3)
    with pytest.raises(IntegrationError, match=r"non-finite.*at t = "), np.errstate(all="ignore"):
        rk4.propagate(x0, [0.0], 0.0, t1)


@pytest.mark.parametrize("fmi_version", [2, 3])
@pytest.mark.parametrize("integrator", ["rk4", "cvode"])
def test_bouncing_ball_event_time_and_post_event_state(fmi_version, integrator):
    path = build_test_fmu("bouncing_ball", fmi_version)
    options = dict(step=1e-2) if integrator == "rk4" else dict(rtol=1e-10, atol=1e-12)
    model = load_fmu_model(path, integrator=integrator, **options)
    g, e, h0 = 9.81, 0.8, 1.0
    t_impact = np.sqrt(2 * h0 / g)
    v_impact = -g * t_impact
    # stop just after the bounce: the state is the rebound, v = -e v_impact, h ~ 0
    t1 = t_impact + 1e-9
    x = model.propagate([h0, 0.0], None, 0.0, t1)
    # one impact (a root found just short of h = 0 may be stepped past, giving a second,
    # empty event iteration a few ulps later)
    assert 1 <= len(model.last_event_times) <= 2
    assert np.abs(np.array(model.last_event_times) - t_impact).max() < 1e-8
    v_rebound, delta = -e * v_impact, t1 - t_impact
    np.testing.assert_allclose(x, [v_rebound * delta - g * delta**2 / 2, v_rebound - g * delta],
                               rtol=0, atol=1e-9)
    assert abs(x[0]) < 1e-8
    # and the flight after it follows the closed form
    t2 = 0.8
    x2 = model.propagate([h0, 0.0], None, 0.0, t2)
    tau = t2 - t_impact
    np.testing.assert_allclose(x2, [-e * v_impact * tau - g * tau**2 / 2, -e * v_impact - g * tau],
                               rtol=0, atol=1e-7)
    assert model.n_state_restores >= 2


@pytest.mark.parametrize("fmi_version", [2, 3])
def test_time_event_matches_closed_form(fmi_version):
    model = load_fmu_model(build_test_fmu("time_event", fmi_version), step=1e-3)
    a, b, T = 2.0, 3.0, 0.35
    x_T = np.exp(-a * T)

    def exact(t):
        return np.exp(-a * t) if t < T else b / a + (x_T - b / a) * np.exp(-a * (t - T))

    for t1 in (0.3, 0.35, 0.6, 1.0):
        assert abs(model.propagate([1.0], None, 0.0, t1)[0] - exact(t1)) < 1e-10
    assert model.last_event_times == (T,)
    # starting after the step: the event iteration at t0 sets s = 1 from the snapshot
    x = model.propagate([1.0], None, 0.5, 1.0)[0]
    assert abs(x - (b / a + (1 - b / a) * np.exp(-a * 0.5))) < 1e-10


@pytest.mark.parametrize("fmi_version", [2, 3])
def test_thermostat_discrete_state_restored_per_member(fmi_version):
    path = build_test_fmu("thermostat", fmi_version)
    model = load_fmu_model(path, step=1e-2)
    # states in the band, below T_low (switch on) and above T_high (switch off)
    X = np.array([[2.0], [4.0], [5.9], [7.0], [3.1]])
    restores = model.n_state_restores
    batch = model.propagate(X, None, 0.0, 4.0)
    assert model.n_state_restores - restores == len(X)
    single = np.array([model.propagate(x, None, 0.0, 4.0) for x in X])
    assert np.array_equal(batch, single)
    # a fresh instance gives each member the same result: nothing leaked between members
    fresh = np.array([load_fmu_model(path, step=1e-2).propagate(x, None, 0.0, 4.0) for x in X])
    assert np.array_equal(batch, fresh)
    # closed form of the last member propagated, from 7.0: the heater switches off at t0
    # (T > T_high), T cools to T_low = 3, heats towards P/k = 10 up to T_high = 6, cools again
    P, k, T_low, T_high = 5.0, 0.5, 3.0, 6.0
    T_inf = P / k
    t_on = np.log(7.0 / T_low) / k
    t_off = t_on + np.log((T_inf - T_low) / (T_inf - T_high)) / k
    model.propagate([7.0], None, 0.0, 4.0)
    np.testing.assert_allclose(model.last_event_times, [t_on, t_off], rtol=0, atol=1e-9)
    assert abs(batch[3, 0] - T_high * np.exp(-k * (4.0 - t_off))) < 1e-8


def test_unknown_names_list_the_valid_ones(crane_fmu2):
    with pytest.raises(FMUError, match=r"no real input named 'force'.*valid inputs: u"):
        load_fmu_model(crane_fmu2, inputs=["force"])
    with pytest.raises(FMUError, match=r"no real output named 'x'.*valid outputs: s, phi"):
        load_fmu_model(crane_fmu2, outputs=["x"])
    with pytest.raises(FMUError, match=r"no parameter named 'mass'.*valid parameters: m_trolley"):
        load_fmu_model(crane_fmu2, parameters={"mass": 1.0})
    model = load_fmu_model(crane_fmu2, outputs=["phi"], step=1e-3)
    assert model.output_names == ("phi",)
    np.testing.assert_allclose(model.output(X0, [0.0], 0.0), [X0[2] + np.pi / 2])


def test_fmu_without_continuous_states_is_rejected():
    with pytest.raises(FMUError, match="no continuous states"):
        load_fmu_model(build_test_fmu("no_states", 2), mode="me")


def test_integration_failure_names_time_and_state():
    model = load_fmu_model(build_test_fmu("stiff_linear", 3), integrator="euler", step=1e-3)
    with pytest.raises(IntegrationError, match="euler: the state became non-finite") as err, \
            np.errstate(all="ignore"):
        model.propagate([1.0, 0.5, -0.5], [0.0], 0.0, 1.0)
    # Euler multiplies the fastest mode (lambda = -1e5) by 1 + h lambda = -99 per step: it
    # leaves the double range (1.8e308) after log(1.8e308) / log(99) = 154 steps, t ~ 0.154
    assert err.value.time is not None and 0.14 < err.value.time < 0.16
    assert err.value.state is not None and "state = [" in str(err.value)


def test_integrator_that_steps_over_an_event_is_an_error():
    from fmukf.integrators import ClassicRK4

    class EventBlindRK4(ClassicRK4):
        def integrate(self, rhs, t0, t1, X, *, events=None, jac=None):
            return super().integrate(rhs, t0, t1, X, jac=jac)

    model = FmuMEModel(build_test_fmu("bouncing_ball", 2), integrator=EventBlindRK4(step=1e-2))
    with pytest.raises(FMUError, match=r"event indicator\(s\) \[0\] changed sign.*did not locate"):
        model.propagate([1.0, 0.0], None, 0.0, 0.8)


def test_advance_carries_the_discrete_state_of_the_trajectory():
    """Hysteresis: from 3.04 (in the band) the heater is off after the trajectory switched it off
    at T_high, but on in the snapshot taken at initialization."""
    P, k, T_high = 5.0, 0.5, 6.0
    T_inf = P / k
    model = load_fmu_model(build_test_fmu("thermostat", 3), step=1e-2)
    x2 = model.advance([4.5], None, 0.0, 2.0)
    t_off = np.log((T_inf - 4.5) / (T_inf - T_high)) / k
    assert abs(x2[0] - T_high * np.exp(-k * (2.0 - t_off))) < 1e-8
    continued = model.propagate(x2, None, 2.0, 2.5)
    whole = load_fmu_model(build_test_fmu("thermostat", 3), step=1e-2).propagate([4.5], None,
                                                                                 0.0, 2.5)
    assert abs(continued[0] - whole[0]) < 1e-8
    # without advance the initial snapshot (heater on) would heat from 3.04 instead
    cooled = model.propagate(x2, None, 2.0, 2.02)  # the kept snapshot: heater off ...
    heated = load_fmu_model(build_test_fmu("thermostat", 3), step=1e-2).propagate(x2, None,
                                                                                  2.0, 2.02)
    assert cooled[0] < x2[0] < heated[0]  # ... whereas the initial snapshot has it on
    assert abs(cooled[0] - x2[0] * np.exp(-k * 0.02)) < 1e-10


@pytest.mark.parametrize("fmi_version", [2, 3])
def test_termination_requested_by_the_model_names_time_and_state(fmi_version):
    """x' = 2 from 0 reaches x_end = 0.5 at t = 0.25, where the model asks to terminate."""
    model = load_fmu_model(build_test_fmu("terminates", fmi_version), step=1e-2)
    np.testing.assert_allclose(model.propagate([0.0], None, 0.0, 0.2), [0.4], rtol=0, atol=1e-14)
    with pytest.raises(FMUError, match=r"requested to terminate the simulation at t = ") as err:
        model.propagate([0.0], None, 0.0, 0.3)
    t_stop = float(str(err.value).split("at t = ")[1].split()[0])
    assert abs(t_stop - 0.25) < 1e-10
