"""The smoother on the compiled core (``fe_run``'s record, ``fe_rts_backward``) against the
Python smoother over a Python-path record (``FMUKF_ENGINE=off``): the crane under a push,
one measurement missing, the innovation gate on. The dense UKF and EKF agree to 1e-10 of
the smoothed sd (the filters themselves agree to rounding, tests/test_engine.py); the
square-root filters' record stays on the Python path and says so."""

import numpy as np
import pytest

from fmukf.filters import make_filter, run_filter
from fmukf.filters.compiled import FilterKernel
from fmukf.filters.run import FilterPass
from fmukf.filters.smoother import smooth
from fmukf.models import load_fmu_model
from test_engine import Q, R, X0, crane_push_data


@pytest.fixture(scope="module")
def crane(crane_fmu2):
    t, u, y = crane_push_data(crane_fmu2)
    y[20, 0] += 0.5   # an outlier for the innovation gate
    return crane_fmu2, (t, u, y)


def _smoothed(monkeypatch, crane, alg, engine, **options):
    fmu, data = crane
    monkeypatch.setenv("FMUKF_ENGINE", engine)
    model = load_fmu_model(fmu, integrator="rk4", step=0.005, jacobian="sensitivity")
    try:
        t0 = -0.02 if options.get("first") == "predict" else 0.0
        f = make_filter(alg, model, x0=X0, P0=[0.1] * 6, Q=Q, R=R, t0=t0)
        run = run_filter(f, *data, **options)
        assert run.gated[20, 0]
        return run
    finally:
        model.close()


def _close(ref, got, tol=1e-10):
    scale = ref.stds
    assert np.max(np.abs(ref.means - got.means) / scale) <= tol
    assert np.max(np.abs(ref.stds - got.stds) / scale) <= tol


@pytest.mark.parametrize("alg", ["ukf", "ekf"])
@pytest.mark.parametrize("first", ["update", "predict"])
def test_core_smoother_equals_the_python_smoother(monkeypatch, crane, alg, first):
    ref = _smoothed(monkeypatch, crane, alg, "off", smooth=True, first=first)
    got = _smoothed(monkeypatch, crane, alg, "on", smooth=True, first=first)
    assert ref.path == "python" and got.path == "compiled core" and got.path_reason is None
    _close(ref.smoothed, got.smoothed)
    assert np.nanmax(np.abs(ref.smoothed.gains - got.smoothed.gains)) < 1e-9
    assert got.smoothing_record is None   # smooth alone: the core's arrays, no objects
    # the smoothed estimates differ from the filter's (a test that could not fail else)
    assert np.max(np.abs(got.smoothed.stds - got.stds) / got.stds) > 0.1


@pytest.mark.parametrize("alg", ["ukf", "ekf"])
def test_core_record_gives_the_fixed_lag_smoother(monkeypatch, crane, alg):
    ref = _smoothed(monkeypatch, crane, alg, "off", lag=4)
    got = _smoothed(monkeypatch, crane, alg, "on", lag=4)
    assert got.path == "compiled core"
    _close(ref.smoothed, got.smoothed)
    kept = _smoothed(monkeypatch, crane, alg, "on", keep_for_smoothing=True)
    assert kept.path == "compiled core" and kept.smoothing_record is not None
    _close(ref.smoothed, smooth(kept, lag=4))


def test_a_row_handed_back_to_the_python_path_keeps_the_record(monkeypatch, crane):
    """Rows the core hands back (numerical trouble, events it does not handle) run on the
    Python path, which writes their links as the core would: here the core is made to
    stop at rows 10 and 30."""
    real = FilterKernel.run_rows

    def stopping(self, k0, times, U, Y, R_rows, rec, links=None):
        stop = next((s for s in (10, 30) if k0 < s < times.shape[0]), times.shape[0])
        cut = tuple(c[:stop] for c in rec)
        return real(self, k0, times[:stop], U[:stop], Y[:stop],
                    None if R_rows is None else R_rows[:stop], cut,
                    None if links is None else links[:stop])

    ref = _smoothed(monkeypatch, crane, "ukf", "off", smooth=True)
    monkeypatch.setattr(FilterKernel, "run_rows", stopping)
    got = _smoothed(monkeypatch, crane, "ukf", "on", smooth=True)
    assert got.path == "compiled core" and "4 of 101" in got.path_reason
    _close(ref.smoothed, got.smoothed)


@pytest.mark.parametrize("alg", ["ukf-sr", "ekf-sr"])
def test_square_root_record_stays_on_the_python_path_and_says_why(monkeypatch, crane, alg):
    got = _smoothed(monkeypatch, crane, alg, "on", smooth=True)
    assert got.path == "python" and "square-root" in got.path_reason
    dense = _smoothed(monkeypatch, crane, alg[:3], "on", smooth=True)
    _close(dense.smoothed, got.smoothed, 1e-8)


def test_chunked_core_record_equals_one_pass(monkeypatch, crane):
    """The record across chunk borders: a pass given its samples in three chunks smooths
    to the same numbers, bit for bit."""
    fmu, (t, u, y) = crane
    one = _smoothed(monkeypatch, crane, "ukf", "on", smooth=True).smoothed
    model = load_fmu_model(fmu, integrator="rk4", step=0.005, jacobian="sensitivity")
    try:
        f = make_filter("ukf", model, x0=X0, P0=[0.1] * 6, Q=Q, R=R)
        flow = FilterPass(f, keep_for_smoothing=True)
        for a, b in ((0, 17), (17, 18), (18, 51)):
            flow.run(t[a:b], u[a:b], y[a:b])
        got = flow.smoothed()
    finally:
        model.close()
    assert flow.core_record
    assert np.array_equal(one.means, got.means) and np.array_equal(one.stds, got.stds)
