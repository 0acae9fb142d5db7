"""A smoothed file streamed through ``Estimator.run_file`` (the forward pass and its record
spilled, the core's backward pass a chunk at a time from the end) equals the one-piece
``Estimator.run(..., smooth=True)`` bit for bit, every column and the summary (the
smoothed RMSE, summed chunk by chunk, to rounding), across chunk borders and gaps, at
sample factors 1 and 2, with rows where nothing is measured and a gated outlier, for the
dense and the square-root filters; it leaves no temporary file, and a failed run no output.
A fixed-lag run and one with estimated parameters are written in one piece."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from test_stream import _both, _same, crane_log, parameter_spec  # noqa: F401 - fixtures

from fmukf.errors import DataError
from fmukf.estimator import Estimator
from fmukf.io import write_csv
from fmukf.isolation import tempdirs


def _gapped(log):
    """The log with a 30 s gap after row 50 (the truth kept: the smoothed RMSE)."""
    data = dict(log)
    data["time"] = data["time"] + np.where(np.arange(data["time"].size) >= 50, 30.0, 0.0)
    return data


@pytest.mark.parametrize("algorithm, factor", [("ukf", 1), ("ukf", 2), ("ekf", 1),
                                               ("ukf-sr", 2), ("ekf-sr", 1)])
def test_a_streamed_smoothed_file_equals_the_run_in_one_piece(tmp_path, crane_log, algorithm,
                                                              factor):
    spec, log = crane_log
    spec = dataclasses.replace(spec, algorithm=algorithm, sample_factor=factor,
                               integrator=dataclasses.replace(spec.integrator, step=0.05))
    spill = tempdirs.process_folder()
    before = sorted(spill.iterdir())
    for chunk in (1, 13):
        one, table, streamed, written = _both(tmp_path, spec, _gapped(log), chunk, smooth=True,
                                              allow_gaps=True)
        assert streamed.__class__.__name__ == "StreamedRun"   # streamed, not in one piece
        _same(table, written)
        assert "prismatic.s:smoothed_sd" in written
        assert not np.array_equal(written["prismatic.s:smoothed"], written["prismatic.s"])
        got, want = streamed.summary(), one.summary()
        assert got.keys() == want.keys() and any(k.startswith("rmse_smoothed:") for k in want)
        for key in want:
            if key.startswith("rmse"):   # summed chunk by chunk
                assert got[key] == pytest.approx(want[key], rel=1e-12), key
            else:
                assert got[key] == want[key] or (got[key] != got[key]
                                                 and want[key] != want[key]), key
        assert want["gated"] >= 1 and streamed.path_line() == one.path_line()
        assert one.path == "compiled core" and one.path_reason is None
    assert sorted(spill.iterdir()) == before


def test_a_fixed_lag_and_a_parameter_run_are_written_in_one_piece(tmp_path, crane_log,
                                                                  parameter_spec):
    spec, log = crane_log
    data = {k: log[k][:30] for k in log}
    one, table, streamed, written = _both(tmp_path, dataclasses.replace(spec, algorithm="ukf"),
                                          data, 7, lag=3)
    _same(table, written)
    assert streamed.__class__.__name__ == "EstimatorRun"
    spec = dataclasses.replace(parameter_spec, algorithm="ekf")
    _, table, streamed, written = _both(tmp_path, spec, data, 7, smooth=True)
    _same(table, written)
    assert streamed.__class__.__name__ == "EstimatorRun" and "m_load:smoothed" in written


def test_a_smoothed_run_that_fails_mid_way_writes_nothing(tmp_path, crane_log):
    spec, log = crane_log
    data = dict(log)
    data["u"] = data["u"].copy()
    data["u"][70] = np.nan
    write_csv(tmp_path / "log.csv", data)
    est = Estimator(dataclasses.replace(spec, algorithm="ukf"))
    try:
        with pytest.raises(DataError, match="non-finite value nan in data row 71"):
            est.run_file(tmp_path / "log.csv", tmp_path / "est.csv", stream=True, chunk_rows=16,
                         smooth=True)
    finally:
        est.model.close()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["log.csv"]


def test_a_smoothed_file_off_the_core_runs_in_one_piece(tmp_path, monkeypatch, crane_log):
    """FMUKF_ENGINE=off: no core to record the forward pass, so the run is made in one piece
    on the Python path (and says so), written the same."""
    monkeypatch.setenv("FMUKF_ENGINE", "off")
    spec, log = crane_log
    data = {k: log[k][:20] for k in log}
    one, table, streamed, written = _both(tmp_path, dataclasses.replace(spec, algorithm="ukf"),
                                          data, 7, smooth=True)
    _same(table, written)
    assert streamed.__class__.__name__ == "EstimatorRun" and one.path == "python"
