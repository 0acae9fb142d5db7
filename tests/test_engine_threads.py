"""``threads = N`` (fmukf.engine.threads, threads.c): a batch's members on N FMU instances.

The reference is the same filter on one thread (``threads = 1``, the core's own path,
itself held to the Python path by tests/test_engine.py): every run on 2 and 3 threads
must equal it bit for bit (means, covariances, outputs, NIS, log-likelihoods), on the
crane (13 sigma points: chunks of 7 + 6 and 5 + 4 + 4) and on a 2-state oscillator
without directional derivatives (5 members, whose EKF takes its Jacobians by finite
differences of a batch: chunks of 3 + 2 and 2 + 2 + 1). Errors inside a batch surface
as one thread raises them; the plants threads do not apply to are refused with the
reason; the spec key and the command-line option are checked.
"""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from conftest import build_test_fmu
from fmukf.errors import FmukfError, SpecError
from fmukf.filters import make_filter, run_filter
from fmukf.fmu.selection import check_parameters
from fmukf.models import load_fmu_model
from test_engine import Q, R, X0, crane_push_data

ALGORITHMS = ("ukf", "ukf-sr", "ekf", "ekf-sr")


def _fields(run):
    return (run.means, run.covs, run.outputs, run.innovations, run.nis, run.log_likelihoods,
            run.stds)


def _assert_same(a, b):
    for x, y in zip(_fields(a), _fields(b)):
        np.testing.assert_array_equal(x, y)


@pytest.fixture(scope="module", params=[2, 3], ids=["fmi2", "fmi3"])
def crane(request, crane_fmu2, crane_fmu3):
    fmu = crane_fmu2 if request.param == 2 else crane_fmu3
    model = load_fmu_model(fmu, integrator="rk4", step=0.005)
    yield model, crane_push_data(fmu)
    model.close()


def _crane_run(model, data, alg, threads):
    calls = model.n_fmu_calls
    f = make_filter(alg, model, x0=X0, P0=[0.1] * 6, Q=Q, R=R, threads=threads)
    run = run_filter(f, *data)
    assert f.engine_steps == 2 * data[0].size - 1 and run.path == "compiled core"
    assert model.compiled_kernel().threads == threads
    return run, model.n_fmu_calls - calls


@pytest.mark.parametrize("alg", ALGORITHMS)
def test_crane_on_2_and_3_threads_equals_one_bit_for_bit(crane, alg):
    model, data = crane
    one, calls_one = _crane_run(model, data, alg, 1)
    for n in (2, 3):
        run, calls = _crane_run(model, data, alg, n)
        _assert_same(one, run)
        if alg.startswith("ukf"):  # each worker sets the inputs on its own instance
            assert calls > calls_one
    again, _ = _crane_run(model, data, alg, 1)   # back to one thread
    _assert_same(one, again)


def _oscillator_data():
    t = np.arange(41) * 0.05
    u = np.sin(t)[:, None]
    y = np.cos(2.0 * t)[:, None] + np.random.default_rng(2).normal(0.0, 0.01, (t.size, 1))
    y[5] = np.nan
    return t, u, y


@pytest.mark.parametrize("alg", ALGORITHMS)
def test_finite_difference_batches_on_an_odd_number_of_members(alg):
    model = load_fmu_model(build_test_fmu("no_directional", 2), integrator="rk4", step=0.01,
                           jacobian="central")   # the EKF's F from 2 nx + 1 = 5 members
    data = _oscillator_data()
    try:
        assert model.compiled_kernel().jacobian_route == 1   # the EKF's F from a batch
        runs = {}
        for n in (1, 2, 3):
            f = make_filter(alg, model, x0=[0.8, 0.1], P0=[0.1, 0.1], Q=[1e-6, 1e-4], R=[1e-4],
                            threads=n)
            runs[n] = run_filter(f, *data)
            assert f.engine_steps == 2 * data[0].size - 1
        _assert_same(runs[1], runs[2])
        _assert_same(runs[1], runs[3])
        extra = [inst for inst, _ in model.compiled_kernel()._keep["thread_instances"]]
        assert len(extra) == 2 and all(inst._component is not None for inst in extra)
    finally:
        model.close()
    assert all(inst._component is None for inst in extra)   # freed with the model


def _nan_model(**window):
    """The oscillator whose der(v) is NaN from ``nan_start`` on (``nan_in = 2``)."""
    params = {"nan_in": 2.0, **window} if window else None
    return load_fmu_model(build_test_fmu("non_finite", 2), integrator="rk4", step=0.01,
                          parameters=params)


def _error_of(model, threads):
    data = _oscillator_data()
    f = make_filter("ukf", model, x0=[0.8, 0.1], P0=[0.1, 0.1], Q=[1e-6, 1e-4], R=[1e-4],
                    threads=threads)
    with pytest.raises(FmukfError) as info:
        run_filter(f, *data)
    e = info.value
    return type(e), str(e), getattr(e, "member", None), getattr(e, "time", None)


def test_an_fmi_failure_in_a_batch_is_the_one_thread_error():
    errors = {}
    for n in (1, 2, 3):
        model = _nan_model(nan_start=0.32)
        try:
            errors[n] = _error_of(model, n)
        finally:
            model.close()
    assert errors[1][2] is not None and "0.32" in errors[1][1]
    assert errors[2] == errors[1] and errors[3] == errors[1]


def test_a_failure_on_a_worker_instance_alone_reruns_the_batch_on_the_model_instance():
    # the worker instance loaded with the NaN window, the model's own without: its chunk
    # (one member of 5 at least, however the measured speeds split them) fails, the batch
    # reruns on the model's instance, and the run is the one-thread run
    model = _nan_model()
    data = _oscillator_data()
    opts = dict(x0=[0.8, 0.1], P0=[0.1, 0.1], Q=[1e-6, 1e-4], R=[1e-4])
    try:
        one = run_filter(make_filter("ukf", model, threads=1, **opts), *data)
        calls = model.n_fmu_calls
        own = model._overrides
        model._overrides = check_parameters(model.description,
                                            {"nan_in": 2.0, "nan_start": 0.5})
        try:
            f = make_filter("ukf", model, threads=2, **opts)
        finally:
            model._overrides = own
        two = run_filter(f, *data)
        # the worker fails from 0.5 s on (it has a member whatever the split), so without
        # the rerun a step would go to the Python path or keep a NaN
        assert f.engine_rows == data[0].size   # every row in the core's loop, none handed
        assert f.engine_steps == 2 * data[0].size - 1   # back, not even to single steps
        _assert_same(one, two)
        assert model.n_fmu_calls > calls
    finally:
        model.close()


# ---- each factor made while its members run (fe_threads_factored) ----------------------
# On a pool the dense UKF factors each covariance at the next step, while the members of
# the columns already made are on their way: a posterior that is not positive definite is
# found at the next row's predict (or at the end of the call), which undoes its row, so
# that the Python path redoes it as on one thread.
def _ill_posterior_run(threads, samples=None, **opts):
    """No measurement before row 5, then R = 1e-12 against P = 1e10: the posterior at
    t = 0.35 (row 7) is not positive definite in floating point."""
    t, u, y = _oscillator_data()
    y = y.copy()
    y[:5] = np.nan
    model = load_fmu_model(build_test_fmu("no_directional", 2), integrator="rk4", step=0.01)
    try:
        f = make_filter("ukf", model, x0=[0.8, 0.1], P0=[1e10, 1e10], Q=[0.0, 0.0], R=[1e-12],
                        threads=threads, **opts)
        try:
            run = run_filter(f, t[:samples], u[:samples], y[:samples])
        except FmukfError as e:
            return str(e)
        assert run.path == "compiled core"
        return run, f.engine_steps
    finally:
        model.close()


def test_a_posterior_not_positive_definite_fails_its_row_as_on_one_thread():
    said = _ill_posterior_run(1)
    assert said.startswith("ukf update at t = 0.35000000000000003: posterior covariance is "
                           "not positive definite")
    assert _ill_posterior_run(2) == said and _ill_posterior_run(3) == said
    for samples in (None, 8, 9):   # the failing row inside the call, last, one before last
        (one, steps), _ = _ill_posterior_run(1, samples, repair="clip"), None
        for n in (2, 3):
            run, steps_n = _ill_posterior_run(n, samples, repair="clip")
            _assert_same(one, run)
            assert steps_n == steps   # the same rows redone on the Python path


def _gated_data():
    rng = np.random.default_rng(1)
    t = np.arange(0.0, 10.0, 0.05)
    y = (np.cos(2 * t) * np.exp(-0.2 * t) + rng.normal(0.0, 0.5, t.size))[:, None]
    return t, np.zeros((t.size, 1)), y


def test_gated_runs_in_chunks_and_online_steps_equal_one_thread():
    """The gate's recovery rule (tests/test_filters_gate_recovery.py's oscillator) across
    the calls of a pass in chunks of 7 rows, and one row per call by Filter.step."""
    import warnings

    from fmukf.filters.run import FilterPass

    t, u, y = _gated_data()
    model = load_fmu_model(build_test_fmu("non_finite", 2), integrator="rk4", step=0.01)
    opts = dict(x0=[1.0, 0.0], P0=np.eye(2) * 1e-4, Q=np.eye(2) * 1e-8, R=[[1e-3]],
                gate_limit=10)
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            one = run_filter(make_filter("ukf", model, threads=1, **opts), t, u, y)
            flow = FilterPass(make_filter("ukf", model, threads=2, **opts))
            chunks = [flow.run(t[a:a + 7], u[a:a + 7], y[a:a + 7]) for a in range(0, t.size, 7)]
        said = [str(w.message) for w in caught]
        assert one.gated.sum() > 10 and any("10 samples in a row" in s for s in said)
        assert said[:len(said) // 2] == said[len(said) // 2:]
        for field in ("means", "covs", "gated", "nis", "log_likelihoods"):
            np.testing.assert_array_equal(
                getattr(one, field), np.concatenate([getattr(c, field) for c in chunks]))
        online = {}
        for n in (1, 2):
            f = make_filter("ukf", model, threads=n, gate=False, **opts)
            f.update(y[0], u[0], t[0])
            online[n] = []
            for k in range(1, 40):
                r = f.step(t[k - 1], t[k], u[k - 1], y[k], u[k])
                online[n].append(np.concatenate([f.mean, f.cov.ravel(), r.innovation]))
        np.testing.assert_array_equal(np.array(online[1]), np.array(online[2]))
    finally:
        model.close()


# ---- refusals ---------------------------------------------------------------------------
def _refusal(model, x0, P0, Q, R, n=2):
    with pytest.raises(ValueError) as info:
        make_filter("ukf", model, x0=x0, P0=P0, Q=Q, R=R, threads=n)
    text = str(info.value)
    assert "\n" not in text and text.startswith(f"threads = {n} needs")
    return text


def test_refused_for_a_plant_with_events():
    model = load_fmu_model(build_test_fmu("bouncing_ball", 2), integrator="rk4", step=0.01)
    try:
        n = model.nx
        text = _refusal(model, model.initial_state, [0.1] * n, [1e-6] * n, [1e-4] * model.ny)
        assert "events or discrete state" in text and "reference FMU state" in text
    finally:
        model.close()


def test_refused_for_an_fmu_instantiated_only_once_per_process(crane_fmu2):
    from dataclasses import replace

    from fmukf.fmu.description import read_description

    d = read_description(crane_fmu2)
    caps = replace(d.me_capabilities, can_be_instantiated_only_once_per_process=True)
    object.__setattr__(d, "me_capabilities", caps)
    model = load_fmu_model(d, integrator="rk4", step=0.005)
    try:
        text = _refusal(model, X0, [0.1] * 6, Q, R, n=3)
        assert "canBeInstantiatedOnlyOncePerProcess" in text and "3 instances" in text
    finally:
        model.close()


def test_refused_where_the_compiled_core_does_not_run(monkeypatch, crane_fmu2):
    monkeypatch.setenv("FMUKF_ENGINE", "off")
    model = load_fmu_model(crane_fmu2, integrator="rk4", step=0.005)
    try:
        text = _refusal(model, X0, [0.1] * 6, Q, R)
        assert "compiled core" in text and "FMUKF_ENGINE=off" in text
        make_filter("ukf", model, x0=X0, P0=[0.1] * 6, Q=Q, R=R, threads=1)   # always fine
    finally:
        model.close()


def test_refused_for_estimated_parameters():
    from fmukf.models.parameters import ParameterAugmentedModel, ParameterTransform

    base = load_fmu_model(build_test_fmu("gain_tunable", 2), integrator="rk4", step=0.1)
    model = ParameterAugmentedModel(base, ["b"], [ParameterTransform()])
    try:
        text = _refusal(model, [0.0, 0.0], [0.1, 0.1], [1e-6, 1e-6], [1e-4])
        assert "estimated parameters" in text
    finally:
        base.close()


@pytest.mark.parametrize("bad", [0, -1, 1.5, True, "2", None])
def test_a_bad_thread_count_is_one_line(crane, bad):
    model, _ = crane
    with pytest.raises(ValueError) as info:
        make_filter("ukf", model, x0=X0, P0=[0.1] * 6, Q=Q, R=R, threads=bad)
    assert str(info.value).startswith("threads must be a whole number >= 1")
    assert "\n" not in str(info.value)


# ---- the spec key and the command-line option --------------------------------------------
def _spec_text(fmu, threads_line: str) -> str:
    states = ["prismatic.s", "prismatic.v", "rev.phi", "rev.w", "revolute2.phi", "revolute2.w"]
    lines = [f'[fmu]\npath = "{fmu.as_posix()}"\n', "[filter]", 'algorithm = "ukf"',
             "sample_time = 0.02", threads_line, "", "[integrator]", 'method = "rk4"',
             "step = 0.005", ""]
    for name, x0, q in zip(states, X0, Q):
        lines += [f'[states."{name}"]', f"init = {float(x0)!r}", "P0 = 0.1", f"Q = {float(q)!r}", ""]
    for name in ("s", "phi"):
        lines += [f'[outputs."{name}"]', "R = 2.5e-5", ""]
    lines += ['[inputs."u"]', 'column = "u"', ""]
    return "\n".join(lines)


@pytest.mark.parametrize("value, why", [("0", "got 0"), ('"2"', "got '2'"),
                                        ("1.5", "got 1.5"), ("true", "got true")])
def test_the_spec_key_is_checked_in_one_line(tmp_path, crane_fmu2, value, why):
    from fmukf.spec import FilterSpec

    path = tmp_path / "f.toml"
    path.write_text(_spec_text(crane_fmu2, f"threads = {value}"))
    with pytest.raises(SpecError) as info:
        FilterSpec.load(path)
    text = str(info.value)
    assert "\n" not in text and "threads" in text and "whole number >= 1" in text
    assert why in text.lower()


def test_the_spec_key_runs_the_estimator_on_threads(tmp_path, crane_fmu2):
    from fmukf.estimator import Estimator
    from fmukf.spec import FilterSpec

    t, u, y = crane_push_data(crane_fmu2)
    data = {"time": t, "u": u[:, 0], "s": y[:, 0], "phi": y[:, 1]}
    runs = {}
    for n in (1, 2):
        path = tmp_path / f"t{n}.toml"
        path.write_text(_spec_text(crane_fmu2, f"threads = {n}"))
        spec = FilterSpec.load(path)
        assert spec.threads == n
        spec.save(tmp_path / f"again{n}.toml")
        assert FilterSpec.load(tmp_path / f"again{n}.toml").threads == n
        est = Estimator(spec)
        runs[n] = est.run(data)
        assert est.model.compiled_kernel().threads == n
        est.model.close()
    one, two = runs[1].to_table(), runs[2].to_table()
    assert list(one) == list(two) and len(one) > 10
    for name in one:
        np.testing.assert_array_equal(np.asarray(one[name]), np.asarray(two[name]))


def test_the_spec_key_refused_names_the_key():
    from dataclasses import replace

    from fmukf.estimator import Estimator
    from fmukf.spec import FilterSpec

    spec = replace(FilterSpec.from_fmu(build_test_fmu("bouncing_ball", 2)), threads=2)
    est = Estimator(spec)
    try:
        with pytest.raises(SpecError) as info:
            est.new_filter()
        text = str(info.value)
        assert "[filter] threads: threads = 2 needs a plant without events" in text
        assert "\n" not in text
    finally:
        est.model.close()


def _cli(*args, cwd):
    return subprocess.run([sys.executable, "-m", "fmukf", *map(str, args)], cwd=cwd,
                          capture_output=True, text=True, timeout=300)


def test_the_command_line_option(tmp_path, crane_fmu2):
    from fmukf.io import write_csv

    t, u, y = crane_push_data(crane_fmu2)
    y[7, 1] = 0.0   # no gaps in the CSV
    write_csv(tmp_path / "meas.csv", {"time": t, "u": u[:, 0], "s": y[:, 0], "phi": y[:, 1]})
    (tmp_path / "f.toml").write_text(_spec_text(crane_fmu2, ""))
    bad = _cli("run", "f.toml", "meas.csv", "-o", "x.csv", "--threads", "0", cwd=tmp_path)
    assert bad.returncode == 2 and "--threads" in bad.stderr and "must be >= 1" in bad.stderr
    assert len(bad.stderr.strip().splitlines()) == 1 and not (tmp_path / "x.csv").exists()
    outs = {}
    for n in (1, 2):
        proc = _cli("run", "f.toml", "meas.csv", "-o", f"est{n}.csv", "--threads", n,
                    cwd=tmp_path)
        assert proc.returncode == 0, proc.stderr
        outs[n] = (tmp_path / f"est{n}.csv").read_bytes()
    assert outs[1] == outs[2]
    fleet = _cli("run", "f.toml", "meas.csv", "meas.csv", "-o", "outdir", "--threads", 2,
                 cwd=tmp_path)
    assert fleet.returncode == 2 and "--threads 2: a fleet" in fleet.stderr
