"""The online step on the compiled core (fmukf.filters.online_step) against its references.

``Filter.step``, ``Filter.predict`` + ``Filter.update`` run one core call each; their
results must equal ``run_filter``'s rows (the core's whole-run loop) bit for bit and the
Python path (``FMUKF_ENGINE=off``) to rounding, gate marks and unmeasured outputs
included; the results stay immutable, and bad input is refused as on the Python path.
"""

import dataclasses

import numpy as np
import pytest

from fmukf.filters import make_filter, run_filter

ALGORITHMS = ("ukf", "ukf-sr", "ekf", "ekf-sr")
X_TRUE = np.array([0.0, 0.0, np.deg2rad(-80), 0.0, np.deg2rad(10), 0.0])
X0 = np.array([0.2, 0.0, np.deg2rad(-70), 0.0, 0.0, 0.0])
Q = [1e-8, 1e-6] * 3
R = [0.005**2] * 2


@pytest.fixture(scope="module")
def data(crane_exact):
    """1 s at 20 ms under a push: noisy s and phi, one phi and one whole row missing, and
    an outlier in s at row 30 that the default gate rejects."""
    t = np.arange(51) * 0.02
    u = np.where(t < 0.5, 5.0, -3.0)[:, None]
    rng = np.random.default_rng(3)
    x, y = X_TRUE.copy(), []
    for k in range(t.size):
        if k:
            x = crane_exact.propagate(x, u[k - 1], t[k - 1], t[k])
        y.append(crane_exact.output(x, u[k], t[k]) + rng.normal(0.0, 0.005, 2))
    y = np.array(y)
    y[7, 1] = np.nan
    y[20] = np.nan
    y[30, 0] += 1.0
    return t, u, y


def _filter(crane_exact, alg, monkeypatch, engine="on"):
    monkeypatch.setenv("FMUKF_ENGINE", engine)
    return make_filter(alg, crane_exact, x0=X0, P0=[0.1] * 6, Q=Q, R=R)


def _online(f, data, form):
    t, u, y = data
    results = [f.update(y[0], u[0], t[0])]
    for k in range(1, t.size):
        if form == "step":
            results.append(f.step(t[k - 1], t[k], u[k - 1], y[k], u[k]))
        else:
            f.predict(u[k - 1], t[k - 1], t[k])
            results.append(f.update(y[k], u[k], t[k]))
    return results


def _stack(results, field):
    return np.array([getattr(r, field) for r in results])


@pytest.mark.parametrize("form", ("step", "predict+update"))
@pytest.mark.parametrize("alg", ALGORITHMS)
def test_online_steps_equal_run_filter_bit_for_bit(crane_exact, data, monkeypatch, alg, form):
    ref = run_filter(_filter(crane_exact, alg, monkeypatch), *data)
    f = _filter(crane_exact, alg, monkeypatch)
    results = _online(f, data, form)
    assert f.engine_steps == 2 * data[0].size - 1            # every step on the core
    assert f._online() is not None
    assert ref.gated[30, 0] and ref.gated.sum() == 1          # the outlier was gated
    for field, column in (("innovation", "innovations"), ("innovation_cov", "innovation_covs"),
                          ("nis", "nis"), ("nis_dof", "nis_dof"),
                          ("log_likelihood", "log_likelihoods"), ("gated", "gated")):
        np.testing.assert_array_equal(_stack(results, field), getattr(ref, column), field)
    np.testing.assert_array_equal(_stack(results, "measured"), ~np.isnan(data[2]))
    means = np.array([r.estimate.mean for r in results])
    np.testing.assert_array_equal(means, ref.means)
    covs = np.array([r.estimate.cov for r in results])
    if alg.endswith("-sr"):   # L L^T by NumPy here, by the core in run_filter
        np.testing.assert_allclose(covs, ref.covs, rtol=0, atol=1e-15)
    else:
        np.testing.assert_array_equal(covs, ref.covs)
    np.testing.assert_array_equal(f.mean, ref.means[-1])
    # the predicted outputs: the update's, or at the prior mean where nothing was measured
    # (row 20), as on the filter's own compiled steps
    g = _filter(crane_exact, alg, monkeypatch)
    g._online_steps = None   # the compiled single steps (fe_*_predict / update)
    own = _online(g, data, form)
    np.testing.assert_allclose(_stack(results, "predicted_output"),
                               _stack(own, "predicted_output"), rtol=1e-13, atol=0)


@pytest.mark.parametrize("alg", ALGORITHMS)
def test_online_step_equals_the_python_path(crane_exact, data, monkeypatch, alg):
    fast = _online(_filter(crane_exact, alg, monkeypatch), data, "step")
    slow_filter = _filter(crane_exact, alg, monkeypatch, engine="off")
    slow = _online(slow_filter, data, "step")
    assert slow_filter.engine_steps == 0
    tol = 1e-12 if alg.startswith("ekf") else 1e-10
    for field in ("nis", "log_likelihood"):
        a, b = _stack(fast, field), _stack(slow, field)
        ok = ~np.isnan(b)
        assert np.array_equal(ok, ~np.isnan(a))
        np.testing.assert_allclose(a[ok], b[ok], rtol=100 * tol, atol=0)
    np.testing.assert_allclose(np.array([r.estimate.mean for r in fast]),
                               np.array([r.estimate.mean for r in slow]), rtol=tol, atol=tol)
    np.testing.assert_array_equal(_stack(fast, "gated"), _stack(slow, "gated"))


def test_online_results_are_immutable_snapshots(crane_exact, data, monkeypatch):
    t, u, y = data
    f = _filter(crane_exact, "ukf", monkeypatch)
    f.update(y[0], u[0], t[0])
    first = f.step(t[0], t[1], u[0], y[1], u[1])
    prior = f.predict(u[1], t[1], t[2])
    kept = {name: np.copy(getattr(first, name)) for name in
            ("innovation", "innovation_cov", "predicted_output", "gated", "measured")}
    kept_mean, kept_prior = first.estimate.mean.copy(), prior.mean.copy()
    for k in range(2, 10):
        f.step(t[k - 1], t[k], u[k - 1], y[k], u[k])
    for name, value in kept.items():   # later steps did not change them
        a = getattr(first, name)
        np.testing.assert_array_equal(a, value)
        assert not a.flags.writeable
        with pytest.raises(ValueError, match="read-only"):
            a[0] = 0
    np.testing.assert_array_equal(first.estimate.mean, kept_mean)
    np.testing.assert_array_equal(prior.mean, kept_prior)
    for a in (first.estimate.mean, first.estimate.cov, prior.cov):
        assert not a.flags.writeable
        with pytest.raises(ValueError):
            a.flags.writeable = True    # no writable way back to the step's buffer
    with pytest.raises(dataclasses.FrozenInstanceError):
        first.nis = 0.0
    changed = dataclasses.replace(first, nis=1.5)
    assert changed.nis == 1.5 and changed.time == first.time
    np.testing.assert_array_equal(changed.innovation, first.innovation)
    with pytest.raises(AttributeError, match="no attribute 'nope'"):
        first.nope  # noqa: B018


@pytest.mark.parametrize("call, match", [
    (lambda f: f.step(0.0, 0.02, [np.inf], [0.0, 0.0]), "input 'u' must be finite"),
    (lambda f: f.step(0.0, 0.02, [1.0], [np.inf, 0.0]), "is infinite; use NaN"),
    (lambda f: f.step(0.0, 0.02, [1.0, 2.0], [0.0, 0.0]), "input u must have 1 elements"),
    (lambda f: f.step(0.0, 0.02, [1.0], [0.0]), "measurement y must have 2 elements"),
    (lambda f: f.step(0.02, 0.02, [1.0], [0.0, 0.0]), "t1 must be later than t0"),
    (lambda f: f.update([0.0, 0.0, 0.0], [1.0], 0.0), "measurement y must have 2 elements"),
    (lambda f: f.predict(np.array([[1.0, 2.0]]), 0.0, 0.02), "input u must have 1 elements"),
])
def test_bad_input_is_refused_as_on_the_python_path(crane_exact, monkeypatch, call, match):
    messages, means = [], []
    for engine in ("off", "on"):
        f = _filter(crane_exact, "ukf", monkeypatch, engine)
        with pytest.raises(ValueError, match=match) as info:
            call(f)
        messages.append(str(info.value))
        means.append(f.mean)   # a step with a bad y predicted first, on both paths
    assert messages[0] == messages[1]
    np.testing.assert_allclose(means[1], means[0], rtol=1e-10, atol=1e-12)


def test_inputs_in_other_forms_give_the_same_step(crane_exact, data, monkeypatch):
    t, u, y = data
    runs = []
    for form in (lambda v: v, list, tuple, lambda v: v.reshape(1, -1)):
        f = _filter(crane_exact, "ekf", monkeypatch)
        f.update(form(y[0]), form(u[0]), t[0])
        res = f.step(np.float64(t[0]), t[1], form(u[0]), form(y[1]), form(u[1]))
        runs.append((f.mean.copy(), res.nis))
    for mean, nis in runs[1:]:
        np.testing.assert_array_equal(mean, runs[0][0])
        assert nis == runs[0][1]


def test_the_default_gates_threshold_is_scipys():
    from scipy.special import chdtri

    from fmukf.filters.gating import _KNOWN_THRESHOLDS

    for (dof, p), value in _KNOWN_THRESHOLDS.items():
        assert value == float(chdtri(dof, p))


def test_the_filters_input_after_an_online_call_is_the_python_paths(crane_exact, data, monkeypatch):
    # Filter.output_estimate uses the last input the filter held: the predict's own u, the
    # step's u1, the update's u (the online step makes it from its snapshot on first use)
    t, u, y = data
    held = {}
    for engine in ("off", "on"):
        f = _filter(crane_exact, "ukf", monkeypatch, engine)
        f.update(y[0], u[0], t[0])
        got = []
        for call in (lambda f=f: f.step(t[0], t[1], u[0], y[1], np.array([-3.0])),
                     lambda f=f: f.predict(np.array([5.0]), t[1], t[2]),
                     lambda f=f: f.update(y[2], np.array([7.0]), t[2])):
            call()
            out = f.output_estimate
            got.append((np.array(f._u), out))
        held[engine] = got
    for (u_off, out_off), (u_on, out_on) in zip(held["off"], held["on"]):
        np.testing.assert_array_equal(u_on, u_off)
        np.testing.assert_allclose(out_on, out_off, rtol=1e-10, atol=1e-12)


def test_lazy_results_equal_their_eager_reads(crane_exact, data, monkeypatch):
    # a result read only after later steps holds its own step's numbers (the snapshot)
    t, u, y = data
    f = _filter(crane_exact, "ukf", monkeypatch)
    g = _filter(crane_exact, "ukf", monkeypatch)
    f.update(y[0], u[0], t[0])
    g.update(y[0], u[0], t[0])
    late = [f.step(t[k - 1], t[k], u[k - 1], y[k], u[k]) for k in range(1, 8)]
    for k, res in zip(range(1, 8), late):
        now = g.step(t[k - 1], t[k], u[k - 1], y[k], u[k])
        for field in ("nis", "nis_dof", "log_likelihood", "time"):
            assert getattr(res, field) == getattr(now, field), field
        assert type(res.nis_dof) is int and type(res.nis) is float
        np.testing.assert_array_equal(res.estimate.cov, now.estimate.cov)
        np.testing.assert_array_equal(res.innovation, now.innovation)


def test_two_filters_of_one_model_step_as_each_alone(crane_exact, data, monkeypatch):
    # the model's core (its buffers, the bounds it clips to) is shared: interleaved online
    # steps of a filter without bounds and one whose velocity bound clips must each equal
    # their own run
    t, u, y = data
    lower = np.full(6, -np.inf)
    upper = np.full(6, np.inf)
    upper[1] = 1.2

    def pair():
        return (_filter(crane_exact, "ukf", monkeypatch),
                make_filter("ukf", crane_exact, x0=X0, P0=[0.1] * 6, Q=Q, R=R,
                            bounds=(lower, upper)))

    alone = [run_filter(f, t[:12], u[:12], y[:12]) for f in pair()]
    assert alone[1].means[:, 1].max() == 1.2 < alone[0].means[:, 1].max()   # it clipped
    both = pair()
    for f in both:
        f.update(y[0], u[0], t[0])
    for k in range(1, 12):
        for f in both:
            f.step(t[k - 1], t[k], u[k - 1], y[k], u[k])
    for f, ref in zip(both, alone):
        assert f.engine_steps == 23
        np.testing.assert_array_equal(f.mean, ref.means[-1])
        np.testing.assert_array_equal(f.cov, ref.covs[-1])


def test_online_steps_after_a_run_continue_it(crane_exact, data, monkeypatch):
    # a filter run by run_filter, then stepped online: the rows of one run over both parts
    t, u, y = data
    ref = run_filter(_filter(crane_exact, "ukf", monkeypatch), t[:20], u[:20], y[:20])
    f = _filter(crane_exact, "ukf", monkeypatch)
    run_filter(f, t[:10], u[:10], y[:10])
    for k in range(10, 20):
        res = f.step(t[k - 1], t[k], u[k - 1], y[k], u[k])
        np.testing.assert_array_equal(res.estimate.mean, ref.means[k])
        assert res.nis == ref.nis[k] or (np.isnan(res.nis) and np.isnan(ref.nis[k]))
    np.testing.assert_array_equal(f.output_estimate, ref.outputs[-1])
