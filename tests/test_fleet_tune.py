"""Noise tuning over a fleet on a real 2-worker Dask LocalCluster.

Ten crane datasets (different seeds, the same process noise Q* and sensor noise R*,
only s and phi measured). Shared tuning of R from R = 0.01 R*: the summed objective at
the optimum equals the serial sum over the datasets (:class:`SerialEvaluator`, one
filter run after another in this process) at the same values to 1e-9, and R comes back
within 20 %. Per-unit tuning: one row per dataset, each equal to :func:`fmukf.tune`
on that dataset alone in this process.
"""

from __future__ import annotations

import csv
import shutil

import numpy as np
import pytest

from fmukf.cli import main
from fmukf.errors import DataError
from fmukf.fleet import FAILED_STATUS_BASE
from fmukf.estimator import Estimator
from fmukf.examples import double_pendulum
from fmukf.fleet.cluster import fleet_client
from fmukf.fleet.tune import tune_fleet, tune_per_unit
from fmukf.io import read_csv, write_csv
from fmukf.simulate import simulate
from fmukf.spec import FilterSpec
from fmukf.tuning import SerialEvaluator, parse_tune, tune

DT = 0.05
STOP = 5.0
Q_SD = {"prismatic.v": 0.03, "rev.w": 0.03}
R_SD = {"s": 0.005, "phi": 0.005}
SEEDS = tuple(range(11, 21))   # ten units, as the issue asks

pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning")


@pytest.fixture(scope="module")
def crane_fleet(tmp_path_factory):
    d = tmp_path_factory.mktemp("fleet_tune")
    shutil.copy(double_pendulum(), d / "crane.fmu")
    (d / "data").mkdir()
    for seed in SEEDS:
        table = simulate(d / "crane.fmu", stop=STOP, sample_time=DT, noise=R_SD,
                         inputs={"u": "sine(amplitude=5, frequency=0.3)"},
                         process_noise=Q_SD, seed=seed, integrator="rk4", step=DT)
        write_csv(d / "data" / f"unit{seed}.csv", table)
    base = FilterSpec.from_fmu(d / "crane.fmu", algorithm="ekf", sample_time=DT,
                               integrator="rk4", step=DT)
    spec = base.with_states(**{n: {"Q": Q_SD[n] ** 2 if n in Q_SD else 1e-10}
                               for n in base.state_names})
    spec = spec.with_outputs(**{n: {"R": 0.01 * R_SD[n] ** 2} for n in R_SD})
    spec.save(d / "start.toml")
    return d


@pytest.fixture(scope="module")
def client():
    with fleet_client(workers=2) as c:
        yield c


def _serial_sum(spec_path, files, values: dict[str, float]) -> float:
    spec = FilterSpec.load(spec_path)
    est = Estimator(spec)
    entries = parse_tune(list(values), spec)
    evaluator = SerialEvaluator(est, [(read_csv(f), str(f)) for f in files], entries)
    theta = np.log([values[str(e)] for e in entries])
    return evaluator([theta], False)[0].log_likelihood


@pytest.fixture(scope="module")
def shared_and_bar(crane_fleet, client):
    """The shared tuning and what its progress bar wrote."""
    import contextlib
    import io

    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        res = tune_fleet(crane_fleet / "start.toml", [crane_fleet / "data"], "R", client=client,
                         progress=True)
    return res, err.getvalue()


@pytest.fixture(scope="module")
def shared(shared_and_bar):
    return shared_and_bar[0]


def test_fleet_tune_sums_the_serial_objective_and_recovers_r(crane_fleet, shared_and_bar):
    files = sorted((crane_fleet / "data").glob("*.csv"))
    res, bar = shared_and_bar
    # the bar counts every filter run of the search and shows the best log-likelihood
    assert f"tuning over {len(files)} datasets: {res.evaluations}run" in bar
    assert f"log_likelihood={max(res.log_likelihood_after, res.log_likelihood_before):.6g}" \
        in bar, bar[-300:]
    assert res.objective == pytest.approx(
        _serial_sum(crane_fleet / "start.toml", files, res.optimum), rel=0, abs=1e-9)
    for name, sd in R_SD.items():
        assert res.after[f"R:{name}"] == pytest.approx(sd ** 2, rel=0.2), res.after
    assert res.log_likelihood_after > res.log_likelihood_before
    assert res.evaluations % len(files) == 0


def test_per_unit_rows_equal_single_dataset_tune(crane_fleet, client, tmp_path, capsys):
    res = tune_per_unit(crane_fleet / "start.toml", [crane_fleet / "data"], "R", client=client,
                        progress=True)
    bar = capsys.readouterr().err   # one bar over the datasets, as for a fleet run
    n = len(SEEDS)
    assert f"datasets: 100%" in bar and f"{n}/{n}" in bar and f"done={n}, failed=0" in bar
    table = res.write_csv(tmp_path / "per_unit.csv")
    with open(table, newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert [r["dataset"] for r in rows] == [f"unit{s}" for s in SEEDS]
    spec = FilterSpec.load(crane_fleet / "start.toml")
    for row in rows:
        f = crane_fleet / "data" / f"{row['dataset']}.csv"
        alone = tune(spec, read_csv(f), "R", source=str(f))
        assert row["status"] == "ok", row
        for key, value in alone.after.items():
            assert float(row[key]) == value
        assert float(row["log_likelihood_before"]) == alone.log_likelihood_before
        assert float(row["log_likelihood_after"]) == alone.log_likelihood_after


def test_cli_tunes_the_fleet_and_per_unit(crane_fleet, shared, tmp_path, capsys):
    """The command line on its own 2-worker cluster: the shared values equal the library's,
    the per-unit table has one ok row per dataset and a failed one for a bad file (exit
    status 10 + 1); a per-unit output not .csv is refused."""
    spec, data = str(crane_fleet / "start.toml"), str(crane_fleet / "data")
    tuned = tmp_path / "tuned.toml"
    assert main(["tune", spec, data, "-o", str(tuned), "--tune", "R", "--workers", "2"],
                isolate=False) == 0
    back = FilterSpec.load(tuned)
    for name in R_SD:
        assert back.output(name).R == shared.after[f"R:{name}"]
    assert main(["tune", spec, data, "-o", str(tmp_path / "t.toml"), "--per-unit"],
                isolate=False) == 2
    assert "give a .csv file name" in capsys.readouterr().err
    table, bad = tmp_path / "per_unit.csv", tmp_path / "zbad.csv"
    bad.write_text("time,s\n0,1\n")
    assert main(["tune", spec, data, str(bad), "-o", str(table), "--tune", "R", "--per-unit",
                 "--workers", "2"], isolate=False) == FAILED_STATUS_BASE + 1
    assert "failed: zbad:" in capsys.readouterr().err
    with open(table, newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert [r["status"] for r in rows] == ["ok"] * len(SEEDS) + ["failed"]
    assert list(rows[0])[:3] == ["dataset", "R:s", "R:phi"]


def test_a_bad_dataset_fails_its_row_or_stops_the_shared_tune(crane_fleet, client, tmp_path,
                                                              capsys):
    bad = tmp_path / "bad.csv"
    bad.write_text("time,s,phi,u\n0,1,2,3\n0.05,oops,2,3\n")
    files = [crane_fleet / "data" / "unit11.csv", bad]
    res = tune_per_unit(crane_fleet / "start.toml", files, "R", client=client, progress=True)
    assert [r["status"] for r in res.rows] == ["ok", "failed"]
    assert "done=1, failed=1" in capsys.readouterr().err
    assert str(bad) in res.rows[1]["error"] and "'oops'" in res.rows[1]["error"], res.rows[1]
    with pytest.raises(DataError, match=r"bad\.csv.*'oops'"):
        tune_fleet(crane_fleet / "start.toml", files, "R", client=client)


def test_cli_tunes_on_a_running_scheduler(crane_fleet, client, shared, tmp_path):
    """``--scheduler ADDRESS`` connects to the (already running) cluster's scheduler, whose
    worker processes tune to the same values."""
    tuned = tmp_path / "tuned.toml"
    assert main(["tune", str(crane_fleet / "start.toml"), str(crane_fleet / "data"), "-o",
                 str(tuned), "--tune", "R", "--scheduler", client.scheduler.address],
                isolate=False) == 0
    back = FilterSpec.load(tuned)
    assert {f"R:{n}": back.output(n).R for n in R_SD} == shared.after
