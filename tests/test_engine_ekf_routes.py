"""The EKF's three Jacobian routes (sensitivities, forward and central differences of the
whole step): which one a plant gets, their accuracy against each other, and the compiled
core against the Python path for each.

Forward differences take ``h_j = eps^(1/2) s_j`` (``s_j = max(|x_j|, nominal_j)``), so a
column of ``F`` is off by the truncation ``(h_j / 2) |d2 x1 / dx_j2|`` plus the rounding of
the two propagated states over ``h_j``, ``2 c eps |x1| / h_j`` (``c`` ulps per RK result;
``c = 8`` allows for the stages' sums): ``sqrt(eps) (s_j D_ij / 2 + 16 |x1_i| / s_j)``
with ``D`` the second derivative (taken here by second differences at ``1e-3 s_j``).

The same rounding ties the two paths together: the core's loops and NumPy's BLAS give
means that differ by an ulp, which forward differences turn into ``eps / h ~ sqrt(eps) ~
1.5e-8`` of ``F`` at every step; over a 1 s run of 50 steps the means differ by up to
``5e-7`` of their size and the standard deviations by ``8.5e-7`` (measured, EKF and
SR-EKF), so the forward route's runs are held to ``5e-6``. Sensitivities agree to
``1e-12``, central differences (``eps / h ~ eps^(2/3)``) to ``1e-9``, as in
tests/test_engine.py.
"""

import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest

from conftest import build_test_fmu
from fmukf.filters import make_filter, run_filter
from fmukf.models import load_fmu_model
from fmukf.models.base import choose_jacobian, jacobian_costs
from test_engine import Q, R, X0, crane_push_data

EPS = np.finfo(float).eps
BENCHMARKS = Path(__file__).resolve().parent.parent / "benchmarks"
TOLERANCE = {"sensitivity": 1e-12, "central": 1e-9, "forward": 5e-6}


def _chain_fmu(n: int) -> Path:
    """The chain of masses of the benchmarks (``benchmarks/chain_plant.py``), ``n`` states."""
    spec = importlib.util.spec_from_file_location("chain_plant", BENCHMARKS / "chain_plant.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules.setdefault("chain_plant", module)
    spec.loader.exec_module(module)
    return module.chain_fmu(n)


@pytest.fixture(scope="module")
def data(crane_fmu2):
    return crane_push_data(crane_fmu2)


def _rel(a, b):
    a, b = np.asarray(a), np.asarray(b)
    return float(np.max(np.abs(a - b)) / np.max(np.abs(a)))


def test_the_cheaper_route_by_call_counts():
    # per RK stage: sensitivities 1 + nx evaluations and the nx^3 product, forward
    # differences nx + 1 evaluations: forward from nx = 2 on, sensitivities at nx = 1
    assert choose_jacobian(1, sensitivity_applies=True, forced=None, name="p") == "sensitivity"
    for nx in (2, 6, 50):
        assert choose_jacobian(nx, sensitivity_applies=True, forced=None, name="p") == "forward"
        costs = jacobian_costs(nx)
        assert costs["forward"] < costs["sensitivity"] and costs["forward"] < costs["central"]
    assert choose_jacobian(1, sensitivity_applies=False, forced=None, name="p") == "forward"
    assert choose_jacobian(6, sensitivity_applies=False, forced="central", name="p") == "central"
    # an implicit or adaptive integrator: no count (a difference quotient over eps^(1/2)
    # would amplify its Newton or error tolerance); sensitivities, else central differences
    assert choose_jacobian(6, sensitivity_applies=True, forced=None, name="p",
                           fixed_step=False) == "sensitivity"
    assert choose_jacobian(6, sensitivity_applies=False, forced=None, name="p",
                           fixed_step=False) == "central"


def test_implicit_integrator_keeps_sensitivities(crane_fmu2):
    model = load_fmu_model(crane_fmu2, integrator="implicit-euler", step=0.005)
    try:
        assert model.jacobian_method == "sensitivity"
    finally:
        model.close()


def test_forced_route_is_checked(crane_fmu2):
    with pytest.raises(ValueError, match=r"^jacobian must be one of sensitivity, forward, "
                                         r"central .*got 'exact'$"):
        load_fmu_model(crane_fmu2, integrator="rk4", step=0.005, jacobian="exact")
    with pytest.raises(ValueError, match=r"^NoDirectional-fmi2-.*\.fmu: jacobian='sensitivity' needs "
                                         r"working directional derivatives"):
        load_fmu_model(build_test_fmu("no_directional", 2), integrator="rk4", step=0.01,
                       jacobian="sensitivity")
    with pytest.raises(ValueError, match=r"jacobian='forward' applies to Model Exchange"):
        load_fmu_model(crane_fmu2, mode="cs", jacobian="forward")


@pytest.mark.parametrize("forced, route", [(None, 2), ("sensitivity", 0), ("forward", 2),
                                           ("central", 1)])
def test_model_and_kernel_say_the_route(crane_fmu2, forced, route):
    model = load_fmu_model(crane_fmu2, integrator="rk4", step=0.005, jacobian=forced)
    try:
        assert model.jacobian_method == {0: "sensitivity", 1: "central", 2: "forward"}[route]
        assert model.compiled_kernel().jacobian_route == route
    finally:
        model.close()


def _second_derivatives(model, x, u, t0, t1):
    """``|d2 x1_i / dx_j2|`` by second differences at ``k_j = 1e-3 s_j``; ``(x1, D, s)``."""
    s = np.maximum(np.abs(x), model.state_nominals)
    k = 1e-3 * s
    n = x.size
    x1 = model.propagate(x, u, t0, t1)
    Y = model.propagate(np.vstack([x + np.diag(k), x - np.diag(k)]), u, t0, t1)
    return x1, np.abs(Y[:n] - 2.0 * x1 + Y[n:]).T / k**2, s


@pytest.mark.parametrize("plant", ["crane", "chain50"])
def test_forward_differences_within_their_bound_of_sensitivities(crane_fmu2, plant):
    if plant == "crane":
        path, x = crane_fmu2, np.array([0.2, 0.3, np.deg2rad(-70), 0.5, 0.1, -0.2])
    else:
        path, x = _chain_fmu(50), 0.1 * np.sin(np.arange(50.0))
    exact = load_fmu_model(path, integrator="rk4", step=0.005, jacobian="sensitivity")
    fwd = load_fmu_model(path, integrator="rk4", step=0.005, jacobian="forward")
    try:
        u = np.ones(exact.nu)
        x1s, Fs = exact.propagate_jacobian(x, u, 0.0, 0.02)
        x1f, Ff = fwd.propagate_jacobian(x, u, 0.0, 0.02)
        assert np.array_equal(x1s, x1f)          # the mean is the batch's first member
        x1, D, s = _second_derivatives(exact, x, u, 0.0, 0.02)
        bound = np.sqrt(EPS) * (s * D / 2.0 + 16.0 * np.abs(x1)[:, None] / s)
        err = np.abs(Ff - Fs)
        assert np.all(err <= bound)               # measured: at most 0.73 of it (crane)
        assert err.max() > 0.0                    # the routes differ: not one route twice
    finally:
        exact.close()
        fwd.close()


@pytest.mark.parametrize("alg", ["ekf", "ekf-sr"])
def test_ekf_runs_by_forward_differences_match_sensitivities(crane_fmu2, data, alg):
    # F off by ~sqrt(eps) relative per step moves the estimates by far less than their sd
    out = {}
    for how in ("sensitivity", "forward"):
        model = load_fmu_model(crane_fmu2, integrator="rk4", step=0.005, jacobian=how)
        try:
            f = make_filter(alg, model, x0=X0, P0=[0.1] * 6, Q=Q, R=R)
            out[how] = run_filter(f, *data)
        finally:
            model.close()
    ref, fwd = out["sensitivity"], out["forward"]
    assert _rel(ref.means, fwd.means) < 1e-5       # measured: 4.8e-7
    assert _rel(ref.stds, fwd.stds) < 1e-5         # measured: 1.2e-6
    assert np.max(np.abs(ref.means - fwd.means) / ref.stds) < 1e-4   # measured: 3e-6


@pytest.mark.parametrize("how", ["sensitivity", "forward", "central"])
@pytest.mark.parametrize("alg", ["ekf", "ekf-sr"])
def test_core_equals_python_for_each_route(monkeypatch, crane_fmu2, data, how, alg):
    model = load_fmu_model(crane_fmu2, integrator="rk4", step=0.005, jacobian=how)
    try:
        out = {}
        for path in ("python", "compiled"):
            monkeypatch.setenv("FMUKF_ENGINE", "on" if path == "compiled" else "off")
            f = make_filter(alg, model, x0=X0, P0=[0.1] * 6, Q=Q, R=R)
            out[path] = (f, run_filter(f, *data))
        (fp, ref), (fc, fast) = out["python"], out["compiled"]
        assert fp.engine_steps == 0 and fc.engine_steps == 2 * data[0].size - 1
        for what in ("means", "stds", "log_likelihood"):
            assert _rel(getattr(ref, what), getattr(fast, what)) < TOLERANCE[how], what
    finally:
        model.close()


def test_chain_core_equals_python_by_forward_differences(monkeypatch):
    model = load_fmu_model(_chain_fmu(10), integrator="rk4", step=0.005)
    try:
        assert model.jacobian_method == "forward"
        t = np.arange(26) * 0.02
        u = np.where(t < 0.2, 1.0, -0.5)[:, None]
        x_true = 0.1 * np.sin(np.arange(10.0))
        rng = np.random.default_rng(3)
        xs, y = x_true, []
        for k in range(t.size):
            if k:
                xs = model.propagate(xs, u[k - 1], t[k - 1], t[k])
            y.append(model.output(xs, u[k], t[k]) + rng.normal(0.0, 0.005, model.ny))
        out = {}
        for path in ("python", "compiled"):
            monkeypatch.setenv("FMUKF_ENGINE", "on" if path == "compiled" else "off")
            f = make_filter("ekf", model, x0=np.zeros(10), P0=[0.05] * 10,
                            Q=[1e-8, 1e-6] * 5, R=[0.005**2] * model.ny)
            out[path] = (f, run_filter(f, t, u, np.array(y)))
        (fp, ref), (fc, fast) = out["python"], out["compiled"]
        assert fc.engine_steps == 2 * t.size - 1
        assert _rel(ref.means, fast.means) < TOLERANCE["forward"]
        assert _rel(ref.stds, fast.stds) < TOLERANCE["forward"]
    finally:
        model.close()
