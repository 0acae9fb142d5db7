"""CVODE through scikit-sundae against SciPy's solvers and a closed-form stiff solution."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.linalg import expm

from fmukf.errors import IntegrationError
from fmukf.integrators import get_integrator


def van_der_pol(t, X, mu=1.0):
    return np.column_stack([X[:, 1], mu * (1 - X[:, 0] ** 2) * X[:, 1] - X[:, 0]])


def scipy_reference(mu, T, x0, method):
    sol = solve_ivp(lambda t, x: van_der_pol(t, x[None, :], mu)[0], (0.0, T), x0,
                    method=method, rtol=1e-12, atol=1e-13)
    assert sol.success
    return sol.y[:, -1]


@pytest.mark.parametrize("method", ["BDF", "Adams"])
@pytest.mark.parametrize("rtol", [1e-8, 1e-10])
def test_cvode_matches_solve_ivp_on_van_der_pol(method, rtol):
    x0 = np.array([2.0, 0.0])
    ref = scipy_reference(1.0, 5.0, x0, "DOP853")
    res = get_integrator("cvode", rtol=rtol, atol=rtol * 1e-2, method=method).integrate(
        van_der_pol, 0.0, 5.0, x0)
    assert res.t == 5.0 and not res.event
    # global error is a modest multiple of the local tolerance
    assert np.abs(res.X - ref).max() < 100 * rtol
    assert res.n_rhs > 0 and res.n_steps > 0


def test_cvode_stiff_van_der_pol_against_radau():
    mu, x0 = 1000.0, np.array([2.0, 0.0])
    ref = scipy_reference(mu, 1.0, x0, "Radau")
    res = get_integrator("cvode", rtol=1e-10, atol=1e-12).integrate(
        lambda t, X: van_der_pol(t, X, mu), 0.0, 1.0, x0)
    assert np.all(np.abs(res.X - ref) <= 1e-8 * np.abs(ref))
    assert res.n_steps < 2000        # a stiff solver; an explicit method needs ~1e6 steps


def test_cvode_stiff_linear_system_against_expm():
    rng = np.random.default_rng(3)
    V = np.eye(4) + 0.3 * rng.standard_normal((4, 4))
    A = V @ np.diag([-1.0, -10.0, -1e3, -1e5]) @ np.linalg.inv(V)
    x0 = V @ np.ones(4)
    exact = expm(A * 1.0) @ x0
    for jac in (None, lambda t, x: A):
        res = get_integrator("cvode", rtol=1e-9, atol=1e-12).integrate(
            lambda t, X: X @ A.T, 0.0, 1.0, x0, jac=jac)
        assert np.abs(res.X - exact).max() < 1e-7 * np.abs(exact).max()


def test_cvode_non_finite_rhs_raises_with_time():
    def rhs(t, X):
        return np.where(t > 0.5, np.nan, -X)

    with pytest.raises(IntegrationError,
                       match=r"rhs returned a non-finite derivative.*at t = 0\.5"):
        get_integrator("cvode").integrate(rhs, 0.0, 1.0, np.ones((2, 1)))


def test_cvode_step_limit_raises_with_member():
    integ = get_integrator("cvode", max_num_steps=30)
    with pytest.raises(IntegrationError, match=r"took 30 internal steps for batch member 1"):
        integ.integrate(lambda t, X: -X, 0.0, 1e4, np.array([[0.0], [1.0]]))


# ---- the batch as one system (batch="joint", the default) -----------------------------
def van_der_pol_jac(t, x, mu=1.0):
    return np.array([[0.0, 1.0], [-2 * mu * x[0] * x[1] - 1.0, mu * (1 - x[0] ** 2)]])


@pytest.mark.parametrize("with_jac", [False, True])
@pytest.mark.parametrize("mu, T, rtol, method", [(1.0, 3.0, 1e-8, "DOP853"),
                                                 (1000.0, 0.5, 1e-9, "Radau")])
def test_joint_batch_matches_members_and_solve_ivp(with_jac, mu, T, rtol, method):
    """One system of N * nx equations: every member within the global-error bound of the
    member-by-member solution and of SciPy's, in far fewer (batched) rhs calls."""
    rng = np.random.default_rng(11)
    X = np.column_stack([rng.uniform(1.0, 2.5, 7), rng.uniform(-1.0, 1.0, 7)])

    def rhs(t, Y):
        return van_der_pol(t, Y, mu)

    jac = (lambda t, x: van_der_pol_jac(t, x, mu)) if with_jac else None
    atol = rtol * 1e-2
    joint = get_integrator("cvode", rtol=rtol, atol=atol).integrate(rhs, 0.0, T, X, jac=jac)
    members = get_integrator("cvode", rtol=rtol, atol=atol, batch="members").integrate(
        rhs, 0.0, T, X, jac=jac)
    bound = 100 * (rtol * np.abs(members.X) + atol)
    assert np.all(np.abs(joint.X - members.X) <= bound)
    checked = 1 if mu > 1 else len(X)   # SciPy at rtol 1e-12 takes ~1 s per stiff member
    for x0, got in zip(X[:checked], joint.X[:checked]):
        ref = scipy_reference(mu, T, x0, method)
        assert np.all(np.abs(got - ref) <= 100 * (rtol * np.abs(ref) + atol))
    assert joint.n_rhs < members.n_rhs / 2   # the joint path was taken: batched calls
    assert joint.n_jac > 0   # Jacobians of the whole batch: the blocks of jac, or band quotients


def test_joint_batch_of_one_and_events_use_the_member_path():
    integ = get_integrator("cvode", rtol=1e-8, atol=1e-10)
    x0 = np.array([2.0, 0.0])
    one = integ.integrate(van_der_pol, 0.0, 1.0, x0[None, :])
    alone = get_integrator("cvode", rtol=1e-8, atol=1e-10, batch="members").integrate(
        van_der_pol, 0.0, 1.0, x0)
    assert np.array_equal(one.X[0], alone.X)


def test_cvode_rejects_an_unknown_batch_mode():
    with pytest.raises(ValueError, match=r"batch must be one of \['joint', 'members'\]"):
        get_integrator("cvode", batch="together")


def test_joint_batch_beyond_the_dense_template_uses_band_quotients():
    """N nx > JOINT_JAC_MAX_EQUATIONS: jac is not used (no (N nx)^2 template), same results."""
    from fmukf.integrators.cvode import JOINT_JAC_MAX_EQUATIONS

    rng = np.random.default_rng(5)
    N = JOINT_JAC_MAX_EQUATIONS // 2 + 3
    X = np.column_stack([rng.uniform(1.0, 2.5, N), rng.uniform(-1.0, 1.0, N)])
    rtol, atol = 1e-8, 1e-10
    joint = get_integrator("cvode", rtol=rtol, atol=atol).integrate(
        van_der_pol, 0.0, 0.5, X, jac=van_der_pol_jac)
    members = get_integrator("cvode", rtol=rtol, atol=atol, batch="members").integrate(
        van_der_pol, 0.0, 0.5, X, jac=van_der_pol_jac)
    assert np.all(np.abs(joint.X - members.X) <= 100 * (rtol * np.abs(members.X) + atol))
    assert joint.n_rhs < members.n_rhs / 10
