"""What new filters on one compiled model share (fmukf.filters.compiled's set-ups) and the
result columns run_filter hands over (fmukf.filters.run_columns).

Filters with equal constants share one packed set-up; each keeps its own estimate, gate
state and results. Two filters with different Q, R, bounds and gates run in turn, chunk by
chunk, give each the results of its own one-shot run bit for bit, and those agree with the
Python path (the reference, as in tests/test_engine.py). A run's arrays, made from one
buffer on first access, are read-only, survive pickling and ``dataclasses.replace``.
"""

import dataclasses
import pickle

import numpy as np
import pytest
from test_engine import X0, Q, R, _assert_runs_equal, _spiked, crane_push_data

from fmukf.filters import make_filter, run_filter
from fmukf.filters.run import FilterPass

FIELDS = ("means", "covs", "stds", "outputs", "innovations", "innovation_covs", "nis",
          "nis_dof", "log_likelihoods", "gated")
OPTIONS = [{"Q": Q, "R": R}, {"Q": [4e-8, 2e-6] * 3, "R": R}, {"Q": Q, "R": [0.01**2] * 2},
           {"Q": Q, "R": R, "bounds": (-np.inf, [0.3] + [np.inf] * 5)},
           {"Q": Q, "R": R, "gate": {"s": 1e-6, "phi": False}},
           {"Q": Q, "R": R, "gate_mode": "joint"}, {"Q": Q, "R": R, "gate_limit": 3},
           {"Q": Q, "R": R, "bounds": (-np.inf, [0.25] + [np.inf] * 5)}]
"""The first filter's options, then each with one of them changed."""


@pytest.fixture(scope="module")
def spiked(crane_fmu2):
    return _spiked(crane_push_data(crane_fmu2))[0]


def _filter(model, alg, options):
    return make_filter(alg, model, x0=X0, P0=[0.1] * 6, **options)


def _same(a, b):
    for what in FIELDS + ("times",):
        x, y = getattr(a, what), getattr(b, what)
        assert x.dtype == y.dtype and np.array_equal(x, y, equal_nan=True), what


def test_equal_constants_share_a_set_up_and_others_do_not(monkeypatch, crane_exact):
    monkeypatch.setenv("FMUKF_ENGINE", "on")
    a, b = (_filter(crane_exact, "ukf", OPTIONS[0])._compiled() for _ in range(2))
    others = [_filter(crane_exact, "ukf", o)._compiled() for o in OPTIONS[1:]]
    others.append(_filter(crane_exact, "ukf-sr", OPTIONS[0])._compiled())
    assert a is not b and a._setup is b._setup
    assert len({id(a._setup)} | {id(o._setup) for o in others}) == 1 + len(others)


@pytest.mark.parametrize("alg", ["ukf", "ekf-sr"])
def test_filters_of_one_model_in_turn_keep_their_own_results(monkeypatch, crane_exact, spiked, alg):
    t, u, y = spiked
    monkeypatch.setenv("FMUKF_ENGINE", "off")
    python = [run_filter(_filter(crane_exact, alg, o), t, u, y) for o in OPTIONS]
    monkeypatch.setenv("FMUKF_ENGINE", "on")
    alone = [run_filter(_filter(crane_exact, alg, o), t, u, y) for o in OPTIONS]
    # each filter's constants equal those of one run before: its set-up is shared
    filters = [_filter(crane_exact, alg, o) for o in OPTIONS + OPTIONS[:1]]
    passes = [FilterPass(f) for f in filters]
    chunks = {i: [] for i in range(len(filters))}
    for lo, hi in ((0, 17), (17, 30), (30, 51)):   # each chunk by every filter in turn
        for i, p in enumerate(passes):
            chunks[i].append(p.run(t[lo:hi], u[lo:hi], y[lo:hi]))
    for i, f in enumerate(filters):
        assert f.engine_steps == 2 * t.size - 1   # every step on the core
        ref = alone[i % len(OPTIONS)]
        for what in FIELDS:
            got = np.concatenate([getattr(c, what) for c in chunks[i]])
            assert got.dtype == getattr(ref, what).dtype
            assert np.array_equal(got, getattr(ref, what), equal_nan=True), (i, what)
        assert np.array_equal(f.mean, ref.means[-1])
    for ref, fast in zip(python, alone):
        _assert_runs_equal(ref, fast, 1e-12 if alg.startswith("ekf") else 1e-6)
    assert alone[4].gated[:, 1].sum() == 0 and alone[4].gated[:, 0].sum() > 0   # phi ungated
    assert alone[3].means[:, 0].max() <= 0.3 < alone[0].means[:, 0].max()   # bounds clip


def test_run_arrays_are_read_only_and_survive_pickling_and_replace(monkeypatch, crane_exact,
                                                                   spiked):
    monkeypatch.setenv("FMUKF_ENGINE", "on")
    t, u, y = spiked
    run = run_filter(_filter(crane_exact, "ukf", OPTIONS[0]), t, u, y)
    assert run.path == "compiled core"
    back = pickle.loads(pickle.dumps(run))
    copied = dataclasses.replace(run, path_reason="copied")
    for r in (run, back, copied):
        for what in FIELDS:
            a = getattr(r, what)
            assert a.shape[0] == t.size and not a.flags.writeable, what
            with pytest.raises(ValueError):
                a[...] = 0
    _same(run, back)
    _same(run, copied)
    assert run.nis_dof.dtype == np.int_ and run.gated.dtype == np.bool_
    assert np.array_equal(run.stds, np.sqrt(np.diagonal(run.covs, 0, 1, 2)))
    assert np.array_equal(run.nis_dof, (~np.isnan(y)).sum(axis=1) - run.gated.sum(axis=1))
