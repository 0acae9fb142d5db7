"""Fixed-step integrators: tableaux, registry, validation, convergence order, stiffness, batches."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.linalg import expm
from scipy.optimize import brentq

from fmukf.errors import IntegrationError
from fmukf.integrators import (
    INTEGRATORS,
    ButcherTableau,
    ExplicitRungeKutta,
    ImplicitRungeKutta,
    get_integrator,
    substeps,
)
from fmukf.integrators import tableau as tableaux

EXPLICIT = ["euler", "rk2", "rk3", "rk4"]
IMPLICIT = ["implicit-euler", "sdirk2", "radau3", "radau5"]
FIXED = EXPLICIT + IMPLICIT


# ---- a smooth non-autonomous problem with a known solution --------------------------
def rotation_rhs(t, X):
    """x' = (1 + t) R x, R the 90-degree rotation: x(t) = [cos th, sin th], th = t + t^2/2."""
    return (1.0 + t) * np.column_stack([-X[:, 1], X[:, 0]])


def rotation_exact(t):
    th = t + t * t / 2
    return np.array([np.cos(th), np.sin(th)])


def van_der_pol(t, X, mu=1.0):
    return np.column_stack([X[:, 1], mu * (1 - X[:, 0] ** 2) * X[:, 1] - X[:, 0]])


def van_der_pol_jac(t, x, mu=1.0):
    return np.array([[0.0, 1.0], [-2 * mu * x[0] * x[1] - 1.0, mu * (1 - x[0] ** 2)]])


# ---- tableaux --------------------------------------------------------------------------
@pytest.mark.parametrize("tab", [tableaux.EULER, tableaux.HEUN, tableaux.KUTTA3, tableaux.RK4,
                                 tableaux.IMPLICIT_EULER, tableaux.SDIRK2, tableaux.RADAU3,
                                 tableaux.RADAU5])
def test_tableau_order_conditions_hold(tab):
    """Butcher's order conditions up to the declared order (independent of the integrator)."""
    A, b, c = tab.A, tab.b, tab.c
    e = np.ones(tab.stages)
    conds = {1: [(b @ e, 1.0)],
             2: [(b @ c, 1 / 2)],
             3: [(b @ c**2, 1 / 3), (b @ A @ c, 1 / 6)],
             4: [(b @ c**3, 1 / 4), (b @ (c * (A @ c)), 1 / 8), (b @ A @ c**2, 1 / 12),
                 (b @ A @ A @ c, 1 / 24)]}
    for p in range(1, min(tab.order, 4) + 1):
        for got, want in conds[p]:
            assert got == pytest.approx(want, abs=1e-14), (tab.name, p)
    if tab.order < 4:  # the next order must fail, or the declared order is too low
        p = tab.order + 1
        assert any(abs(got - want) > 1e-8 for got, want in conds[p]), tab.name


def test_tableau_rejects_broken_coefficients():
    with pytest.raises(ValueError, match="rows of A must sum to c"):
        ButcherTableau("bad", 1, A=[[0.0, 0.0], [0.5, 0.0]], b=[0.5, 0.5], c=[0.0, 1.0])
    with pytest.raises(ValueError, match="b must sum to 1"):
        ButcherTableau("bad", 1, A=[[0.0]], b=[0.9], c=[0.0])
    with pytest.raises(ValueError, match="not strictly lower triangular"):
        ButcherTableau("bad", 1, A=[[1.0]], b=[1.0], c=[1.0])
    with pytest.raises(ValueError, match=r"need A \(2, 2\)"):
        ButcherTableau("bad", 1, A=[[0.0]], b=[0.5, 0.5], c=[0.0, 1.0])
    with pytest.raises(ValueError, match="read-only"):
        tableaux.RK4.A[0, 0] = 1.0  # frozen arrays


# ---- registry and validation ----------------------------------------------------------------
def test_registry_names_and_unknown_name_lists_valid_ones():
    assert set(INTEGRATORS) == set(FIXED) | {"cvode"}
    for name, cls in INTEGRATORS.items():
        integ = get_integrator(name, step=None if name == "cvode" else 0.1)
        assert isinstance(integ, cls) and integ.name == name
        assert integ.implicit == (name in IMPLICIT or name == "cvode")
    with pytest.raises(ValueError, match="unknown integrator 'rk45'.*euler, rk2, rk3, rk4.*cvode"):
        get_integrator("rk45")


def test_ignored_and_invalid_options():
    with pytest.warns(UserWarning, match="rtol/atol are ignored"):
        get_integrator("rk4", step=0.1, rtol=1e-6)
    with pytest.warns(UserWarning, match="step = 0.1 is ignored"):
        get_integrator("cvode", step=0.1)
    with pytest.raises(ValueError, match="cvode method must be one of.*'Adams', 'BDF'"):
        get_integrator("cvode", method="RK")
    with pytest.raises(ValueError, match=r"unknown option\(s\) \['newton'\]; valid options are "
                                         r"\['step', 'tableau', 'event_xtol'\]"):
        get_integrator("rk4", step=0.1, newton=True)
    for bad in (0.0, -1.0, np.nan, np.inf, "x"):
        with pytest.raises(ValueError, match="step must be a positive finite number"):
            get_integrator("rk4", step=bad)
    with pytest.raises(ValueError, match="rtol must be a positive finite number"):
        get_integrator("radau5", step=0.1, rtol=-1.0)


def test_integrate_validates_arguments():
    integ = get_integrator("rk4", step=0.1)
    x0 = np.array([1.0, 0.0])
    with pytest.raises(ValueError, match="t1 must be greater than t0"):
        integ.integrate(rotation_rhs, 1.0, 1.0, x0)
    with pytest.raises(ValueError, match="t0 and t1 must be finite"):
        integ.integrate(rotation_rhs, 0.0, np.inf, x0)
    with pytest.raises(ValueError, match="initial state `X` must be finite"):
        integ.integrate(rotation_rhs, 0.0, 1.0, np.array([np.nan, 0.0]))
    with pytest.raises(ValueError, match=r"rhs\(t, X\) must return an array of shape \(1, 2\)"):
        integ.integrate(lambda t, X: X[:, :1], 0.0, 1.0, x0)
    with pytest.raises(ValueError, match="events are supported for a single state only"):
        integ.integrate(rotation_rhs, 0.0, 1.0, np.ones((3, 2)), events=lambda t, x: x[:1])


def test_non_finite_state_is_reported_with_member_and_time():
    integ = get_integrator("rk4", step=0.1)
    X = np.array([[0.1], [1.0]])
    with pytest.raises(IntegrationError,
                       match=r"state of batch member 1 became non-finite.*at t ="):
        integ.integrate(lambda t, X: np.where(X > 0.5, np.inf, -X), 0.0, 1.0, X)


def test_substeps_hit_the_interval_end_exactly():
    s = substeps(0.0, 0.3, 0.1)
    assert s.shape == (4,) and s[-1] == 0.3
    assert len(substeps(0.0, 1.0, 0.3)) - 1 == 4
    assert len(substeps(0.0, 1.0, 0.1 * (1 - 1e-12))) - 1 == 10   # rounding does not add a step
    assert len(substeps(2.0, 2.5, None)) - 1 == 1


# ---- convergence order ------------------------------------------------------------------------
FIRST_STEP = {"euler": 0.02, "rk2": 0.05, "rk3": 0.1, "rk4": 0.1,
              "implicit-euler": 0.02, "sdirk2": 0.05, "radau3": 0.1, "radau5": 0.2}


@pytest.mark.parametrize("name", FIXED)
def test_convergence_order(name):
    """log(error) against log(h) over four halvings has the nominal slope (within 0.3)."""
    hs = FIRST_STEP[name] / 2.0 ** np.arange(4)
    errs = []
    for h in hs:
        res = get_integrator(name, step=h).integrate(rotation_rhs, 0.0, 1.0, np.array([1.0, 0.0]))
        errs.append(np.abs(res.X - rotation_exact(1.0)).max())
    slope = np.polyfit(np.log(hs), np.log(errs), 1)[0]
    assert abs(slope - INTEGRATORS[name].order) < 0.3, (name, slope, errs)


def test_a_user_tableau_runs_through_the_same_loop():
    """Ralston's second-order method, given as data only."""
    ralston = ButcherTableau("ralston", 2, A=[[0.0, 0.0], [2 / 3, 0.0]], b=[0.25, 0.75],
                             c=[0.0, 2 / 3])
    hs = 0.05 / 2.0 ** np.arange(4)
    errs = [np.abs(ExplicitRungeKutta(h, tableau=ralston).integrate(
        rotation_rhs, 0.0, 1.0, np.array([1.0, 0.0])).X - rotation_exact(1.0)).max() for h in hs]
    assert abs(np.polyfit(np.log(hs), np.log(errs), 1)[0] - 2) < 0.3
    with pytest.raises(ValueError, match="is explicit; use ExplicitRungeKutta"):
        ImplicitRungeKutta(0.1, tableau=ralston)


# ---- stiffness ------------------------------------------------------------------------------
def stiff_system():
    """x' = A x with eigenvalues -1, -10, -1e3, -1e5 in a non-orthogonal basis."""
    rng = np.random.default_rng(3)
    V = np.eye(4) + 0.3 * rng.standard_normal((4, 4))
    A = V @ np.diag([-1.0, -10.0, -1e3, -1e5]) @ np.linalg.inv(V)
    return A, V @ np.ones(4)


@pytest.mark.parametrize("name", IMPLICIT)
def test_implicit_methods_are_stable_on_a_stiff_system(name):
    A, x0 = stiff_system()
    h, T = 0.02, 1.0
    exact = expm(A * T) @ x0
    res = get_integrator(name, step=h).integrate(lambda t, X: X @ A.T, 0.0, T, x0,
                                                 jac=lambda t, x: A)
    err = np.abs(res.X - exact).max() / np.abs(exact).max()
    # global error of order p on the slow modes; |h lambda| = 2000 would need h < 3e-5 for RK4
    assert err < 5 * h ** INTEGRATORS[name].order, (name, err)


@pytest.mark.parametrize("name", IMPLICIT)
def test_implicit_steps_follow_the_stability_function(name):
    """On x' = A x a Runge-Kutta step is x1 = R(hA) x0, R(z) = 1 + z b^T (I - z A_rk)^-1 1
    (Hairer & Wanner II, eq. IV.3.2): the Newton solution must reproduce it, and
    L-stability damps the fastest mode, |R(-2000)| < 5e-3."""
    A, x0 = stiff_system()
    lam, V = np.linalg.eig(A)
    tab = INTEGRATORS[name](step=0.02).tableau
    s = tab.stages

    def R(z):
        return 1 + z * tab.b @ np.linalg.solve(np.eye(s) - z * tab.A, np.ones(s))

    h, n = 0.02, 50
    discrete = (V @ np.diag([R(h * li) ** n for li in lam]) @ np.linalg.solve(V, x0)).real
    res = get_integrator(name, step=h).integrate(lambda t, X: X @ A.T, 0.0, 1.0, x0)
    assert np.abs(res.X - discrete).max() < 1e-10 * np.abs(discrete).max()
    assert abs(R(h * -1e5)) < 5e-3


def test_explicit_rk4_blows_up_on_the_stiff_system():
    A, x0 = stiff_system()
    with np.errstate(over="ignore", invalid="ignore"):
        with pytest.raises(IntegrationError, match="rk4: the state became non-finite"):
            get_integrator("rk4", step=0.02).integrate(lambda t, X: X @ A.T, 0.0, 1.0, x0)


def test_newton_solves_a_strongly_nonlinear_implicit_euler_step():
    """x' = -x^5: each step solves x1 + h x1^5 = x0 (root by brentq, independent of Newton).

    The Jacobian at the step start (-80) is far from the one at the solution, so
    simplified Newton contracts slowly and must re-evaluate it (n_jac > n_steps)."""
    h, x = 0.1, 2.0
    for _ in range(5):
        x = brentq(lambda z, x0=x: z + h * z**5 - x0, 0.0, x)
    integ = get_integrator("implicit-euler", step=h)
    res = integ.integrate(lambda t, X: -X**5, 0.0, 0.5, np.array([2.0]))
    assert abs(res.X[0] - x) < 1e-12 * abs(x)
    assert res.n_jac > res.n_steps == 5


def test_newton_failure_is_reported():
    # x1 = 1 + 0.1 * 100 x1^2 has no real solution: Newton cannot converge
    integ = get_integrator("implicit-euler", step=0.1)
    with pytest.raises(IntegrationError, match=r"Newton did not converge.*at t = 0"):
        integ.integrate(lambda t, X: 100.0 * X**2, 0.0, 1.0, np.array([1.0]))


# ---- batches and counters ---------------------------------------------------------------
@pytest.mark.parametrize("name", FIXED + ["cvode"])
@pytest.mark.parametrize("with_jac", [False, True])
def test_batch_equals_member_by_member_exactly(name, with_jac):
    rng = np.random.default_rng(7)
    X = rng.uniform(-2, 2, size=(5, 2))
    jac = van_der_pol_jac if with_jac else None
    # cvode: exact member by member with batch="members" (the joint default is checked
    # within its tolerances in test_integrators_cvode.py)
    integ = (get_integrator(name, batch="members") if name == "cvode"
             else get_integrator(name, step=0.05))
    batch = integ.integrate(van_der_pol, 0.0, 0.5, X, jac=jac).X
    single = np.stack([integ.integrate(van_der_pol, 0.0, 0.5, x, jac=jac).X for x in X])
    assert batch.shape == X.shape
    assert np.array_equal(batch, single)


def test_counters_per_result_and_cumulative():
    integ = get_integrator("rk4", step=0.1)
    res = integ.integrate(rotation_rhs, 0.0, 1.0, np.ones((3, 2)))
    assert (res.n_steps, res.n_rhs, res.n_jac) == (10, 40, 0)
    integ.integrate_sensitivity(rotation_rhs, lambda t, x: (1 + t) * np.array([[0, -1.0], [1, 0]]),
                                0.0, 0.5, np.ones(2))
    assert (integ.n_rhs, integ.n_jac) == (60, 20)
    radau = get_integrator("radau5", step=0.1)
    res = radau.integrate(rotation_rhs, 0.0, 1.0, np.ones(2))
    # per step: one batched finite-difference Jacobian (1 rhs call) + 3 stage calls per iteration
    assert res.n_jac == 10 and res.n_rhs >= 10 * (1 + 3) and (res.n_rhs - 10) % 3 == 0
    assert radau.n_rhs == res.n_rhs
