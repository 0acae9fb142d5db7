"""PythonModel: continuous and discrete plants from callables, against closed-form references."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.linalg import expm

from fmukf.errors import IntegrationError
from fmukf.integrators import get_integrator
from fmukf.models.base import fd_output_jacobian, fd_propagate_jacobian
from fmukf.models.python import PythonModel

A = np.array([[0.0, 1.0], [-4.0, -0.4]])
B = np.array([0.0, 2.0])
C = np.array([[1.0, 0.5]])


def exact_discretization(T):
    """Zero-order-hold discretization: expm([[A, B], [0, 0]] T) = [[Ad, Bd], [0, 1]]."""
    M = np.zeros((3, 3))
    M[:2, :2], M[:2, 2] = A, B
    E = expm(M * T)
    return E[:2, :2], E[:2, 2]


def linear_model(**kw):
    kw.setdefault("f", lambda t, x, u: A @ x + B * u[0])
    return PythonModel(state_names=["pos", "vel"], input_names=["force"], output_names=["y"],
                       h=lambda t, x, u: C @ x, **kw)


def pendulum_model(**kw):
    """theta'' = -sin(theta) - 0.2 theta' + u."""
    def f(t, x, u):
        return np.array([x[1], -np.sin(x[0]) - 0.2 * x[1] + u[0]])

    def jac(t, x, u):
        return np.array([[0.0, 1.0], [-np.cos(x[0]), -0.2]])

    return PythonModel(state_names=["theta", "omega"], input_names=["torque"],
                       output_names=["theta"], f=f, jac=jac, h=lambda t, x, u: x[:1], **kw)


# ---- continuous form -------------------------------------------------------------------
@pytest.mark.parametrize("integrator,kw,tol", [("rk4", {"step": 0.01}, 1e-8),
                                               ("radau5", {"step": 0.02}, 1e-9),
                                               ("cvode", {"rtol": 1e-10, "atol": 1e-12}, 1e-8)])
def test_continuous_propagate_matches_expm(integrator, kw, tol):
    model = linear_model(integrator=integrator, **kw)
    Ad, Bd = exact_discretization(0.7)
    X = np.array([[1.0, 0.0], [0.3, -2.0], [-1.0, 0.5]])
    u = np.array([0.8])
    got = model.propagate(X, u, 0.3, 1.0)
    assert got.shape == X.shape
    assert np.abs(got - (X @ Ad.T + Bd * u[0])).max() < tol
    one = model.propagate(X[1], u, 0.3, 1.0)
    assert one.shape == (2,)
    if integrator == "cvode":  # the batch is one system (shared steps): equal within tolerance
        assert np.abs(one - got[1]).max() < tol
    else:
        assert np.array_equal(one, got[1])


def test_vectorized_f_gives_the_same_batch():
    X = np.random.default_rng(0).normal(size=(6, 2))
    rowwise = linear_model(step=0.05)
    vectorized = linear_model(step=0.05, vectorized=True,
                              f=lambda t, X, u: X @ A.T + B * u[0])
    assert np.array_equal(rowwise.propagate(X, [0.3], 0.0, 0.5),
                          vectorized.propagate(X, [0.3], 0.0, 0.5))


def test_outputs_and_output_jacobian():
    model = linear_model(step=0.1)
    X = np.array([[1.0, 2.0], [3.0, -4.0]])
    assert np.allclose(model.output(X, [0.0], 0.0), X @ C.T, rtol=0, atol=1e-15)
    y, H = fd_output_jacobian(model, X[0], [0.0], 0.0)
    assert np.allclose(H, C, atol=1e-9) and y.shape == (1,)


def test_analytic_output_jacobian_is_used_and_checked():
    """h = [sin(pos) + vel^2]: H = [cos(pos), 2 vel] exactly, against finite differences."""
    calls = []

    def h_jac(t, x, u):
        calls.append(t)
        return np.array([[np.cos(x[0]), 2.0 * x[1]]])

    def h(t, x, u):
        return np.array([np.sin(x[0]) + x[1] ** 2])

    model = linear_model(step=0.1, h_jac=h_jac)
    model.h = h
    x = np.array([0.3, -0.7])
    y, H = model.output_jacobian(x, [0.0], 1.5)
    np.testing.assert_array_equal(H, [[np.cos(0.3), -1.4]])
    assert y == pytest.approx(np.sin(0.3) + 0.49) and calls == [1.5]
    _, H_fd = fd_output_jacobian(model, x, [0.0], 1.5)
    np.testing.assert_allclose(H, H_fd, atol=1e-8)
    bad = linear_model(step=0.1, h_jac=lambda t, x, u: np.zeros((2, 2)))
    with pytest.raises(ValueError, match=r"h_jac\(t, x, u\) must return an array of shape "
                                         r"\(1, 2\)"):
        bad.output_jacobian(x, [0.0], 0.0)
    with pytest.raises(TypeError, match="h_jac must be callable"):
        linear_model(h_jac=3)


def test_step_none_is_one_step_per_interval():
    model = linear_model(integrator="euler")
    x = np.array([1.0, 0.5])
    assert np.allclose(model.propagate(x, [0.0], 0.0, 0.1), x + 0.1 * (A @ x), rtol=0, atol=1e-15)


# ---- Jacobians -------------------------------------------------------------------------
@pytest.mark.parametrize("integrator,kw", [("rk4", {"step": 0.05}), ("sdirk2", {"step": 0.05}),
                                           ("cvode", {"rtol": 1e-10, "atol": 1e-12})])
def test_sensitivity_jacobian_matches_the_fd_default(integrator, kw):
    model = pendulum_model(integrator=integrator, **kw)
    x, u = np.array([0.9, -0.3]), np.array([0.2])
    n_jac = model.integrator.n_jac
    x1, F = model.propagate_jacobian(x, u, 0.0, 0.5)
    assert model.integrator.n_jac > n_jac                       # the sensitivity path ran
    x1_fd, F_fd = fd_propagate_jacobian(model, x, u, 0.0, 0.5)
    if integrator == "cvode":   # x rides along the variational system: other steps, same tolerance
        assert np.abs(x1 - x1_fd).max() < 1e-8
    else:
        assert np.array_equal(x1, x1_fd)
    assert np.abs(F - F_fd).max() < 1e-6 * np.abs(F).max()


def test_linear_sensitivity_jacobian_is_the_rk4_polynomial_and_near_expm():
    """RK4 on x' = A x maps x by P(hA) = I + hA + (hA)^2/2 + (hA)^3/6 + (hA)^4/24 per step."""
    h, n = 0.01, 70
    model = linear_model(step=h, jac=lambda t, x, u: A)
    _, F = model.propagate_jacobian(np.array([1.0, 0.0]), [1.0], 0.0, 0.7)
    Z = h * A
    P = np.eye(2) + Z + Z @ Z / 2 + Z @ Z @ Z / 6 + Z @ Z @ Z @ Z / 24
    assert np.abs(F - np.linalg.matrix_power(P, n)).max() < 1e-13
    assert np.abs(F - expm(A * 0.7)).max() < 1e-8


# ---- discrete form ---------------------------------------------------------------------
def test_discrete_form_and_its_fd_jacobian():
    def F(x, u, t0, t1):
        Ad, Bd = exact_discretization(t1 - t0)
        return Ad @ x + Bd * u[0]

    model = PythonModel(state_names=["pos", "vel"], input_names=["force"], output_names=["y"],
                        F=F, h=lambda t, x, u: C @ x, nominals={"vel": 2.0})
    assert not model.continuous and model.state_nominals.tolist() == [1.0, 2.0]
    Ad, Bd = exact_discretization(0.25)
    x = np.array([0.4, -1.0])
    assert np.allclose(model.propagate(x, [1.5], 1.0, 1.25), Ad @ x + Bd * 1.5, rtol=0, atol=1e-14)
    _, Fj = model.propagate_jacobian(x, [1.5], 1.0, 1.25)
    assert np.abs(Fj - Ad).max() < 1e-9


# ---- errors ------------------------------------------------------------------------------
def h_ok(t, x, u):
    return x[:1]


def test_exactly_one_of_f_and_F():
    with pytest.raises(ValueError, match="exactly one of f.*and F.*got neither"):
        PythonModel(state_names=["a"], output_names=["y"], h=h_ok)
    with pytest.raises(ValueError, match="got both"):
        PythonModel(state_names=["a"], output_names=["y"], h=h_ok,
                    f=lambda t, x, u: -x, F=lambda x, u, t0, t1: x)


def test_bad_shapes_name_the_function():
    bad_f = PythonModel(state_names=["a", "b"], output_names=["y"], h=h_ok,
                        f=lambda t, x, u: x[:1])
    with pytest.raises(ValueError, match=r"f\(t, x, u\) must return an array of shape \(2,\), "
                                         r"got shape \(1,\)"):
        bad_f.propagate(np.ones(2), None, 0.0, 1.0)
    bad_F = PythonModel(state_names=["a", "b"], output_names=["y"], h=h_ok,
                        F=lambda x, u, t0, t1: np.ones(3))
    with pytest.raises(ValueError, match=r"F\(x, u, t0, t1\) must return .*got shape \(3,\)"):
        bad_F.propagate(np.ones(2), None, 0.0, 1.0)
    bad_h = PythonModel(state_names=["a", "b"], output_names=["y1", "y2"], h=h_ok,
                        f=lambda t, x, u: -x)
    with pytest.raises(ValueError, match=r"h\(t, x, u\) must return an array of shape \(2,\)"):
        bad_h.output(np.ones(2), None, 0.0)
    bad_jac = PythonModel(state_names=["a", "b"], output_names=["y"], h=h_ok,
                          f=lambda t, x, u: -x, jac=lambda t, x, u: np.eye(3))
    with pytest.raises(ValueError, match=r"jac\(t, x, u\) must return an array of shape \(2, 2\)"):
        bad_jac.propagate_jacobian(np.ones(2), None, 0.0, 1.0)


def test_non_finite_results_raise_integration_error():
    model = PythonModel(state_names=["a"], output_names=["y"], h=h_ok,
                        f=lambda t, x, u: np.log(x - 1.0))
    with np.errstate(invalid="ignore"), \
            pytest.raises(IntegrationError,
                          match=r"f\(t, x, u\) returned a non-finite value.*at t ="):
        model.propagate(np.array([0.5]), None, 0.0, 1.0)
    disc = PythonModel(state_names=["a"], output_names=["y"], h=h_ok,
                       F=lambda x, u, t0, t1: x / 0.0)
    with np.errstate(divide="ignore"), pytest.raises(IntegrationError, match=r"F\(x, u, t0, t1\)"):
        disc.propagate(np.array([[1.0], [2.0]]), None, 0.0, 1.0)


def test_constructor_validation():
    kw = dict(output_names=["y"], h=h_ok, f=lambda t, x, u: -x)
    with pytest.raises(ValueError, match="state_names must be unique, repeated: \\['a'\\]"):
        PythonModel(state_names=["a", "a"], **kw)
    with pytest.raises(ValueError, match="state_names must be a sequence of names"):
        PythonModel(state_names="ab", **kw)
    with pytest.raises(ValueError, match=r"nominals must have 2 values \(a, b\), got 3"):
        PythonModel(state_names=["a", "b"], nominals=[1, 2, 3], **kw)
    with pytest.raises(ValueError, match=r"unknown state names \['c'\]"):
        PythonModel(state_names=["a", "b"], nominals={"c": 1.0}, **kw)
    with pytest.raises(ValueError, match="unknown integrator 'rk5'; valid names are"):
        PythonModel(state_names=["a"], integrator="rk5", **kw)
    with pytest.raises(ValueError, match="pass them to the Integrator instance"):
        PythonModel(state_names=["a"], integrator=get_integrator("rk4"), step=0.1, **kw)
    with pytest.raises(ValueError, match=r"the discrete form F\(x, u, t0, t1\) takes none"):
        PythonModel(state_names=["a"], output_names=["y"], h=h_ok, step=0.1,
                    F=lambda x, u, t0, t1: x)
    with pytest.raises(ValueError, match="input u must have 0 elements"):
        PythonModel(state_names=["a"], **kw).propagate(np.ones(1), [1.0], 0.0, 1.0)
    m = PythonModel(state_names=["a", "b"], bounds=([0.0, -1.0], {"a": 5.0}), **kw)
    lo, hi = m.state_bounds
    assert lo.tolist() == [0.0, -1.0] and hi.tolist() == [5.0, np.inf]
