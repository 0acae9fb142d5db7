"""Runs in chunks equal runs in one piece, bit for bit: :class:`fmukf.filters.run.FilterPass`
against one :func:`~fmukf.filters.run_filter` call (the filter's numbers, the gate's marks
and its recovery state), and a file streamed through ``Estimator.run_file`` against the
one-piece ``Estimator.run`` (every column, NEES, the summary), on the compiled core and the
Python path, at chunk sizes that do not divide the rows (1 row included) and at every
sample factor, with rows where nothing is measured, gaps and an estimated parameter."""

from __future__ import annotations

import dataclasses
import warnings

import numpy as np
import pytest

from conftest import build_test_fmu
from fmukf import io
from fmukf.errors import DataError
from fmukf.estimator import Estimator
from fmukf.examples import double_pendulum
from fmukf.filters import make_filter, run_filter
from fmukf.filters.run import FilterPass
from fmukf.io import read_csv, write_csv
from fmukf.isolation import tempdirs
from fmukf.models import load_fmu_model
from fmukf.simulate import simulate
from fmukf.spec import FilterSpec, ParameterSpec
from fmukf.table_stream import TableChunks, TableWriter

FIELDS = ("times", "means", "covs", "stds", "outputs", "innovations", "innovation_covs", "nis",
          "nis_dof", "log_likelihoods", "gated")


def _oscillator_run(engine, monkeypatch, algorithm, chunk, first="update", R=None):
    """An oscillator measured with noise sd 0.5 by a filter that assumes 0.03 (the gate
    rejects runs of samples and its recovery rule starts): one run, or chunks of ``chunk``."""
    monkeypatch.setenv("FMUKF_ENGINE", engine)
    rng = np.random.default_rng(1)
    t = np.arange(0.0, 6.0, 0.05)
    y = (np.cos(2 * t) * np.exp(-0.2 * t) + rng.normal(0.0, 0.5, t.size))[:, None]
    y[::9] = np.nan                                     # rows where nothing is measured
    u = np.zeros((t.size, 1))
    model = load_fmu_model(build_test_fmu("non_finite", 2), integrator="rk4", step=0.01)
    f = make_filter(algorithm, model, x0=[1.0, 0.0], P0=np.eye(2) * 1e-4, Q=np.eye(2) * 1e-8,
                    R=[[1e-3]], gate_limit=7, t0=-0.05 if first == "predict" else 0.0)
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            if chunk is None:
                runs = [run_filter(f, t, u, y, R, first=first)]
            else:
                flow = FilterPass(f, first=first)
                runs = [flow.run(t[a:a + chunk], u[a:a + chunk], y[a:a + chunk],
                                 None if R is None else R[a:a + chunk])
                        for a in range(0, t.size, chunk)]
        state = (f.estimate.mean.copy(), f.estimate.cov.copy(), f.time, f._gate_run.copy(),
                 f._gate_off.copy(), f.engine_rows)
        said = [str(w.message) for w in caught]
    finally:
        model.close()
    return runs, state, said


@pytest.mark.parametrize("algorithm", ["ekf", "ekf-sr", "ukf", "ukf-sr"])
@pytest.mark.parametrize("engine", ["on", "off"])
def test_chunks_equal_one_run_bit_for_bit(monkeypatch, algorithm, engine):
    whole, state, said = _oscillator_run(engine, monkeypatch, algorithm, None)
    (one,) = whole
    assert one.gated.sum() > 7 and any("7 samples in a row" in s for s in said)   # recovery ran
    for chunk in (1, 7, 50):
        runs, state_c, said_c = _oscillator_run(engine, monkeypatch, algorithm, chunk)
        for field in FIELDS:
            np.testing.assert_array_equal(np.concatenate([getattr(r, field) for r in runs]),
                                          getattr(one, field), err_msg=f"{field}, chunk {chunk}")
        for a, b in zip(state_c, state):
            np.testing.assert_array_equal(a, b)          # estimate, time, the gate's state
        assert said_c == said
        assert runs[-1].path == one.path and runs[-1].path_reason == one.path_reason
    assert (one.path == "compiled core") == (engine == "on")


@pytest.mark.parametrize("engine", ["on", "off"])
def test_chunks_with_a_predicted_first_sample_and_per_row_R(monkeypatch, engine):
    R = np.full((120, 1), np.nan)
    R[40:70] = 0.25
    (one,), state, _ = _oscillator_run(engine, monkeypatch, "ukf", None, "predict", R)
    runs, state_c, _ = _oscillator_run(engine, monkeypatch, "ukf", 11, "predict", R)
    for field in FIELDS:
        np.testing.assert_array_equal(np.concatenate([getattr(r, field) for r in runs]),
                                      getattr(one, field), err_msg=field)
    for a, b in zip(state_c, state):
        np.testing.assert_array_equal(a, b)


def test_a_chunk_must_follow_the_last_one_in_time(monkeypatch):
    model = load_fmu_model(build_test_fmu("non_finite", 2), integrator="rk4", step=0.01)
    try:
        f = make_filter("ekf", model, x0=[1.0, 0.0], P0=np.eye(2), Q=np.eye(2) * 1e-8,
                        R=[[1e-3]])
        flow = FilterPass(f)
        flow.run([0.0, 0.1], np.zeros((2, 1)), [[1.0], [1.0]])
        with pytest.raises(DataError, match="strictly increasing across chunks"):
            flow.run([0.1, 0.2], np.zeros((2, 1)), [[1.0], [1.0]])
    finally:
        model.close()


@pytest.fixture(scope="module")
def crane_log():
    """4 s of the crane at 20 Hz (RK4 at 50 ms, a 5 N sine, s and phi with noise), the
    truth included."""
    fmu = double_pendulum(2)
    log = simulate(fmu, stop=4.0, sample_time=0.05, inputs={"u": "sine(amplitude=5, frequency=0.2)"},
                   noise={"s": 0.005, "phi": 0.005}, seed=3, integrator="rk4", step=0.05,
                   parameters={"m_load": 20.0})
    log["s"][5:12] = np.nan                             # nothing measured there
    log["phi"][30] = 3.0                                # an outlier the gate skips
    spec = FilterSpec.from_fmu(fmu, sample_time=0.05, integrator="rk4", step=0.05)
    return spec, log


@pytest.fixture(scope="module")
def parameter_spec():
    return FilterSpec.from_fmu(double_pendulum(2), sample_time=0.05, integrator="rk4",
                               step=0.05, estimate=("m_load",))


def _both(tmp_path, spec, data, chunk, **options):
    """``(one-piece EstimatorRun, its table, the streamed StreamedRun, the file it wrote)``."""
    path = tmp_path / "log.csv"
    write_csv(path, data)
    est = Estimator(spec)
    try:
        one = est.run(read_csv(path), source=str(path), **options)
        streamed = est.run_file(path, tmp_path / "est.csv", stream=True, chunk_rows=chunk,
                                **options)
    finally:
        est.model.close()
    return one, one.to_table(), streamed, read_csv(tmp_path / "est.csv")


def _same(table, written):
    assert list(written) == list(table)
    for name in table:
        np.testing.assert_array_equal(written[name], table[name], err_msg=name)


@pytest.mark.parametrize("factor", [1, 2, 3])
@pytest.mark.parametrize("engine", ["on", "off"])
def test_a_streamed_file_equals_the_run_in_one_piece(tmp_path, monkeypatch, crane_log, factor,
                                                      engine):
    monkeypatch.setenv("FMUKF_ENGINE", engine)
    spec, log = crane_log
    spec = dataclasses.replace(spec, algorithm="ukf", sample_factor=factor,
                               integrator=dataclasses.replace(spec.integrator, step=0.05))
    for chunk in (1, 13):
        one, table, streamed, written = _both(tmp_path, spec, log, chunk)
        _same(table, written)
        got, want = streamed.summary(), one.summary()
        for key in want:
            if key.startswith("rmse:"):   # summed chunk by chunk
                assert got[key] == pytest.approx(want[key], rel=1e-12), key
            else:
                assert got[key] == want[key] or (got[key] != got[key] and want[key] != want[key]), key
        assert got.keys() == want.keys()
        assert streamed.log_likelihood == one.result.log_likelihood
        np.testing.assert_array_equal(streamed.nees, one.nees)
        assert want["gated"] >= 1 and streamed.path_line() == one.path_line()
    assert one.path == ("compiled core" if engine == "on" else "python")


@pytest.mark.parametrize("engine", ["on", "off"])
def test_a_streamed_file_across_gaps_with_an_estimated_parameter(tmp_path, monkeypatch,
                                                                 crane_log, parameter_spec,
                                                                 engine):
    monkeypatch.setenv("FMUKF_ENGINE", engine)
    _, log = crane_log
    spec = dataclasses.replace(parameter_spec, algorithm="ekf",
                               estimated=(ParameterSpec("m_load", 15.0, 25.0, 1e-3, min=1.0),))
    data = {k: log[k] for k in ("time", "u", "s", "phi")}
    data["time"] = data["time"] + np.where(np.arange(data["time"].size) >= 50, 30.0, 0.0)
    one, table, streamed, written = _both(tmp_path, spec, data, 7, allow_gaps=True,
                                          first="predict")
    _same(table, written)
    assert streamed.summary() == one.summary()


def test_a_fixed_lag_run_is_written_in_one_piece(tmp_path, crane_log):
    """(A fixed-interval smoothed run streams: tests/test_stream_smooth.py.)"""
    spec, log = crane_log
    data = {k: log[k][:30] for k in log}
    one, table, streamed, written = _both(tmp_path, dataclasses.replace(spec, algorithm="ekf"),
                                          data, 7, lag=3)
    _same(table, written)
    assert "prismatic.s:smoothed" in written and streamed.summary() == one.summary()


def test_the_stream_writer_and_the_one_piece_writer_agree(tmp_path):
    """Arrow's CSV cells read back to the floats write_csv's do (its number format differs:
    0 for 0.0, 1e-7 for 1e-07), NaN as an empty cell, -0.0, inf and subnormals kept."""
    rng = np.random.default_rng(0)
    table = {"time": np.arange(300) * 1e-3, "a": rng.standard_normal(300) * 1e-7,
             "b,c": np.where(rng.random(300) < 0.2, np.nan, rng.standard_normal(300))}
    table["a"][:6] = [0.0, -0.0, np.inf, -np.inf, 5e-324, 1e300]
    for name in ("s.csv", "s.parquet"):
        with TableWriter(tmp_path / name) as writer:
            for a in range(0, 300, 41):
                writer.write({k: v[a:a + 41] for k, v in table.items()})
        write_csv(tmp_path / f"w{name}", table)
        streamed, whole = read_csv(tmp_path / name), read_csv(tmp_path / f"w{name}")
        assert list(streamed) == list(whole) == list(table)
        for k in table:
            for got in (streamed[k], whole[k]):
                assert np.array_equal(got, table[k], equal_nan=True), (name, k)
                assert np.array_equal(np.signbit(got), np.signbit(table[k])), (name, k)
    lines = (tmp_path / "s.csv").read_text().splitlines()
    assert lines[0] == 'time,a,"b,c"' and lines[1].startswith("0,0,")
    assert lines[2].startswith("0.001,-0,") and lines[3].startswith("0.002,inf,")
    assert (tmp_path / "ws.csv").read_text().splitlines()[1].startswith("0.0,0.0,")
    assert sum(line.endswith(",") for line in lines) == int(np.isnan(table["b,c"]).sum())


def test_a_failed_write_leaves_nothing(tmp_path):
    with pytest.raises(KeyboardInterrupt):
        with TableWriter(tmp_path / "out.csv") as writer:
            writer.write({"a": [1.0, 2.0]})
            raise KeyboardInterrupt
    with pytest.raises(DataError, match="no columns given"):
        with TableWriter(tmp_path / "out.parquet"):
            pass
    assert list(tmp_path.iterdir()) == []
    private = tempdirs.process_folder()   # where the chunks went: nothing left there either
    assert not [p for p in private.iterdir() if p.name.startswith(".fmukf-stream-")]
    with TableWriter(tmp_path / "out.csv") as writer:
        writer.write({"a": [1.0, 2.0]})
        spills = [p for p in private.iterdir() if p.name.startswith(".fmukf-stream-")]
        assert len(spills) == 1 and list(tmp_path.iterdir()) == []   # the folder untouched
    assert not spills[0].exists() and (tmp_path / "out.csv").read_text() == "a\n1\n2\n"


def test_arrow_chunks_read_as_read_csv(tmp_path, monkeypatch):
    """The block reader (a small file here, as if it were big) gives read_csv's values, in
    chunks of any size; a bad cell after the first blocks is read_csv's error."""
    monkeypatch.setattr(io, "ARROW_MIN_BYTES", 0)
    rng = np.random.default_rng(2)
    table = {"time": np.arange(2000) * 0.01, "y": np.where(rng.random(2000) < 0.1, np.nan,
                                                            rng.standard_normal(2000))}
    write_csv(tmp_path / "d.csv", table)
    write_csv(tmp_path / "d.parquet", table)
    for name in ("d.csv", "d.parquet"):
        reader = TableChunks(tmp_path / name)
        assert reader.streams
        for rows in (1, 333, 5000):
            pieces = list(reader.chunks(rows))
            assert [p[0] for p in pieces] == list(range(0, 2000, rows))
            for k in table:
                np.testing.assert_array_equal(np.concatenate([p[1][k] for p in pieces]),
                                              table[k])
    text = (tmp_path / "d.csv").read_text().splitlines()
    text[1500] = "15.0,1e"
    (tmp_path / "bad.csv").write_text("\n".join(text) + "\n")
    with pytest.raises(DataError, match=r"line 1501, column 'y': '1e' is not a number"):
        for _ in TableChunks(tmp_path / "bad.csv").chunks(100):
            pass


def test_a_streamed_run_that_fails_mid_way_writes_nothing(tmp_path, crane_log, monkeypatch):
    """An input missing in a late chunk: the error names the file's row, no output."""
    spec, log = crane_log
    data = dict(log)
    data["u"] = data["u"].copy()
    data["u"][70] = np.nan
    write_csv(tmp_path / "log.csv", data)
    est = Estimator(dataclasses.replace(spec, algorithm="ekf"))
    try:
        with pytest.raises(DataError, match="non-finite value nan in data row 71"):
            est.run_file(tmp_path / "log.csv", tmp_path / "est.csv", stream=True, chunk_rows=16)
    finally:
        est.model.close()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["log.csv"]
