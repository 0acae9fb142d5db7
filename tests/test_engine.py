"""The compiled core (fmukf.engine) against the Python path it replaces.

Every filter runs the same data twice on the crane FMU (FMI 2 and 3): once with
``FMUKF_ENGINE=off`` (the Python reference) and once with the core, which must
have run every predict and update (``engine_steps``) and give the same numbers.
The EKFs agree to rounding (1e-12 relative over the run). The UKFs' moments
with alpha = 1e-3 weigh the points by about 1/alpha^2 = 1e6, so a rounding
difference (LAPACK's Cholesky and QR against the core's) is amplified by up to
that much within a step and again over a run: the dense UKF is held to 1e-12
per step, the square-root UKF (whose rank-one downdate by sqrt(|Wc_0|) D_0
carries the same factor) to 1e-10, both to 1e-6 over 1 s of filtering at
alpha = 1e-3 (measured: 3e-8), and to 1e-10 over the run at alpha = 1.
"""

import math
import warnings

import numpy as np
import pytest

from conftest import build_test_fmu
from fmukf import engine
from fmukf.errors import CovarianceError, FMICallError, IntegrationError
from fmukf.filters import make_filter, run_filter
from fmukf.models import load_fmu_model

ALGORITHMS = ("ukf", "ukf-sr", "ekf", "ekf-sr")
X_TRUE = np.array([0.0, 0.0, np.deg2rad(-80), 0.0, np.deg2rad(10), 0.0])
X0 = np.array([0.2, 0.0, np.deg2rad(-70), 0.0, 0.0, 0.0])
Q = [1e-8, 1e-6] * 3
R = [0.005**2] * 2


@pytest.fixture(scope="module", params=[2, 3], ids=["fmi2", "fmi3"])
def crane_me(request, crane_fmu2, crane_fmu3):
    model = load_fmu_model(crane_fmu2 if request.param == 2 else crane_fmu3, integrator="rk4",
                           step=0.005)
    yield model
    model.close()


@pytest.fixture(scope="module")
def data(crane_fmu2):
    """1 s at 20 ms of the crane under a push, noisy s and phi, one phi missing."""
    model = load_fmu_model(crane_fmu2, integrator="rk4", step=0.005)
    t = np.arange(51) * 0.02
    u = np.where(t < 0.5, 5.0, 0.0)[:, None]
    rng = np.random.default_rng(0)
    x, y = X_TRUE.copy(), []
    for k in range(t.size):
        if k:
            x = model.propagate(x, u[k - 1], t[k - 1], t[k])
        y.append(model.output(x, u[k], t[k]) + rng.normal(0.0, 0.005, 2))
    model.close()
    y = np.array(y)
    y[7, 1] = np.nan
    return t, u, y


def _run(monkeypatch, path, model, alg, data, **options):
    monkeypatch.setenv("FMUKF_ENGINE", "on" if path == "compiled" else "off")
    f = make_filter(alg, model, x0=X0, P0=[0.1] * 6, Q=Q, R=R, **options)
    return f, run_filter(f, *data)


def _rel(a, b):
    a, b = np.asarray(a), np.asarray(b)
    return float(np.max(np.abs(a - b)) / np.max(np.abs(a)))


@pytest.mark.parametrize("alg", ALGORITHMS)
def test_compiled_step_equals_python(monkeypatch, crane_me, data, alg):
    fp, ref = _run(monkeypatch, "python", crane_me, alg, data)
    fc, fast = _run(monkeypatch, "compiled", crane_me, alg, data)
    n = data[0].size
    assert fp.engine_steps == 0
    assert fc.engine_steps == 2 * (n - 1) + 1          # every predict and update
    tol = 1e-12 if alg.startswith("ekf") else 1e-6
    for what in ("means", "stds", "log_likelihood"):
        assert _rel(getattr(ref, what), getattr(fast, what)) < tol, what
    ok = ~np.isnan(ref.nis)
    assert np.array_equal(ok, ~np.isnan(fast.nis))
    assert _rel(ref.nis[ok], fast.nis[ok]) < 100 * tol


@pytest.mark.parametrize("alg", ("ukf", "ukf-sr"))
def test_unscented_step_equals_python_per_step_and_at_alpha_one(monkeypatch, crane_me, data,
                                                                 alg):
    # one step from the same estimate: rounding only
    t, u, y = data
    est = {}
    for path in ("python", "compiled"):
        monkeypatch.setenv("FMUKF_ENGINE", "on" if path == "compiled" else "off")
        f = make_filter(alg, crane_me, x0=X0, P0=[0.1] * 6, Q=Q, R=R)
        prior = f.predict(u[0], t[0], t[1])
        res = f.update(y[1], u[1], t[1])
        est[path] = (prior.mean, prior.cov, f.mean, f.cov, res.nis, res.log_likelihood)
    tol = 1e-12 if alg == "ukf" else 1e-10
    for a, b in zip(est["python"], est["compiled"]):
        assert _rel(a, b) < tol
    # a whole run with alpha = 1 (weights of order one)
    _, ref = _run(monkeypatch, "python", crane_me, alg, data, alpha=1.0)
    _, fast = _run(monkeypatch, "compiled", crane_me, alg, data, alpha=1.0)
    assert _rel(ref.means, fast.means) < 1e-10
    assert _rel(ref.stds, fast.stds) < 1e-10


@pytest.mark.parametrize("alg", ALGORITHMS)
def test_bounds_clip_the_points_alike(monkeypatch, crane_me, data, alg):
    # the cap cuts the trolley's true path (up to 0.58 m): the EKFs run clipped; the
    # clipped sigma points break the UKFs' posterior covariance, and both paths must
    # then raise the same CovarianceError naming the step and time
    lower, upper = np.full(6, -np.inf), np.full(6, np.inf)
    upper[0] = 0.25
    out = {}
    for path in ("python", "compiled"):
        try:
            out[path] = _run(monkeypatch, path, crane_me, alg, data, bounds=(lower, upper))
        except CovarianceError as e:
            out[path] = str(e)
    if alg.startswith("ukf"):
        assert out["python"] == out["compiled"]
        assert out["python"].startswith(f"{alg} update at t = ")
        return
    (_, ref), (fc, fast) = out["python"], out["compiled"]
    assert fc.engine_steps > 0
    assert np.all(fast.means[:, 0] <= 0.25) and np.any(ref.means[:, 0] == 0.25)
    assert _rel(ref.means, fast.means) < 1e-12
    assert _rel(ref.stds, fast.stds) < 1e-12


@pytest.mark.parametrize("alg", ALGORITHMS)
def test_blow_up_is_reported_as_on_the_python_path(monkeypatch, alg):
    # RK4 at h = 0.01 on eigenvalue -1e5 blows up: the core hands the step back to
    # Python, which raises the same error (non-finite state or covariance, with time)
    model = load_fmu_model(build_test_fmu("stiff_linear", 2), integrator="rk4", step=0.01)
    try:
        errors = []
        for path in ("python", "compiled"):
            monkeypatch.setenv("FMUKF_ENGINE", "on" if path == "compiled" else "off")
            f = make_filter(alg, model, x0=[1.0, 0.5, -0.5], P0=[1e-2] * 3, Q=[1e-6] * 3,
                            R=[1e-2])
            with pytest.raises((IntegrationError, CovarianceError)) as info:
                for k in range(40):
                    f.predict([0.0], 0.1 * k, 0.1 * (k + 1))
            errors.append((type(info.value), str(info.value)))
            # the steps before the blow-up ran compiled (one near it may have been
            # handed back: the core's QR does not rescale against overflow as LAPACK's)
            assert (f.engine_steps == 0) if path == "python" else (k - 1 <= f.engine_steps <= k)
        assert errors[0] == errors[1]
        assert "t = " in errors[0][1]
    finally:
        model.close()


@pytest.mark.parametrize("case", ["thermostat", "cvode", "radau5", "cs"])
def test_python_path_where_the_core_does_not_apply(monkeypatch, case):
    monkeypatch.setenv("FMUKF_ENGINE", "on")
    if case == "thermostat":                         # discrete state: events, modes
        model = load_fmu_model(build_test_fmu("thermostat", 2), integrator="rk4", step=0.01)
    elif case == "cs":                               # Co-Simulation: the FMU's own solver
        model = load_fmu_model(build_test_fmu("stiff_linear", 2), mode="cs", step=0.01)
    else:
        model = load_fmu_model(build_test_fmu("stiff_linear", 2), integrator=case, step=0.01)
    try:
        assert model.compiled_kernel() is None
        if case == "cs":
            return
        f = make_filter("ukf", model, x0=model.initial_state, P0=[1e-2] * model.nx, Q=[1e-6] * model.nx,
                        R=[1e-2] * model.ny)
        f.predict(np.zeros(model.nu), 0.0, 0.01)
        assert f.engine_steps == 0
    finally:
        model.close()


def test_without_a_compiler_the_python_path_runs_and_says_so(monkeypatch, tmp_path, crane_fmu2,
                                                           data):
    monkeypatch.setenv("FMUKF_ENGINE", "on")
    monkeypatch.setenv("FMUKF_CACHE_DIR", str(tmp_path))
    monkeypatch.setenv("FMUKF_CMAKE", str(tmp_path / "no-cmake-here"))
    monkeypatch.setattr(engine, "_LIB", None)
    monkeypatch.setattr(engine, "_FAILED", None)
    model = load_fmu_model(crane_fmu2, integrator="rk4", step=0.005)
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            f = make_filter("ekf", model, x0=X0, P0=[0.1] * 6, Q=Q, R=R)
            run = run_filter(f, *data)
        lines = [str(w.message) for w in caught if "compiled core" in str(w.message)]
        assert len(lines) == 1 and "\n" not in lines[0]
        assert "filter steps run in Python" in lines[0] and "no-cmake-here" in lines[0]
        assert f.engine_steps == 0 and np.all(np.isfinite(run.means))
        assert engine.unavailable_reason() is not None
    finally:
        model.close()


def test_counts_fmi_calls_like_the_python_path(monkeypatch, crane_me, data):
    t, u, y = data
    counts = []
    for path in ("python", "compiled"):
        monkeypatch.setenv("FMUKF_ENGINE", "on" if path == "compiled" else "off")
        f = make_filter("ukf", crane_me, x0=X0, P0=[0.1] * 6, Q=Q, R=R)
        f.predict(u[0], t[0], t[1])          # resolve the kernel before counting
        before = crane_me.n_fmu_calls
        f.predict(u[1], t[1], t[2])
        f.update(y[2], u[2], t[2])
        counts.append(crane_me.n_fmu_calls - before)
    # 13 points x 4 stages x 4 sub-steps x 2 calls + SetTime per stage, inputs, outputs
    assert counts[0] == counts[1] and counts[0] > 13 * 4 * 4 * 2
    assert math.isclose(counts[0], counts[1])


@pytest.mark.parametrize("alg", ("ukf", "ukf-sr"))
def test_run_hands_rows_back_for_repair_and_resumes(monkeypatch, crane_me, data, alg):
    # the capped trolley breaks the posterior covariance at some rows; with repair="clip"
    # the Python path repairs those rows (logged) and the compiled loop resumes after them
    lower, upper = np.full(6, -np.inf), np.full(6, np.inf)
    upper[0] = 0.25
    runs = {p: _run(monkeypatch, p, crane_me, alg, data, bounds=(lower, upper), repair="clip")
            for p in ("python", "compiled")}
    (fp, ref), (fc, fast) = runs["python"], runs["compiled"]
    n_rows = data[0].size
    assert 0 < fc.engine_steps < 2 * n_rows - 1     # some rows compiled, some handed back
    assert np.all(np.isfinite(fast.means))
    assert _rel(ref.means, fast.means) < 1e-6
    assert _rel(ref.stds, fast.stds) < 1e-6


def test_fmi_error_is_raised_through_the_instance_like_the_python_path(monkeypatch, crane_fmu2):
    # the crane's output s made the "input": setting a calculated variable is an FMI error
    # (status 3) that both paths must raise as the same FMICallError
    errors = []
    for path in ("python", "compiled"):
        monkeypatch.setenv("FMUKF_ENGINE", "on" if path == "compiled" else "off")
        model = load_fmu_model(crane_fmu2, integrator="rk4", step=0.005)
        try:
            wrong = model._outputs[:1]
            model._inputs = wrong
            model._u_access = model._inst.make_real_access([v.value_reference for v in wrong])
            f = make_filter("ukf", model, x0=X0, P0=[0.1] * 6, Q=Q, R=R)
            with pytest.raises(FMICallError) as info:
                f.predict([1.0], 0.0, 0.02)
            e = info.value
            errors.append((e.function, e.status, e.time, e.member, str(e)))
            assert f.engine_steps == 0
        finally:
            model.close()
    assert errors[0] == errors[1]
    assert errors[0][0] == "SetReal" and "cannot be set" in errors[0][4]


@pytest.mark.parametrize("alg", ALGORITHMS)
def test_finite_difference_jacobians_without_directional_derivatives(monkeypatch, alg):
    # an FMU without directional derivatives: the EKFs' F and H by central differences of
    # the whole step, in both paths; one output unmeasured now and then
    model = load_fmu_model(build_test_fmu("no_directional", 2), integrator="rk4", step=0.01)
    try:
        t = np.arange(41) * 0.05
        u = np.sin(t)[:, None]
        y = np.cos(2.0 * t)[:, None] + np.random.default_rng(2).normal(0.0, 0.01, (t.size, 1))
        y[5] = np.nan
        out = {}
        for path in ("python", "compiled"):
            monkeypatch.setenv("FMUKF_ENGINE", "on" if path == "compiled" else "off")
            f = make_filter(alg, model, x0=[0.8, 0.1], P0=[0.1, 0.1], Q=[1e-6, 1e-4], R=[1e-4])
            out[path] = (f, run_filter(f, t, u, y))
        (fp, ref), (fc, fast) = out["python"], out["compiled"]
        assert model.compiled_kernel().jacobian_route == 1
        assert fp.engine_steps == 0 and fc.engine_steps == 2 * t.size - 1
        # central differences with h ~ eps^(1/3) |x| turn a 1-ulp difference of the mean
        # (BLAS against the core's loops) into ~eps/h ~ 4e-11 in F
        tol = 1e-9
        assert _rel(ref.means, fast.means) < tol
        assert _rel(ref.stds, fast.stds) < tol
        assert np.isnan(fast.nis[5]) and fast.nis_dof[5] == 0
    finally:
        model.close()

