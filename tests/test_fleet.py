"""Fleets on real Dask schedulers and workers on localhost: ``fmukf run`` over many
datasets equals the single-file ``run`` bit for bit, flags the units with a wrong load
mass by NIS, records a corrupt CSV and a crashing FMU as failures, survives a killed
worker and resumes."""

from __future__ import annotations

import os
import re
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import tomlkit

from fmukf.cli import main
from fmukf.fleet import FAILED_STATUS_BASE, run_fleet
from fmukf.fleet.run import IN_FLIGHT_PER_THREAD
from fmukf.fleet.summary import read_summary
from fmukf.io import write_csv

DT = 0.02
STOP = 2.0
NOISE = {"s": 0.005, "phi": 0.005}
UNITS = 20
ODD = {"unit20": 45.0, "unit21": 45.0}
"""Units whose load mass differs from the filter model's 20 kg."""

pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning")


@pytest.fixture(scope="module")
def fleet(tmp_path_factory):
    """The crane FMU, a tuned UKF spec, 22 datasets (two odd) and their serial estimates."""
    from fmukf.examples import double_pendulum
    from fmukf.simulate import simulate

    d = tmp_path_factory.mktemp("fleet")
    shutil.copy(double_pendulum(), d / "crane.fmu")
    data = d / "data"
    data.mkdir()
    names = [f"unit{i:02d}" for i in range(UNITS)] + list(ODD)
    for i, name in enumerate(sorted(names)):
        seed = 100 + i
        table = simulate(d / "crane.fmu", stop=STOP, sample_time=DT, seed=seed,
                         inputs={"u": f"prbs(amplitude=5, period=0.5, seed={seed}, order=5)"},
                         noise=NOISE, integrator="rk4", step=0.005,
                         parameters={"m_load": ODD.get(name, 20.0)})
        write_csv(data / f"{name}.csv", table)
    assert main(["init", str(d / "crane.fmu"), "-o", str(d / "ukf.toml"), "--sample-time",
                 str(DT), "--integrator", "rk4", "--step", "0.005"], isolate=False) == 0
    doc = tomlkit.parse((d / "ukf.toml").read_text())
    for name, table in doc["states"].items():
        table["Q"] = 1e-8 if name.endswith((".s", ".phi")) else 1e-5
        table["P0"] = 0.01
    for name, table in doc["outputs"].items():
        table["R"] = NOISE[name] ** 2
    (d / "ukf.toml").write_text(tomlkit.dumps(doc))
    serial = d / "serial"
    serial.mkdir()
    for f in sorted(data.glob("*.csv")):
        assert main(["run", str(d / "ukf.toml"), str(f), "-o", str(serial / f.name)],
                    isolate=False) == 0
    return d


def _same_as_serial(fleet, out: Path, names) -> None:
    for name in names:
        assert (out / "estimates" / f"{name}.csv").read_bytes() == \
            (fleet / "serial" / f"{name}.csv").read_bytes(), name


def test_fleet_run_equals_serial_run_and_flags_the_odd_units(fleet, tmp_path):
    data = tmp_path / "data"
    shutil.copytree(fleet / "data", data)
    (data / "corrupt.csv").write_text("time,u,s,phi\n0,0,0.1,0.2\n0.02,0,0.1\n")
    proc = subprocess.run([sys.executable, "-m", "fmukf", "run", str(fleet / "ukf.toml"),
                           str(data), "-o", str(tmp_path / "out"), "--workers", "2"],
                          capture_output=True, text=True, timeout=120)
    # one failed dataset: exit status 10 + 1, its message on stderr and in the summary
    assert proc.returncode == FAILED_STATUS_BASE + 1, proc.stderr
    assert "corrupt" in proc.stderr and "line 3" in proc.stderr
    names = sorted(p.stem for p in (fleet / "data").glob("*.csv"))
    _same_as_serial(fleet, tmp_path / "out", names)
    assert not (tmp_path / "out" / "estimates" / "corrupt.csv").exists()
    rows = {r["dataset"]: r for r in read_summary(tmp_path / "out")}
    assert set(rows) == {*names, "corrupt"}
    assert rows["corrupt"]["status"] == "failed"
    assert rows["corrupt"]["error"] == (f"{data / 'corrupt.csv'}, line 3: 3 cells, but the "
                                        f"header has 4 columns")
    assert {n for n, r in rows.items() if r["nis_outlier"]} == set(ODD)
    # the summary's figures are the serial run's: NIS from the estimates file, RMSE
    from fmukf.io import read_csv

    est = read_csv(fleet / "serial" / "unit03.csv")
    t = est["time"]
    after = t >= t[0] + 0.2 * (t[-1] - t[0])   # after settling, as `fmukf run` prints it
    assert rows["unit03"]["mean_nis"] == pytest.approx(np.nanmean(est["nis"][after]), rel=1e-12)
    assert rows["unit03"]["rmse:prismatic.s"] < 0.01
    assert rows["unit03"]["status"] == "ok" and rows["unit03"]["samples"] == 101
    import pyarrow.parquet as pq

    table = pq.read_table(tmp_path / "out" / "summary.parquet").to_pydict()
    assert table["dataset"] == [r for r in rows] and table["nis_outlier"].count(True) == 2
    # the fleet report: sorted NIS and RMSE, the outliers and two typical units in detail
    assert main(["report", str(tmp_path / "out")], isolate=False) == 0
    report = tmp_path / "out" / "report"
    page = (report / "index.html").read_text()
    detailed = sorted(p.parent.name for p in report.glob("datasets/*/index.html"))
    assert set(ODD) < set(detailed) and len(detailed) == len(ODD) + 2
    links = [re.search(r'<td>(\w+)</td><td>(\w+)</td>.*<a href="([^"]+)"', row).groups()
             for row in page.split("<tr")[2:] if "<a href" in row]
    assert len(links) == len(names) and page.count("<tr") == len(names) + 2
    for name, status, href in links:
        assert (report / href).is_file() and (name in detailed) == href.endswith("index.html")
    assert "NIS outliers: unit20, unit21" in page and (report / "fleet.png").stat().st_size


def _kill_a_busy_worker(client, killed: list) -> None:
    pids = client.run(os.getpid)   # asked before: the kill follows the look at once
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline:
        busy = {w: keys for w, keys in client.processing().items() if keys}
        if busy:
            address, keys = max(busy.items(), key=lambda item: len(item[1]))
            pid = pids[address]
            os.kill(pid, signal.SIGKILL)
            killed.append((pid, keys))
            return
        time.sleep(0.02)


def test_killed_worker_is_replaced_and_resume_does_only_the_missing(fleet, tmp_path, capsys,
                                                                    monkeypatch):
    from distributed import Client, LocalCluster

    import fmukf.io

    names = sorted(p.stem for p in (fleet / "data").glob("*.csv"))
    out = tmp_path / "out"
    # files this (the client's) process writes; the workers are processes of their own
    written_here: list[Path] = []
    write_csv_here = fmukf.io.write_csv
    monkeypatch.setattr(fmukf.io, "write_csv", lambda path, columns: (
        written_here.append(Path(path)), write_csv_here(path, columns))[1])
    with LocalCluster(n_workers=2, threads_per_worker=1, dashboard_address=":0") as cluster, \
            Client(cluster) as client:
        killed: list = []
        killer = threading.Thread(target=_kill_a_busy_worker, args=(client, killed))
        killer.start()
        result = run_fleet(fleet / "ukf.toml", [fleet / "data"], out, client=client, echo=str)
        killer.join()
        assert killed, "no worker was busy"
        assert result.failed == 0 and result.ran == len(names)
        _same_as_serial(fleet, out, names)
        # the workers see the client's disk: they wrote every estimates file, the client
        # only the summary; the run's marker file is gone (the folder's own stays)
        assert not [p for p in written_here if p.parent.name == "estimates"]
        assert sorted(p.name for p in out.iterdir()) == [".fmukf-fleet", "estimates",
                                                         "summary.csv", "summary.parquet"]
        # the killed worker's datasets were done by another one (but for one it may have
        # finished in the instant before the kill)
        pid, keys = killed[0]
        rows = [r for r in result.rows for k in keys if k.startswith(f"fmukf-{r['dataset']}-")]
        assert len(rows) == len(keys) and all(r["status"] == "ok" for r in rows)
        assert any(not r["worker"].endswith(f":{pid}") for r in rows), (pid, rows)
        # Ctrl-C (SIGINT to the whole process group) stops a run: what finished is kept, no
        # partial file; --resume does only the rest
        stopped = tmp_path / "stopped"
        proc = subprocess.Popen([sys.executable, "-m", "fmukf", "run", str(fleet / "ukf.toml"),
                                 str(fleet / "data"), "-o", str(stopped), "--workers", "1"],
                                start_new_session=True, stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, text=True)
        deadline = time.monotonic() + 60
        # the worker writes a file before the client records it; one worker thread holds at
        # most IN_FLIGHT_PER_THREAD tasks and the client submits the next only after recording
        # one, so one file more than that window means at least one is recorded
        window = IN_FLIGHT_PER_THREAD
        while proc.poll() is None and time.monotonic() < deadline \
                and len(list((stopped / "estimates").glob("*.csv"))) <= window:
            time.sleep(0.01)
        assert proc.poll() is None, "the run ended before it could be interrupted"
        os.killpg(proc.pid, signal.SIGINT)
        _, err = proc.communicate(timeout=60)
        assert proc.returncode == 130, err
        assert "interrupted; the finished datasets are kept" in err
        done = sorted(p.name for p in (stopped / "estimates").iterdir())
        assert 0 < len(done) < len(names) and all(n.endswith(".csv") for n in done)
        assert sorted(f"{r['dataset']}.csv" for r in read_summary(stopped)) == done
        again = run_fleet(fleet / "ukf.toml", [fleet / "data"], stopped, client=client,
                          resume=True, echo=str, progress=True)
        bar = capsys.readouterr().err
        rest = len(names) - len(done)
        assert "datasets" in bar and f"{rest}/{rest}" in bar and "failed=0" in bar
        assert (again.ran, again.skipped, again.failed) == (rest, len(done), 0)
        _same_as_serial(fleet, stopped, names)
        assert [r["dataset"] for r in read_summary(stopped)] == names
        # a Parquet dataset partitioned by unit: one dataset per unit, Parquet estimates
        import pyarrow as pa
        import pyarrow.parquet as pq

        from fmukf.io import read_csv

        parts = []
        for name in names[:2]:
            table = read_csv(fleet / "data" / f"{name}.csv")
            parts.append(pa.table({"unit": [name] * len(table["time"]), **table}))
        pq.write_to_dataset(pa.concat_tables(parts), tmp_path / "fleet.pq",
                            partition_cols=["unit"])
        units = run_fleet(fleet / "ukf.toml", [tmp_path / "fleet.pq"], tmp_path / "units",
                          client=client, echo=str)
        # smoothing on the workers: the same columns as Estimator.run(smooth=True) here
        # ... where the workers do not see the client's disk (no marker file), the client
        # writes the estimates
        two = [fleet / "data" / f"{name}.csv" for name in names[:2]]
        with monkeypatch.context() as m:
            m.setattr(Path, "touch", lambda self, *args, **kwargs: None)
            smoothed = run_fleet(fleet / "ukf.toml", two, tmp_path / "smoothed", client=client,
                                 echo=str, smooth=True)
        assert sorted(p for p in written_here if p.parent.name == "estimates") == \
            [tmp_path / "smoothed" / "estimates" / p.name for p in two]
        # fixed-lag smoothing and the predict-first convention reach the workers too
        lagged = run_fleet(fleet / "ukf.toml", two, tmp_path / "lagged", client=client,
                           echo=str, lag=4, first="predict")
    assert smoothed.failed == 0 and lagged.failed == 0
    from fmukf.estimator import Estimator

    est = Estimator.from_spec(fleet / "ukf.toml")
    for path in two:
        ref = est.run(read_csv(path), smooth=True).to_table()
        got = read_csv(tmp_path / "smoothed" / "estimates" / path.name)
        smooth_cols = [k for k in ref if k.endswith((":smoothed", ":smoothed_sd"))]
        assert smooth_cols and all(np.allclose(got[k], ref[k], rtol=1e-12, atol=0)
                                   for k in smooth_cols)
        ref = est.run(read_csv(path), lag=4, first="predict").to_table()
        got = read_csv(tmp_path / "lagged" / "estimates" / path.name)
        assert list(got) == list(ref) and all(
            np.allclose(got[k], ref[k], rtol=1e-12, atol=0, equal_nan=True) for k in ref)
    assert [r["dataset"] for r in units.rows] == names[:2] and units.failed == 0
    for name in names[:2]:
        est, ref = (read_csv(tmp_path / "units" / "estimates" / f"{name}.parquet"),
                    read_csv(fleet / "serial" / f"{name}.csv"))
        assert list(est) == list(ref)
        assert all(np.array_equal(est[k], ref[k], equal_nan=True) for k in ref)


def test_a_crashing_fmu_is_retried_then_recorded_failed(tmp_path, capsys):
    from conftest import build_test_fmu

    fmu = build_test_fmu("crash_derivatives", 2)
    t = np.arange(0.0, 2.0, 0.01)
    write_csv(tmp_path / "log.csv", {"time": t, "u": 0 * t, "y": np.cos(2 * t)})
    assert main(["init", str(fmu), "-o", str(tmp_path / "f.toml"), "--integrator", "rk4"],
                isolate=False) == 0
    status = main(["run", str(tmp_path / "f.toml"), str(tmp_path / "log.csv"), "-o",
                   str(tmp_path / "out"), "--workers", "1", "--retries", "1"], isolate=False)
    assert status == FAILED_STATUS_BASE + 1
    (row,) = read_summary(tmp_path / "out")
    assert row["status"] == "failed"
    assert re.search(r"worker estimating it died 2 times \(worker process \d+ was killed by "
                     r"signal 11 \(SIGSEGV\)\)", row["error"]), row["error"]
    assert "log: " in capsys.readouterr().err
    assert not any((tmp_path / "out" / "estimates").iterdir())


def _wait_for_workers(address: str, n: int) -> None:
    """Until the scheduler at ``address`` has ``n`` workers (at most 120 s): the run's own
    10 s wait is for a user's cluster, not for workers a loaded test machine is starting."""
    from distributed import Client

    with Client(address, timeout=60) as client:
        client.wait_for_workers(n, timeout=120)


def _start(args, cwd: Path, env) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "dask", *args], cwd=cwd, env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)


def test_scheduler_address_with_workers_in_their_own_folder(fleet, tmp_path):
    """Workers in a folder of their own (their cwd and temp folder) get the FMU and the
    data with the tasks."""
    own = tmp_path / "workers"
    own.mkdir()
    env = {**os.environ, "TMPDIR": str(own)}
    scheduler = _start(["scheduler", "--host", "127.0.0.1", "--port", "0",
                        "--dashboard-address", ":0"], own, env)
    procs = [scheduler]
    try:
        address = None
        deadline = time.monotonic() + 60
        while address is None and time.monotonic() < deadline:
            line = scheduler.stderr.readline()
            found = re.search(r"Scheduler at:\s+(tcp://\S+)", line)
            address = found.group(1) if found else None
        assert address, "the scheduler did not start"
        procs += [_start(["worker", address, "--nthreads", "1", "--no-dashboard"], own, env)
                  for _ in range(2)]
        _wait_for_workers(address, 2)   # a loaded machine starts them slowly
        client_dir = tmp_path / "client"
        shutil.copytree(fleet / "data", client_dir / "data")
        names = sorted(p.stem for p in (fleet / "data").glob("*.csv"))[:6]
        files = [str(client_dir / "data" / f"{n}.csv") for n in names]
        status = main(["run", str(fleet / "ukf.toml"), *files, "-o", str(client_dir / "out"),
                       "--scheduler", address], isolate=False)
        assert status == 0
        _same_as_serial(fleet, client_dir / "out", names)
        import psutil

        started = {c.pid for p in procs[1:] for c in psutil.Process(p.pid).children()}
        workers = {int(r["worker"].rsplit(":", 1)[1]) for r in read_summary(client_dir / "out")}
        assert workers and workers <= started
        assert list(own.glob("fmukf-*-*/fleet-*/crane.fmu")), "the FMU was not shipped"
    finally:
        for p in reversed(procs):
            p.terminate()
        for p in procs:
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                p.kill()


def test_fleet_inputs_are_checked_before_any_cluster_starts(fleet, tmp_path, capsys):
    spec = str(fleet / "ukf.toml")
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    for folder in ("a", "b"):
        shutil.copy(fleet / "data" / "unit00.csv", tmp_path / folder)
    pattern = str(tmp_path / "none*.csv")
    cases = [([pattern], f"no data file matches {pattern!r}"),
             ([str(tmp_path / "a"), str(tmp_path / "b")],
              f"two datasets are named 'unit00': {tmp_path / 'a' / 'unit00.csv'} and "
              f"{tmp_path / 'b' / 'unit00.csv'}"),
             ([str(tmp_path)], f"data folder {tmp_path} holds no data files")]
    for data, message in cases:
        assert main(["run", spec, *data, "-o", str(tmp_path / "out")], isolate=False) == 1
        assert message in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


def test_an_interrupted_run_removes_unrecorded_estimates_and_killed_workers_temporaries(
        tmp_path):
    """After an interrupted run: the estimates of datasets submitted but not recorded go
    (a worker may have written them), and so do the temporary files of killed workers'
    writes for this run's datasets (``fmukf.io.atomic_open``'s ``.<name>.<random>.tmp``,
    made here by the same ``tempfile.mkstemp`` call); recorded files, other datasets'
    temporaries and other files stay."""
    import tempfile

    from fmukf.fleet.datasets import Dataset
    from fmukf.fleet.run import _remove_unrecorded

    est = tmp_path / "estimates"
    est.mkdir()
    todo = [Dataset(n, f"{n}.csv", tmp_path / f"{n}.csv") for n in ("a", "b", "unit.7")]
    for name in ("a.csv", "b.csv", "unit.7.csv", "old.csv", ".hidden"):
        (est / name).write_text("x")
    temporaries = {}
    for name in ("a.csv", "unit.7.csv", "old.csv"):
        fd, path = tempfile.mkstemp(prefix=f".{name}.", suffix=".tmp", dir=est)
        os.close(fd)
        temporaries[name] = Path(path).name
    _remove_unrecorded(est, todo, {"key-a": todo[0], "key-u": todo[2]})
    assert sorted(p.name for p in est.iterdir()) == sorted(
        [".hidden", "b.csv", "old.csv", temporaries["old.csv"]])


@pytest.fixture(scope="module")
def hang_case(tmp_path_factory):
    """hang_derivatives (its 100th get derivatives never returns), a log of 200 samples
    and an EKF spec without ``call_timeout``."""
    from conftest import build_test_fmu

    d = tmp_path_factory.mktemp("hang")
    fmu = build_test_fmu("hang_derivatives", 2)
    t = np.arange(0.0, 2.0, 0.01)
    write_csv(d / "log.csv", {"time": t, "u": 0 * t, "y": np.cos(2 * t)})
    assert main(["init", str(fmu), "-o", str(d / "f.toml"), "--integrator", "rk4"],
                isolate=False) == 0
    assert "call_timeout" not in (d / "f.toml").read_text()
    return d


@pytest.mark.parametrize("spec_limit, option", [("call_timeout = 1.5\n", []),
                                                ("", ["--call-timeout", "1.5"])],
                         ids=["spec", "command-line"])
def test_a_hanging_fmi_call_stops_its_worker_and_the_dataset_is_recorded_failed(
        hang_case, tmp_path, spec_limit, option):
    """A worker's FMU call that never returns is over the call limit, the spec's ``[fmu]
    call_timeout`` or, for a spec without one (default 60 s), the command line's
    ``--call-timeout``: the worker's hang watch prints the reason and kills the process,
    the nanny replaces it, and the dataset ends failed like a crash, while the run ends
    (a subprocess with a generous bound: without the watch it would hang)."""
    spec = tmp_path / "f.toml"
    spec.write_text((hang_case / "f.toml").read_text().replace("[fmu]\n",
                                                               f"[fmu]\n{spec_limit}"))
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    proc = subprocess.run([sys.executable, "-m", "fmukf", "run", str(spec),
                           str(hang_case / "log.csv"), "-o", str(tmp_path / "out"),
                           "--workers", "1", "--retries", "0", *option],
                          capture_output=True, text=True, timeout=120,
                          env={**os.environ, "TMPDIR": str(tmp)})
    assert proc.returncode == FAILED_STATUS_BASE + 1, proc.stderr
    reason = (r"HangDerivatives-fmi2-\w+\.fmu: fmi2GetDerivatives(?: \(compiled filter "
              r"core\))? did not return within 1\.5 s \(at t = [0-9.e-]+\)")
    assert re.search(rf"fmukf fleet worker \d+: error: {reason}", proc.stderr), proc.stderr
    (row,) = read_summary(tmp_path / "out")
    assert row["status"] == "failed"
    assert re.fullmatch(rf"{re.escape(str(hang_case / 'log.csv'))}: the Dask worker estimating "
                        rf"it died 1 times \(stopped by its hang watch: {reason}; .*allow longer "
                        rf"calls with --call-timeout S .*\); the dataset was given up",
                        row["error"]), row["error"]
    assert not any((tmp_path / "out" / "estimates").iterdir())
    assert not list(tmp.glob("fmukf-*/fmu_*"))   # no extracted FMU left behind


def test_a_hanging_fmi_call_fails_its_row_of_a_per_unit_tuning(hang_case, tmp_path):
    """``call_timeout`` reaches the workers of a fleet tuning too: the per-unit row of the
    hanging dataset fails, its hang watch's reason naming the 1.5 s limit, not the
    default 60 s."""
    from fmukf.fleet.tune import tune_per_unit

    table = tune_per_unit(hang_case / "f.toml", [hang_case / "log.csv"], "R", workers=1,
                          retries=0, call_timeout=1.5)
    (row,) = table.rows
    assert row["status"] == "failed"
    assert re.search(r"died repeatedly \(stopped by its hang watch: HangDerivatives-fmi2-\w+"
                     r"\.fmu: fmi2GetDerivatives.* did not return within 1\.5 s", row["error"]), \
        row["error"]


def test_a_hang_on_one_thread_of_a_worker_is_stopped_while_another_thread_works(
        fleet, hang_case, tmp_path):
    """One worker process with two threads: one estimates the crane fleet over and over
    (FMI calls all the time, each run's last call marked returned) until the other, hung
    in hang_derivatives, is stopped. Each thread's calls are timed on a breadcrumb of its
    own, so the crane thread's progress hides nothing (on one breadcrumb per process its
    writes would, and its next "returned" mark would for good: the run would never end):
    the watch stops the hung call, and a crane dataset killed with the process names the
    dataset that hung or the kill."""
    import logging

    import dask
    from distributed import Client, LocalCluster

    with dask.config.set({"distributed.scheduler.allowed-failures": 0}):
        cluster = LocalCluster(n_workers=1, threads_per_worker=2, processes=True,
                               dashboard_address=":0", silence_logs=logging.ERROR)
    results: dict = {"crane": []}
    files = sorted((fleet / "data").glob("*.csv"))[:8]

    def crane_runs():
        try:
            while "hang" not in results:
                out = tmp_path / f"crane{len(results['crane'])}"
                results["crane"].append(run_fleet(fleet / "ukf.toml", files, out,
                                                  client=client, echo=lambda line: None))
        except BaseException as exc:  # noqa: BLE001 - reported by the test, not lost
            results["crane error"] = exc

    try:
        with Client(cluster) as client:
            crane = threading.Thread(target=crane_runs)
            crane.start()
            deadline = time.monotonic() + 60
            while not list((tmp_path / "crane0").glob("estimates/*.csv")):
                assert "crane error" not in results, results["crane error"]
                assert time.monotonic() < deadline, "the crane fleet did not start"
                time.sleep(0.05)
            hang = threading.Thread(target=lambda: results.update(hang=run_fleet(
                hang_case / "f.toml", [hang_case / "log.csv"], tmp_path / "hang",
                client=client, call_timeout=1.5, echo=lambda line: None)))
            hang.start()
            hang.join(60)
            stopped = not hang.is_alive()
            results.setdefault("hang", None)   # the crane loop ends either way
            crane.join(60)
            assert stopped, "the hung call was not stopped"
            assert not crane.is_alive()
            assert "crane error" not in results, results["crane error"]
    finally:
        cluster.close()
    (row,) = results["hang"].rows
    assert "(stopped by its hang watch: HangDerivatives" in row["error"], row["error"]
    rows = [r for res in results["crane"] for r in res.rows]
    for r in rows:
        assert r["status"] == "ok" or re.search(
            r"died \((stopped by the hang watch for dataset log, on another thread of the "
            r"worker: HangDerivatives|worker process \d+ was killed by signal 9 \(SIGKILL\))",
            r["error"]), r["error"]


def test_a_worker_idle_after_a_failed_dataset_is_not_taken_for_hung(tmp_path):
    """reads_resources shipped without its resources/gain.txt: fmi2Instantiate fails, so
    the dataset fails with the FMU's reason. The task's FMI work is over then, so its
    thread's last call counts as returned: with a call limit of 0.5 s, the worker idle
    for 3 s afterwards is neither stopped nor reported by its hang watch (where the
    failed call counted as still running, the watch killed the idle worker within about
    0.5 s of the task's end)."""
    import logging
    import zipfile

    import dask
    from conftest import build_test_fmu
    from distributed import Client, LocalCluster

    from fmukf.fleet.deaths import HANG_TOPIC

    fmu = build_test_fmu("reads_resources", 2)
    assert main(["init", str(fmu), "-o", str(tmp_path / "f.toml")], isolate=False) == 0
    broken = tmp_path / "broken.fmu"
    with zipfile.ZipFile(fmu) as src, zipfile.ZipFile(broken, "w") as dst:
        for item in src.infolist():
            if not item.filename.endswith("gain.txt"):
                dst.writestr(item, src.read(item))
    spec = tmp_path / "f.toml"
    doc = tomlkit.parse(spec.read_text())
    doc["fmu"]["path"] = str(broken)   # init may write the path relative to the spec
    spec.write_text(tomlkit.dumps(doc))
    t = np.arange(0.0, 0.5, 0.05)
    write_csv(tmp_path / "log.csv", {"time": t, "u": 0 * t, "y": 0 * t})

    with dask.config.set({"distributed.scheduler.allowed-failures": 0}):
        cluster = LocalCluster(n_workers=1, threads_per_worker=1, processes=True,
                               dashboard_address=":0", silence_logs=logging.ERROR)
    try:
        with Client(cluster) as client:
            before = client.run(os.getpid)
            result = run_fleet(spec, [tmp_path / "log.csv"], tmp_path / "out", client=client,
                               call_timeout=0.5, echo=lambda line: None)
            (row,) = result.rows
            assert row["status"] == "failed" and "cannot open the gain table" in row["error"], \
                row["error"]
            time.sleep(3.0)
            assert client.get_events(HANG_TOPIC) == ()
            assert client.run(os.getpid) == before
    finally:
        cluster.close()
