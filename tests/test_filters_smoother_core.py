"""The smoother on the compiled core (``fe_run``'s record, ``fe_rts_backward``) against the
Python smoother over a Python-path record (``FMUKF_ENGINE=off``): the crane under a push,
one measurement missing, the innovation gate on. Every filter agrees to 1e-10 of the
smoothed sd (the filters themselves agree to rounding, tests/test_engine.py); a square-root
filter's record for a lag stays on the Python path and says so."""

import numpy as np
import pytest
from test_engine import X0, Q, R, crane_push_data

from fmukf.filters import make_filter, run_filter
from fmukf.filters.compiled import FilterKernel
from fmukf.filters.run import FilterPass
from fmukf.filters.smoother import smooth
from fmukf.models import load_fmu_model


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
        extra = {k: options.pop(k) for k in ("alpha",) if k in options}
        f = make_filter(alg, model, x0=X0, P0=[0.1] * 6, Q=Q, R=R, t0=t0, **extra)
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
    # smooth alone keeps the core's arrays, smoothed in Python by smooth() as the objects are
    assert type(got.smoothing_record).__name__ == "CoreRecord"
    _close(ref.smoothed, smooth(got))
    _close(smooth(ref, lag=4), smooth(got, lag=4))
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


def _hand_back(monkeypatch) -> None:
    """Make the core stop at rows 10 and 30, which the Python path then runs."""
    real = FilterKernel.run_rows

    def stopping(self, k0, times, U, Y, R_rows, rec, links=None):
        stop = next((s for s in (10, 30) if k0 < s < times.shape[0]), times.shape[0])
        return real(self, k0, times[:stop], U[:stop], Y[:stop],
                    None if R_rows is None else R_rows[:stop], rec,
                    None if links is None else links[:stop])

    monkeypatch.setattr(FilterKernel, "run_rows", stopping)


@pytest.mark.parametrize("alg", ["ukf", "ekf-sr"])
def test_a_row_handed_back_to_the_python_path_keeps_the_record(monkeypatch, crane, alg):
    """Rows the core hands back (numerical trouble, events it does not handle) run on the
    Python path, which writes their links as the core would."""
    ref = _smoothed(monkeypatch, crane, alg, "off", smooth=True)
    _hand_back(monkeypatch)
    got = _smoothed(monkeypatch, crane, alg, "on", smooth=True)
    assert got.path == "compiled core" and "4 of 101" in got.path_reason
    _close(ref.smoothed, got.smoothed)


@pytest.mark.parametrize("alg", ["ukf-sr", "ekf-sr"])
def test_core_square_root_smoother_equals_the_python_smoother(monkeypatch, crane, alg):
    ref = _smoothed(monkeypatch, crane, alg, "off", smooth=True)
    got = _smoothed(monkeypatch, crane, alg, "on", smooth=True)
    assert got.path == "compiled core" and got.path_reason is None
    _close(ref.smoothed, got.smoothed)
    # a record for a lag or kept for later is the Python steps', and says why
    lagged = _smoothed(monkeypatch, crane, alg, "on", lag=4)
    assert lagged.path == "python" and "square-root" in lagged.path_reason
    _close(lagged.smoothed, smooth(got, lag=4))   # the core's arrays smoothed in Python
    _close(ref.smoothed, smooth(got))


def test_core_square_root_smoother_with_a_negative_weight(monkeypatch, crane):
    """alpha = 0.5: Wc_0 < 0, the downdate by v in the forward record and the backward pass;
    rows handed back to the Python path write the same rows."""
    ref = _smoothed(monkeypatch, crane, "ukf-sr", "off", smooth=True, alpha=0.5)
    got = _smoothed(monkeypatch, crane, "ukf-sr", "on", smooth=True, alpha=0.5)
    assert got.path == "compiled core"
    _close(ref.smoothed, got.smoothed)
    _hand_back(monkeypatch)
    back = _smoothed(monkeypatch, crane, "ukf-sr", "on", smooth=True, alpha=0.5)
    assert "4 of 101" in back.path_reason
    _close(ref.smoothed, back.smoothed)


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
