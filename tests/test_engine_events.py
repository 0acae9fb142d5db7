"""The compiled core on FMUs with events, against the Python path (the reference).

Each plant runs every filter twice, with ``FMUKF_ENGINE=off`` and on the core: the
estimates agree relative to each state's largest sd over the run (UKFs 1e-9; EKFs,
whose Jacobians here are central differences of the whole step on both paths,
1e-10 except the SR-EKF, see below), the innovation gate marks the same samples,
and the core ran every sample itself, those holding state, time and step events too
(``path`` says so, with no reason). The event protocol itself (location, event mode,
the reference state) is compared member by member: the core's ``follow`` against the
model's ``advance``, bit for bit, with the same event times. Within a run the core's
follow reuses the batch's propagation of the mean (one restore fewer per predict).

A central-difference Jacobian turns a one-ulp difference in the mean (LAPACK's QR
against the core's) into about ``eps |x| / h_fd ~ 1e-8`` of ``F``; over a run of
the SR-EKF that reaches about 1e-10 of the sd, so it is held to 3e-10.
"""

import warnings

import numpy as np
import pytest

from conftest import build_test_fmu, noisy_outputs, om_shaped_fmu
from fmukf.errors import FMUError
from fmukf.filters import make_filter, run_filter
from fmukf.models import load_fmu_model

ALGORITHMS = ("ukf", "ukf-sr", "ekf", "ekf-sr")
TOL = {"ukf": 1e-9, "ukf-sr": 1e-9, "ekf": 1e-10, "ekf-sr": 3e-10}


# plant: (step, sample interval, samples, measurement sd)
PLANTS = {
    "om_shaped": (0.005, 0.02, 101, 0.01),
    "bouncing_ball": (0.005, 0.1, 45, 0.01),
    "stick_slip": (0.01, 0.05, 81, 0.01),
    "time_event": (0.005, 0.02, 51, 0.01),
    "kicked_ball": (0.005, 0.1, 30, 0.01),
}


@pytest.fixture(scope="module", params=[(n, v) for n in PLANTS for v in (2, 3)],
                ids=[f"{n}-fmi{v}" for n in PLANTS for v in (2, 3)])
def plant(request, tmp_path_factory):
    """(fmu, step, times, inputs, measurements) of a simulated run with noise."""
    name, version = request.param
    fmu = om_shaped_fmu(version, tmp_path_factory.mktemp("om")) if name == "om_shaped" \
        else build_test_fmu(name, version)
    step, dt, K, sd = PLANTS[name]
    model = load_fmu_model(fmu, integrator="rk4", step=step)
    t = np.arange(K) * dt
    U = 3.0 * np.sin(2.0 * t)[:, None] * np.ones((1, model.nu))
    Y = noisy_outputs(model, t, U, sd)
    model.close()
    Y[5] = 50.0   # an outlier for the innovation gate
    return name, fmu, step, t, U, Y, sd


def _run(monkeypatch, path, fmu, step, alg, t, U, Y, sd):
    monkeypatch.setenv("FMUKF_ENGINE", path)
    model = load_fmu_model(fmu, integrator="rk4", step=step)
    try:
        f = make_filter(alg, model, x0=model.initial_state + 0.01, P0=[0.01] * model.nx,
                        Q=[1e-6] * model.nx, R=[sd**2] * model.ny, gate=0.999,
                        gate_limit=10**6)   # gate nearly every sample, never recover
        return run_filter(f, t, U, Y), model.has_events
    finally:
        model.close()


@pytest.mark.parametrize("name", ["om_shaped", "stick_slip"])
def test_core_follow_takes_the_state_its_batch_left_after_the_mean(monkeypatch, name,
                                                                     tmp_path):
    """The reference FMU state is restored once per member on both paths; the Python
    path's follow restores it once more per predict and propagates the mean again, while
    the core's follow takes the FMU state the batch left after its first member, the
    mean (run last); the results stay those of the Python path."""
    fmu = om_shaped_fmu(2, tmp_path) if name == "om_shaped" else build_test_fmu(name, 2)
    step, dt, K, sd = PLANTS[name]
    K = 31
    model = load_fmu_model(fmu, integrator="rk4", step=step)
    t = np.arange(K) * dt
    U = 3.0 * np.sin(2.0 * t)[:, None] * np.ones((1, model.nu))
    Y = noisy_outputs(model, t, U, sd)
    model.close()
    for alg in ("ukf", "ekf"):
        runs = {}
        for path in ("off", "on"):
            monkeypatch.setenv("FMUKF_ENGINE", path)
            model = load_fmu_model(fmu, integrator="rk4", step=step)
            f = make_filter(alg, model, x0=model.initial_state + 0.01, P0=[0.01] * model.nx,
                            Q=[1e-6] * model.nx, R=[sd**2] * model.ny)
            runs[path] = run_filter(f, t, U, Y), model.n_state_restores
            model.close()
        (ref, ref_restores), (fast, fast_restores) = runs["off"], runs["on"]
        assert fast.path == "compiled core" and fast.path_reason is None
        assert ref_restores - fast_restores == K - 1, (alg, ref_restores, fast_restores)
        # (held to TOL by the test below, which runs the same core on every plant)
        assert np.max(np.abs(ref.means - fast.means) / np.max(ref.stds, axis=0)) <= 1e-8


@pytest.mark.parametrize("alg", ALGORITHMS)
def test_core_equals_the_python_path_on_event_plants(monkeypatch, plant, alg):
    name, fmu, step, t, U, Y, sd = plant
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ref, events = _run(monkeypatch, "off", fmu, step, alg, t, U, Y, sd)
        fast, _ = _run(monkeypatch, "on", fmu, step, alg, t, U, Y, sd)
    assert events
    assert ref.path == "python" and "FMUKF_ENGINE=off" in ref.path_reason
    assert fast.path == "compiled core"
    scale = np.max(ref.stds, axis=0)
    err = np.max(np.abs(ref.means - fast.means) / scale)
    assert err <= TOL[alg], err
    err_sd = np.max(np.abs(ref.stds - fast.stds) / scale)
    assert err_sd <= TOL[alg], err_sd
    assert np.array_equal(ref.gated, fast.gated) and ref.gated[5].all()
    assert fast.path_reason is None   # every sample on the core, those holding events too


def test_the_ball_bounces_several_times_and_twice_in_one_interval(plant):
    """The bouncing-ball run holds several bounces, two of them in one sample interval
    (so the test above covers it): from h0 = 1 m at rest the k-th impact is at
    t_k = sqrt(2 h0 / g) (1 + 2 (e + ... + e^(k-1)))."""
    name, fmu, step, t, U, Y, sd = plant
    if name != "bouncing_ball":
        pytest.skip("bouncing ball only")
    g, e = 9.81, 0.8
    t1 = np.sqrt(2.0 / g)
    impacts = [t1 * (1 + 2 * sum(e**j for j in range(1, k))) for k in range(1, 40)]
    impacts = [ti for ti in impacts if ti < t[-1]]
    assert len(impacts) >= 5
    bins = np.searchsorted(t, impacts)
    assert np.any(np.bincount(bins) >= 2)


def test_a_long_python_path_run_warns_once_with_the_reason(monkeypatch):
    from fmukf.filters import run as run_module

    monkeypatch.setattr(run_module, "_WARNED", set())
    monkeypatch.setenv("FMUKF_ENGINE", "off")
    model = load_fmu_model(build_test_fmu("plain_pendulum", 2), integrator="euler", step=0.01)
    try:
        t = np.arange(run_module.PYTHON_PATH_WARN_SAMPLES + 1) * 0.01
        Y = np.full((t.size, 1), np.nan)
        for expected in (1, 0):   # once per reason
            f = make_filter("ekf", model, x0=model.initial_state, P0=[0.01] * 2,
                            Q=[1e-6] * 2, R=[1e-4])
            with warnings.catch_warnings(record=True) as caught:
                warnings.simplefilter("always")
                res = run_filter(f, t, None, Y)
            got = [w for w in caught if issubclass(w.category, run_module.PythonPathWarning)]
            assert len(got) == expected
            assert res.path == "python" and res.path_reason == (
                "the compiled core is turned off (FMUKF_ENGINE=off)")
            if expected:
                assert res.path_reason in str(got[0].message)
        # a short run does not warn; the core's runs say no reason
        monkeypatch.setattr(run_module, "_WARNED", set())
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            run_filter(make_filter("ekf", model, x0=model.initial_state, P0=[0.01] * 2,
                                   Q=[1e-6] * 2, R=[1e-4]), t[:50], None, Y[:50])
        assert not [w for w in caught if issubclass(w.category, run_module.PythonPathWarning)]
        monkeypatch.setenv("FMUKF_ENGINE", "on")
        fast = run_filter(make_filter("ekf", model, x0=model.initial_state, P0=[0.01] * 2,
                                      Q=[1e-6] * 2, R=[1e-4]), t, None, Y)
        assert fast.path == "compiled core" and fast.path_reason is None
    finally:
        model.close()


@pytest.mark.parametrize("name", ["bouncing_ball", "kicked_ball", "time_event", "stick_slip"])
@pytest.mark.parametrize("fmi_version", [2, 3])
def test_core_follow_equals_advance_bit_for_bit(name, fmi_version):
    """The reference state along a trajectory: FmuMEModel.advance (Python: integrate,
    locate by scipy's brentq, event mode) against the core's fe_follow on a twin instance,
    over intervals holding state events, two of them at times, and a time event."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ref = load_fmu_model(build_test_fmu(name, fmi_version), integrator="rk4", step=0.005)
        twin = load_fmu_model(build_test_fmu(name, fmi_version), integrator="rk4", step=0.005)
    try:
        kernel = twin.compiled_kernel()
        assert kernel is not None
        x = ref.initial_state.copy()
        events = []
        for i in range(40):
            t0, t1 = i * 0.1, (i + 1) * 0.1
            u = np.full(ref.nu, 0.3 * np.sin(i))
            x1 = ref.advance(x, u, t0, t1)
            assert kernel.follow(x, u, t0, t1)
            assert np.array_equal(kernel._keep["follow_x1"][:ref.nx], x1), i
            assert twin.last_event_times == ref.last_event_times, i
            events += ref.last_event_times
            x = x1
        assert np.array_equal(twin.output(x, np.zeros(ref.nu), 4.0),
                              ref.output(x, np.zeros(ref.nu), 4.0))
    finally:
        ref.close()
        twin.close()
    if name in ("bouncing_ball", "kicked_ball"):
        assert len(events) >= 8
    if name == "kicked_ball":
        assert 0.73 in events   # the time event, between the 0.1 s samples
    if name == "time_event":
        assert events == [0.35]


def test_the_core_names_what_it_leaves_to_the_python_path():
    """With max_events = 3 the bouncing ball's interval [1, 2] s, which holds two bounces
    (two events each: the impact and the one right after its re-initialization), is left
    to the Python path, which raises for it; the core says it was the number of events.
    [0, 1] s, one bounce, runs on both alike."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ref = load_fmu_model(build_test_fmu("bouncing_ball", 2), integrator="rk4", step=0.005)
        twin = load_fmu_model(build_test_fmu("bouncing_ball", 2), integrator="rk4", step=0.005)
    ref.max_events = twin.max_events = 3   # FmuMEModel's guard (the core's is read from it)
    try:
        kernel = twin.compiled_kernel()
        x = ref.initial_state.copy()
        u = np.zeros(ref.nu)
        x1 = ref.advance(x, u, 0.0, 1.0)
        assert len(ref.last_event_times) == 2
        assert kernel.follow(x, u, 0.0, 1.0) and kernel.event_cause is None
        assert np.array_equal(kernel._keep["follow_x1"][:ref.nx], x1)
        with pytest.raises(FMUError, match="more than 3 events"):
            ref.advance(x1, u, 1.0, 2.0)
        assert not kernel.follow(x1, u, 1.0, 2.0)
        assert kernel.event_cause == "more events in one step than max_events allows"
    finally:
        ref.close()
        twin.close()


def test_brent_root_finder_equals_scipy_brentq():
    """fe_brentq (brent.c) against scipy.optimize.brentq on random brackets of smooth
    functions with one sign change: the same root to the last bit."""
    import ctypes

    from scipy.optimize import brentq

    from fmukf import engine

    lib = engine.library()
    fn_type = ctypes.CFUNCTYPE(ctypes.c_int, ctypes.c_void_p, ctypes.c_double,
                               ctypes.POINTER(ctypes.c_double))
    lib.fe_brentq.argtypes = [fn_type, ctypes.c_void_p, ctypes.c_double, ctypes.c_double,
                              ctypes.c_double, ctypes.c_double, ctypes.c_int,
                              ctypes.POINTER(ctypes.c_double)]
    lib.fe_brentq.restype = ctypes.c_int
    rng = np.random.default_rng(7)
    eps4 = 4 * np.finfo(float).eps
    compared = 0
    for _ in range(400):
        c, shift = rng.normal(size=2), rng.uniform(0.1, 0.9)
        kind = rng.integers(3)
        if kind == 0:
            def f(x, c=c, shift=shift):
                return c[0] * (x - shift) + c[1] * (x - shift) ** 3
        elif kind == 1:
            def f(x, c=c, shift=shift):
                return np.sin(5 * c[0] * (x - shift)) + 0.1 * (x - shift)
        else:
            def f(x, c=c, shift=shift):
                return 1.0 - 4.905 * x * x * (abs(c[0]) + 1.1) + c[1] * 1e-3 * x
        if np.sign(f(0.0)) == np.sign(f(1.0)):
            continue
        expected = brentq(f, 0.0, 1.0, xtol=1e-13, rtol=eps4)
        root = ctypes.c_double()
        callback = fn_type(lambda ctx, x, out, f=f: (out.__setitem__(0, float(f(x))), 0)[1])
        assert lib.fe_brentq(callback, None, 0.0, 1.0, 1e-13, eps4, 100,
                             ctypes.byref(root)) == 0
        assert root.value == expected
        compared += 1
    assert compared > 200


def test_estimated_parameter_on_a_plant_with_state_and_time_events(monkeypatch):
    """The kicked ball (bounces and a kick at 0.73 s, between samples) with its tunable
    restitution e estimated from a start of 0.6 (truth 0.8): the core runs every sample
    and equals the Python path, and the estimate moves to the truth."""
    from fmukf.models.parameters import ParameterAugmentedModel, ParameterTransform

    fmu = build_test_fmu("kicked_ball", 3)
    t = np.arange(31) * 0.1
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        truth = load_fmu_model(fmu, integrator="rk4", step=0.005)
    Y = noisy_outputs(truth, t, np.zeros((t.size, 0)), 0.01, seed=5)
    truth.close()
    out = {}
    for path in ("off", "on"):
        monkeypatch.setenv("FMUKF_ENGINE", path)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            base = load_fmu_model(fmu, integrator="rk4", step=0.005)
        model = ParameterAugmentedModel(base, ["e"], [ParameterTransform(0.0, 1.0)])
        with model:
            z0 = model.unconstrained([0.6])[0]
            f = make_filter("ukf", model, x0=[1.0, 0.0, z0], P0=[1e-4, 1e-4, 1.0],
                            Q=[1e-6, 1e-6, 1e-6], R=[1e-4])
            run = run_filter(f, t, None, Y)
            out[path] = (run, f.engine_steps, model.physical(run.means[-1, 2:])[0])
    (ref, steps_ref, e_ref), (fast, steps_fast, e_fast) = out["off"], out["on"]
    assert steps_ref == 0 and steps_fast == 2 * (t.size - 1) + 1
    assert fast.path == "compiled core" and fast.path_reason is None
    scale = np.max(ref.stds, axis=0)
    assert np.max(np.abs(ref.means - fast.means) / scale) <= 1e-9
    assert np.max(np.abs(ref.stds - fast.stds) / scale) <= 1e-9
    assert abs(e_fast - 0.8) < 0.05 and abs(e_ref - e_fast) < 1e-9
