"""The compiled core (fmukf.engine) against the Python path it replaces.

Every filter runs the same data twice on the crane FMU (FMI 2 and 3): once with
``FMUKF_ENGINE=off`` (the Python reference) and once with the core, which must
have run every predict and update (``engine_steps``) and give the same numbers.
The EKFs agree to rounding (1e-12 relative over the run), the UKFs at the default
alpha = 1 to 1e-10 over the run. With alpha = 1e-3 the moments weigh the points by
about 1/alpha^2 = 1e6, so a rounding difference (LAPACK's Cholesky and QR against
the core's) is amplified by up to that much within a step and again over a run:
there the runs are held to 1e-6.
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
    # the EKFs on the sensitivity route, held to rounding here; the other routes in
    # tests/test_engine_ekf_routes.py
    model = load_fmu_model(crane_fmu2 if request.param == 2 else crane_fmu3, integrator="rk4",
                           step=0.005, jacobian="sensitivity")
    yield model
    model.close()


def crane_push_data(crane_fmu, parameters=None, u_after: float = 0.0):
    """1 s at 20 ms of the crane (with ``parameters``) under a 5 N push for 0.5 s, then
    ``u_after``; noisy s and phi, one phi missing: ``(t, u, y)``."""
    model = load_fmu_model(crane_fmu, integrator="rk4", step=0.005, parameters=parameters)
    t = np.arange(51) * 0.02
    u = np.where(t < 0.5, 5.0, u_after)[:, None]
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


@pytest.fixture(scope="module")
def data(crane_fmu2):
    """1 s at 20 ms of the crane under a push, noisy s and phi, one phi missing."""
    return crane_push_data(crane_fmu2)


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
    tol = 1e-12 if alg.startswith("ekf") else 1e-10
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
    # the cap cuts the trolley's true path (up to 0.58 m): every filter runs clipped
    lower, upper = np.full(6, -np.inf), np.full(6, np.inf)
    upper[0] = 0.25
    (_, ref), (fc, fast) = (_run(monkeypatch, path, crane_me, alg, data, bounds=(lower, upper))
                            for path in ("python", "compiled"))
    assert fc.engine_steps > 0
    assert np.all(fast.means[:, 0] <= 0.25) and np.any(ref.means[:, 0] == 0.25)
    tol = 1e-12 if alg.startswith("ekf") else 1e-10
    assert _rel(ref.means, fast.means) < tol
    assert _rel(ref.stds, fast.stds) < tol
    if alg.startswith("ukf"):
        # at alpha = 1e-3 the clipped sigma points break the posterior covariance: both
        # paths raise the same CovarianceError naming the step and time
        err = {}
        for path in ("python", "compiled"):
            with pytest.raises(CovarianceError) as e:
                _run(monkeypatch, path, crane_me, alg, data, bounds=(lower, upper), alpha=1e-3)
            err[path] = str(e.value)
        assert err["python"] == err["compiled"]
        assert err["python"].startswith(f"{alg} update at t = ")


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


@pytest.mark.parametrize("case, reason", [
    ("no_fmu_state", "events or discrete state but no working FMU state"),
    ("cvode", "the integrator 'cvode' is not a fixed-step explicit Runge-Kutta method"),
    ("radau5", "the integrator 'radau5' is not a fixed-step explicit Runge-Kutta method"),
    ("cs", "the plant runs as Co-Simulation")])
def test_python_path_where_the_core_does_not_apply(monkeypatch, case, reason):
    monkeypatch.setenv("FMUKF_ENGINE", "on")
    if case == "no_fmu_state":   # discrete state that members cannot start from
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            model = load_fmu_model(build_test_fmu(case, 2), integrator="rk4", step=0.01)
    elif case == "cs":                               # Co-Simulation: the FMU's own solver
        model = load_fmu_model(build_test_fmu("stiff_linear", 2), mode="cs", step=0.01)
    else:
        model = load_fmu_model(build_test_fmu("stiff_linear", 2), integrator=case, step=0.01)
    try:
        assert model.compiled_kernel() is None
        assert reason in model.compiled_refusal()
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
    # the capped trolley breaks the posterior covariance at some rows (alpha = 1e-3); with
    # repair="clip" the Python path repairs those rows (logged) and the compiled loop
    # resumes after them
    lower, upper = np.full(6, -np.inf), np.full(6, np.inf)
    upper[0] = 0.25
    runs = {p: _run(monkeypatch, p, crane_me, alg, data, bounds=(lower, upper), repair="clip",
                    alpha=1e-3)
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
    model = load_fmu_model(build_test_fmu("no_directional", 2), integrator="rk4", step=0.01,
                           jacobian="central")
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



# ---- what the shared filter base does around the steps: gate, per-update R, probes -----------


def _spiked(data):
    """The data with gross outliers: 1 m / 1 rad (200 sd of R) in s at row 10, phi at 20,
    both at 30; every other innovation stays far inside the default 6.1 sd gate."""
    t, u, y = data
    y = y.copy()
    y[10, 0] += 1.0
    y[20, 1] += 1.0
    y[30] += 1.0
    expected = np.zeros(y.shape, dtype=bool)
    expected[10, 0] = expected[20, 1] = expected[30] = True
    return (t, u, y), expected


def _assert_runs_equal(ref, fast, tol):
    assert np.array_equal(ref.gated, fast.gated)
    assert np.array_equal(ref.nis_dof, fast.nis_dof)
    for what in ("means", "stds", "outputs", "log_likelihood"):
        assert _rel(getattr(ref, what), getattr(fast, what)) < tol, what
    for what in ("innovations", "innovation_covs", "nis"):
        a, b = getattr(ref, what), getattr(fast, what)
        assert np.array_equal(np.isnan(a), np.isnan(b)), what
        assert _rel(a[~np.isnan(a)], b[~np.isnan(b)]) < 100 * tol, what


@pytest.mark.parametrize("alg", ALGORITHMS)
def test_gate_in_the_compiled_run_equals_python(monkeypatch, crane_me, data, alg):
    spiked, expected = _spiked(data)
    (fp, ref), (fc, fast) = (_run(monkeypatch, p, crane_me, alg, spiked)
                             for p in ("python", "compiled"))
    assert np.array_equal(ref.gated, expected)          # the spikes, and nothing else
    assert fc.engine_rows == data[0].size and fp.engine_rows == 0   # all rows in fe_run
    _assert_runs_equal(ref, fast, 1e-12 if alg.startswith("ekf") else 1e-10)
    assert np.isnan(fast.nis[30]) and fast.nis_dof[30] == 0         # both gated: no update
    assert np.isfinite(fast.innovations[30]).all()                  # but innovations kept


@pytest.mark.parametrize("alg", ("ukf", "ekf-sr"))
def test_per_output_gate_and_joint_gate(monkeypatch, crane_me, data, alg):
    spiked, expected = _spiked(data)
    # per-output gates (s at 1e-9, phi at 1e-3: a 3.3 sd gate), in the compiled loop
    (_, ref), (fc, fast) = (_run(monkeypatch, p, crane_me, alg, spiked,
                                 gate={"s": 1e-9, "phi": 1e-3}) for p in ("python", "compiled"))
    assert np.array_equal(ref.gated[:, 0], expected[:, 0]) and ref.gated[:, 1].sum() >= 2
    assert fc.engine_rows == data[0].size
    _assert_runs_equal(ref, fast, 1e-10)
    # the gate off for phi, with spikes in s only: those are skipped, phi never
    t, u, y = spiked
    y = data[2].copy()
    y[[10, 30], 0] += 1.0
    (_, ref), (fc, fast) = (_run(monkeypatch, p, crane_me, alg, (t, u, y),
                                 gate={"s": 1e-9, "phi": False}) for p in ("python", "compiled"))
    assert np.flatnonzero(ref.gated[:, 0]).tolist() == [10, 30] and not ref.gated[:, 1].any()
    assert fc.engine_rows == data[0].size
    _assert_runs_equal(ref, fast, 1e-10)
    # the joint gate (the NIS of both elements at once): a spike skips the whole sample,
    # in the compiled loop too; with one output off, the other is tested alone
    (_, ref), (fc, fast) = (_run(monkeypatch, p, crane_me, alg, spiked, gate_mode="joint")
                            for p in ("python", "compiled"))
    assert np.array_equal(ref.gated, np.repeat(expected.any(axis=1, keepdims=True), 2, axis=1))
    assert fc.engine_rows == data[0].size
    _assert_runs_equal(ref, fast, 1e-10)
    (_, ref), (fc, fast) = (_run(monkeypatch, p, crane_me, alg, (t, u, y), gate_mode="joint",
                                 gate={"s": 1e-6, "phi": False}) for p in ("python", "compiled"))
    assert np.flatnonzero(ref.gated[:, 0]).tolist() == [10, 30] and not ref.gated[:, 1].any()
    assert fc.engine_rows == data[0].size
    _assert_runs_equal(ref, fast, 1e-10)


@pytest.mark.parametrize("alg", ALGORITHMS)
def test_per_row_R_in_the_compiled_run_equals_python(monkeypatch, crane_me, data, alg):
    t, u, y = data
    R_rows = np.full(y.shape, np.nan)               # NaN: the filter's own R
    R_rows[5:25, 0] = 0.02**2                       # a worse s sensor for a while
    R_rows[30:, 1] = np.linspace(1e-5, 1e-3, t.size - 30)
    runs = {}
    for path in ("python", "compiled"):
        monkeypatch.setenv("FMUKF_ENGINE", "on" if path == "compiled" else "off")
        f = make_filter(alg, crane_me, x0=X0, P0=[0.1] * 6, Q=Q, R=R)
        runs[path] = (f, run_filter(f, t, u, y, R=R_rows))
    (_, ref), (fc, fast) = runs["python"], runs["compiled"]
    assert fc.engine_rows == t.size
    _assert_runs_equal(ref, fast, 1e-12 if alg.startswith("ekf") else 1e-10)
    # the per-row R does change the run (against the constant R)
    monkeypatch.setenv("FMUKF_ENGINE", "on")
    plain = run_filter(make_filter(alg, crane_me, x0=X0, P0=[0.1] * 6, Q=Q, R=R), t, u, y)
    assert _rel(plain.stds, fast.stds) > 1e-3
    # a zero variance in row 12: rows before it compiled, then the Python path refuses it
    R_rows[12, 1] = 0.0
    errors = []
    for path in ("python", "compiled"):
        monkeypatch.setenv("FMUKF_ENGINE", "on" if path == "compiled" else "off")
        f = make_filter(alg, crane_me, x0=X0, P0=[0.1] * 6, Q=Q, R=R)
        with pytest.raises(ValueError) as info:
            run_filter(f, t, u, y, R=R_rows)
        errors.append((str(info.value), f.engine_rows))
    assert errors[0][0] == errors[1][0] and "t = 0.24" in errors[0][0]
    assert errors[1][1] == 12


@pytest.mark.parametrize("plant", ["no_directional", "directional_wrong"])
def test_core_uses_directional_derivatives_only_where_probed(monkeypatch, plant):
    # no_directional declares none; directional_wrong declares them but the load-time
    # probe finds them wrong: both get the core's finite-difference routes (here the EKF's
    # F by central differences, forced; by default forward ones, tests/test_engine_ekf_routes.py)
    fmu = build_test_fmu(plant, 2)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model = load_fmu_model(fmu, integrator="rk4", step=0.01, jacobian="central")
    try:
        assert not model.uses_directional_derivatives
        kernel = model.compiled_kernel()
        assert kernel.jacobian_route == 1 and kernel.output_route == 1
        t = np.arange(21) * 0.05
        y = np.column_stack([np.cos(t)] * model.ny)
        u = np.zeros((t.size, model.nu))
        out = {}
        for path in ("python", "compiled"):
            monkeypatch.setenv("FMUKF_ENGINE", "on" if path == "compiled" else "off")
            f = make_filter("ekf", model, x0=[1.0] + [0.0] * (model.nx - 1), P0=[0.1] * model.nx,
                            Q=[1e-6] * model.nx, R=[1e-2] * model.ny)
            out[path] = (f, run_filter(f, t, u if model.nu else None, y))
        assert out["compiled"][0].engine_rows == t.size
        _assert_runs_equal(out["python"][1], out["compiled"][1], 1e-12)
    finally:
        model.close()


def test_no_core_for_discrete_state_or_an_isolated_model(monkeypatch, crane_fmu2, crane_me):
    from fmukf.models.isolated import IsolatedModel

    monkeypatch.setenv("FMUKF_ENGINE", "on")
    assert crane_me.compiled_kernel() is not None and crane_me.compiled_refusal() is None
    assert not crane_me.has_discrete_state and crane_me._snapshot is None
    # an FMU with discrete state (the stick-slip oscillator's mode) runs on the core from
    # its reference FMU state (tests/test_engine_events.py)
    model = load_fmu_model(build_test_fmu("stick_slip", 2), integrator="rk4", step=0.01)
    try:
        assert model.has_discrete_state and model.compiled_kernel() is not None
    finally:
        model.close()
    # without a working FMU state the members cannot start from it: the Python path, and why
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model = load_fmu_model(build_test_fmu("no_fmu_state", 2), integrator="rk4", step=0.01)
    try:
        assert model.has_discrete_state and model.compiled_kernel() is None
        assert "no working FMU state" in model.compiled_refusal()
    finally:
        model.close()
    # an isolated model proxies a worker's model: no core in this process
    iso = load_fmu_model(crane_fmu2, isolate=True, integrator="rk4", step=0.005)
    try:
        assert isinstance(iso, IsolatedModel) and iso.compiled_kernel() is None
        f = make_filter("ukf", iso, x0=X0, P0=[0.1] * 6, Q=Q, R=R)
        f.predict([0.0], 0.0, 0.02)
        assert f._compiled() is None and f.engine_steps == 0
    finally:
        iso.close()


def test_core_writes_the_isolation_breadcrumb(monkeypatch, crane_me, data):
    from fmukf.isolation import breadcrumb

    monkeypatch.setenv("FMUKF_ENGINE", "on")
    # a fresh breadcrumb and instance: the process's table (127 FMU-function names) may be
    # full from the tests before, and a full table names any further call "?"
    monkeypatch.setattr(breadcrumb, "_current", breadcrumb.Breadcrumb())
    crane_me = load_fmu_model(crane_me.description.path, integrator="rk4", step=0.005)
    try:
        _check_breadcrumb(crane_me, data, breadcrumb)
    finally:
        crane_me.close()


def _check_breadcrumb(crane_me, data, breadcrumb):
    fmi = "fmi3" if crane_me.description.fmi_version.startswith("3") else "fmi2"
    der = "fmi3GetContinuousStateDerivatives" if fmi == "fmi3" else "fmi2GetDerivatives"
    get = "fmi3GetFloat64" if fmi == "fmi3" else "fmi2GetReal"
    f = make_filter("ukf", crane_me, x0=X0, P0=[0.1] * 6, Q=Q, R=R)
    crumb = crane_me._inst._crumb
    f.predict([1.0], 0.0, 0.02)
    assert f.engine_steps == 1
    last = crumb.read()       # RK4's last stage: derivatives at the step's end
    assert (last.fmu, last.function, last.time) == (crane_me.description.path.name,
                                                    f"{der} (compiled filter core)", 0.02)
    t, u, y = data
    run_filter(f, t[:5] + 0.02, u[:5], y[:5])
    last = crumb.read()       # the outputs at the last row's mean
    assert (last.function, last.time) == (f"{get} (compiled filter core)", t[4] + 0.02)
    assert crumb is breadcrumb.current()


def test_compiled_run_in_chunks_equals_one_call(monkeypatch, crane_me, data):
    # fe_run is called per RUN_CHUNK rows (Ctrl-C is checked between calls): a chunk
    # boundary at every 7th row changes nothing
    from fmukf.filters import compiled

    _, whole = _run(monkeypatch, "compiled", crane_me, "ukf", data)
    monkeypatch.setattr(compiled, "RUN_CHUNK", 7)
    f, chunked = _run(monkeypatch, "compiled", crane_me, "ukf", data)
    assert f.engine_rows == data[0].size
    assert np.array_equal(whole.means, chunked.means)
    assert np.array_equal(whole.covs, chunked.covs)
    assert np.array_equal(whole.log_likelihood, chunked.log_likelihood)


@pytest.mark.parametrize("alg", ALGORITHMS)
def test_single_compiled_updates_take_each_updates_own_R(monkeypatch, crane_me, data, alg):
    # Filter.update(..., R=...) on the compiled step: a full R, then another R for the
    # same measured set (no R block of the first may be reused), then the filter's own
    t, u, y = data
    Rs = [np.array([[4e-4, 1e-5], [1e-5, 1e-4]]), [1e-6, 9e-4], None]
    out = {}
    for path in ("python", "compiled"):
        monkeypatch.setenv("FMUKF_ENGINE", "on" if path == "compiled" else "off")
        f = make_filter(alg, crane_me, x0=X0, P0=[0.1] * 6, Q=Q, R=R)
        res = [f.update(y[0], u[0], t[0], Rs[0])]
        for k in (1, 2):
            res.append(f.step(t[k - 1], t[k], u[k - 1], y[k], u[k], Rs[k]))
        out[path] = (f, [(r.estimate.mean, r.estimate.cov, r.nis, r.log_likelihood)
                         for r in res])
    assert out["compiled"][0].engine_steps == 5 and out["python"][0].engine_steps == 0
    for a, b in zip(out["python"][1], out["compiled"][1]):
        for x, z in zip(a, b):
            assert _rel(x, z) < 1e-10


@pytest.mark.parametrize("plant", ["crane", "no_directional"])
def test_output_stds_in_the_core_equal_the_python_loop(monkeypatch, crane_fmu2, plant):
    # Estimator.run's output standard deviations sqrt(diag(H P H^T)), H = dh/dx at each
    # posterior mean: the core's loop (directional derivatives for the crane, central
    # differences for the FMU without them) against the Python loop over
    # model.output_jacobian, which the compiled run must not call row by row
    from fmukf.estimator import Estimator
    from fmukf.spec import FilterSpec

    path = crane_fmu2 if plant == "crane" else build_test_fmu("no_directional", 2)
    spec = FilterSpec.from_fmu(path, algorithm="ukf", sample_time=0.02, integrator="rk4",
                               step=0.005)
    model = load_fmu_model(path, integrator="rk4", step=0.005)
    try:
        est = Estimator(spec, model=model)
        t = np.arange(51) * 0.02
        data = {"time": t, **{n: np.sin(t) for n in est.input_names}}
        rng = np.random.default_rng(3)
        data.update({n: 0.01 * rng.normal(size=t.size) for n in est.output_names})
        calls = []
        jacobian = model.output_jacobian

        def counted(*args, **kwargs):
            calls.append(1)
            return jacobian(*args, **kwargs)

        monkeypatch.setattr(model, "output_jacobian", counted)
        out = {}
        for engine_on in ("off", "on"):
            monkeypatch.setenv("FMUKF_ENGINE", engine_on)
            calls.clear()
            out[engine_on] = (est.run(data).output_stds, len(calls))
        (ref, python_calls), (fast, compiled_calls) = out["off"], out["on"]
        assert python_calls >= t.size and compiled_calls < 5
        assert np.all(np.isfinite(ref)) and ref.shape == (t.size, len(est.output_names))
        # the same H either way; the sums H P H^T differ in their order (einsum) only
        assert np.max(np.abs(fast - ref) / ref) < 1e-12
    finally:
        model.close()
