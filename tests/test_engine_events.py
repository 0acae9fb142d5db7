"""The compiled core on FMUs with events, against the Python path (the reference).

Each plant runs every filter twice, with ``FMUKF_ENGINE=off`` and on the core: the
estimates agree relative to each state's largest sd over the run (UKFs 1e-9; EKFs,
whose Jacobians here are central differences of the whole step on both paths,
1e-10 except the SR-EKF, see below), the innovation gate marks the same samples,
and the core ran the steps without an event itself (``path`` says so), handing back
to the Python path only the samples whose interval holds an event.

A central-difference Jacobian turns a one-ulp difference in the mean (LAPACK's QR
against the core's) into about ``eps |x| / h_fd ~ 1e-8`` of ``F``; over a run of
the SR-EKF that reaches about 1e-10 of the sd, so it is held to 3e-10.
"""

import warnings
import zipfile

import numpy as np
import pytest

from conftest import build_test_fmu
from fmukf.filters import make_filter, run_filter
from fmukf.models import load_fmu_model

ALGORITHMS = ("ukf", "ukf-sr", "ekf", "ekf-sr")
TOL = {"ukf": 1e-9, "ukf-sr": 1e-9, "ekf": 1e-10, "ekf-sr": 3e-10}


def _om_shaped(fmi_version: int, tmp_path_factory) -> str:
    """om_shaped as OpenModelica writes it: FMI 2 without completedIntegratorStepNotNeeded
    (default false: the call is needed), FMI 3 with needsCompletedIntegratorStep="true"."""
    path = build_test_fmu("om_shaped", fmi_version)
    if fmi_version == 3:
        return path
    dst = tmp_path_factory.mktemp("om") / path.name
    with zipfile.ZipFile(path) as zin, zipfile.ZipFile(dst, "w") as zout:
        for item in zin.infolist():
            data = zin.read(item)
            if item.filename == "modelDescription.xml":
                text = data.decode()
                attribute = ' completedIntegratorStepNotNeeded="false"'
                assert attribute in text
                data = text.replace(attribute, "", 1).encode()
            zout.writestr(item, data)
    return dst


# plant: (step, sample interval, samples, measurement sd)
PLANTS = {
    "om_shaped": (0.005, 0.02, 101, 0.01),
    "bouncing_ball": (0.005, 0.1, 45, 0.01),
    "stick_slip": (0.01, 0.05, 81, 0.01),
    "time_event": (0.005, 0.02, 51, 0.01),
}


@pytest.fixture(scope="module", params=[(n, v) for n in PLANTS for v in (2, 3)],
                ids=[f"{n}-fmi{v}" for n in PLANTS for v in (2, 3)])
def plant(request, tmp_path_factory):
    """(fmu, step, times, inputs, measurements) of a simulated run with noise."""
    name, version = request.param
    fmu = _om_shaped(version, tmp_path_factory) if name == "om_shaped" \
        else build_test_fmu(name, version)
    step, dt, K, sd = PLANTS[name]
    model = load_fmu_model(fmu, integrator="rk4", step=step)
    t = np.arange(K) * dt
    U = 3.0 * np.sin(2.0 * t)[:, None] * np.ones((1, model.nu))
    x, Y = model.initial_state.copy(), []
    rng = np.random.default_rng(3)
    for k in range(K):
        if k:
            x = model.advance(x, U[k - 1], t[k - 1], t[k])
        Y.append(model.output(x, U[k], t[k]) + rng.normal(0.0, sd, model.ny))
    model.close()
    Y = np.array(Y)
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
    if name == "om_shaped":   # indicators never cross: every step on the core
        assert fast.path_reason is None
    elif name == "bouncing_ball":   # the samples holding a bounce went to the Python path
        assert "ran on the Python path" in fast.path_reason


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
