"""Worker processes end with their parent, and a death mid-write leaves nothing behind.

Real processes killed with SIGKILL (issue 19, items 12 and 13):

- ``fmukf run``'s supervisor killed: its worker (no watchdog any more) must end within
  a second and write nothing; an isolated model's worker likewise when the Python
  process that uses it is killed, whichever thread loaded the model; a fleet client
  killed: its local Dask cluster's processes must end, even a worker busy in code that
  holds the GIL (Dask's own watch of its parent is a Python thread);
- the worker killed while it writes the output: the one-line message names the output
  being written (not the FMU's last FMI call), and the partial temporary file is gone;
  a temporary file left by processes that all died is removed by the next write into
  that folder, and nothing else is.

The filter runs a first-order lag (the gain_fixed test FMU, EKF) over 100 000 samples:
long enough to be killed in the middle of its work or of its output's write (about
9 MB of CSV), short enough for seconds per test.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import psutil
import pytest

from conftest import build_test_fmu

pytestmark = pytest.mark.skipif(sys.platform == "win32", reason="POSIX signals and pids")

ROWS = 100_000
DT = 0.01


@pytest.fixture(scope="module")
def lag(tmp_path_factory) -> Path:
    """A folder with ``f.toml`` (EKF on gain_fixed, RK4), ``big.csv`` (:data:`ROWS` samples)
    and ``small.csv`` (100 samples)."""
    import shutil

    from fmukf.cli import main

    d = tmp_path_factory.mktemp("lag")
    shutil.copy(build_test_fmu("gain_fixed", 2), d / "lag.fmu")
    assert main(["init", str(d / "lag.fmu"), "-o", str(d / "f.toml"), "--algorithm", "ekf",
                 "--sample-time", str(DT), "--integrator", "rk4", "--step", str(DT)],
                isolate=False) == 0
    # the constant y is no output of the lag: the gate rejects it throughout, which is not
    # what these tests are about (no recovery, so no warning beside the lines they read)
    spec = d / "f.toml"
    spec.write_text(spec.read_text().replace("[filter.options]\n",
                                             "[filter.options]\ngate_limit = 1000000\n", 1))
    rng = np.random.default_rng(0)
    for name, n in (("big.csv", ROWS), ("small.csv", 100)):
        t = np.arange(n) * DT
        u = np.sign(np.sin(0.5 * t))
        y = 0.5 + rng.normal(scale=0.01, size=n)
        (d / name).write_text("time,u,y\n" + "".join(
            f"{a!r},{b!r},{c!r}\n" for a, b, c in zip(t.tolist(), u.tolist(), y.tolist())))
    return d


@pytest.fixture
def dirs(tmp_path, lag):
    """``(work folder holding the lag case, private temp folder)``."""
    import shutil

    work, tmp = tmp_path / "work", tmp_path / "tmp"
    shutil.copytree(lag, work)
    tmp.mkdir()
    return work, tmp


def _env(tmp: Path) -> dict:
    env = {k: v for k, v in os.environ.items() if k != "FMUKF_ISOLATE"}
    env["TMPDIR"] = str(tmp)
    return env


def _start(args, work: Path, tmp: Path) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "fmukf", *map(str, args)], cwd=work,
                            env=_env(tmp), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, start_new_session=True)


def _wait_for(condition, what: str, proc: subprocess.Popen | None = None, limit: float = 60.0):
    deadline = time.monotonic() + limit
    while True:
        value = condition()
        if value:
            return value
        if proc is not None and proc.poll() is not None:
            raise AssertionError(f"the command ended (status {proc.returncode}) before {what}: "
                                 f"{proc.stderr.read()}")
        if time.monotonic() > deadline:
            raise AssertionError(f"no {what} within {limit:g} s")
        time.sleep(0.005)


def _worker_of(proc: subprocess.Popen) -> psutil.Process | None:
    """The supervisor's worker: ``spawn``-ed (not multiprocessing's resource tracker) or
    forked (the command line's own process: its command line)."""
    try:
        parent = psutil.Process(proc.pid)
        children, own = parent.children(), parent.cmdline()
    except psutil.NoSuchProcess:
        return None
    for child in children:
        try:
            line = child.cmdline()
            if "spawn_main" in " ".join(line) or line == own:
                return child
        except psutil.NoSuchProcess:
            pass
    return None


def _ended(process: psutil.Process) -> bool:
    """Gone, or a zombie (dead; its new parent has not reaped it yet)."""
    try:
        return process.status() == psutil.STATUS_ZOMBIE
    except psutil.NoSuchProcess:
        return True


def _seconds_until_ended(processes, limit: float) -> float | None:
    """Seconds until every one of ``processes`` has ended, None if not within ``limit``."""
    start = time.monotonic()
    while time.monotonic() - start < limit:
        if all(_ended(p) for p in processes):
            return time.monotonic() - start
        time.sleep(0.005)
    return None


def _kill_all(processes) -> None:
    for p in processes:
        try:
            p.kill()
        except psutil.NoSuchProcess:
            pass


def _temporaries(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir() if p.name.endswith(".tmp"))


# ---- item 12: a worker ends with its parent ------------------------------------------------


def test_a_killed_supervisor_takes_its_worker_with_it_and_nothing_is_written(dirs):
    work, tmp = dirs
    proc = _start(["run", "f.toml", "big.csv", "-o", "est.csv"], work, tmp)
    worker = None
    try:
        worker = _wait_for(lambda: _worker_of(proc), "worker", proc)
        # the worker has loaded the FMU (past its start): the filter run is ahead of it
        _wait_for(lambda: list(tmp.glob(f"fmukf-{worker.pid}-*/fmu_*")), "extracted FMU", proc)
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=10)
        took = _seconds_until_ended([worker], 1.0)
        assert took is not None, "the worker runs on, unsupervised, after its supervisor died"
        time.sleep(0.5)
        assert not (work / "est.csv").exists()
        assert _temporaries(work) == []
    finally:
        if worker is not None:
            _kill_all([worker])
        proc.kill()
        proc.communicate()


SCRIPT_MODEL = """
import sys, threading, time
import numpy as np
from fmukf.models import load_fmu_model


def spin(model):
    x, u = np.zeros(1), np.ones(1)
    while True:   # FMU work, until someone stops this process
        x = model.propagate(x, u, 0.0, 0.01)


if __name__ == "__main__":
    made = []
    load = lambda: made.append(load_fmu_model(sys.argv[1], isolate=True, integrator="rk4",
                                              step=0.01))
    if sys.argv[2] == "thread":   # loaded by a thread that has ended when the model works
        thread = threading.Thread(target=load)
        thread.start()
        thread.join()
    else:
        load()
    model = made[0]
    print(model.worker_pid, flush=True)
    model.call(spin)
"""


@pytest.mark.parametrize("loaded_by", ["main", "thread"])
def test_an_isolated_models_worker_ends_with_the_python_process(tmp_path, loaded_by):
    """The worker is busy in the model's FMU (a request that never returns) when the
    Python process that uses it is killed: it must end too, not spin on forever."""
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    script = tmp_path / "script.py"
    script.write_text(SCRIPT_MODEL)
    fmu = build_test_fmu("gain_fixed", 2)
    proc = subprocess.Popen([sys.executable, str(script), str(fmu), loaded_by], cwd=tmp_path,
                            env=_env(tmp), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, start_new_session=True)
    worker = None
    try:
        line = proc.stdout.readline()
        assert line.strip().isdigit(), proc.stderr.read()
        worker = psutil.Process(int(line))
        time.sleep(0.3)   # the worker is in spin()
        assert not _ended(worker)
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=10)
        assert _seconds_until_ended([worker], 1.0) is not None, \
            "the isolated model's worker runs on after the process that used it died"
    finally:
        if worker is not None:
            _kill_all([worker])
        proc.kill()
        proc.communicate()


SCRIPT_FORKED = """
import os, sys, time
from fmukf.isolation import lifeline

if sys.argv[1] == "watch":
    lifeline._set_pdeathsig = lambda: False   # as where the kernel has no such signal
read_end, write_end = os.pipe()
parent = os.getpid()
pid = os.fork()
if pid == 0:
    os.close(write_end)
    how = lifeline.die_with(parent, read_end)
    print(os.getpid(), how, flush=True)
    time.sleep(60)
    os._exit(0)
os.close(read_end)
time.sleep(60)
"""


@pytest.mark.parametrize("how", ["pdeathsig", "watch"])
def test_a_forked_worker_ends_with_its_parent(tmp_path, how):
    """The command line forks its worker (no multiprocessing parent): killed, the parent
    takes the worker with it, by the kernel's signal or, where there is none, the pipe."""
    script = tmp_path / "script.py"
    script.write_text(SCRIPT_FORKED)
    proc = subprocess.Popen([sys.executable, str(script), how], cwd=tmp_path,
                            env=_env(tmp_path), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, start_new_session=True)
    worker = None
    try:
        line = proc.stdout.readline().split()
        assert len(line) == 2 and line[1] == how, proc.stderr.read()
        worker = psutil.Process(int(line[0]))
        assert not _ended(worker)
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=10)
        assert _seconds_until_ended([worker], 1.0) is not None, \
            "the forked worker runs on after its parent died"
    finally:
        if worker is not None:
            _kill_all([worker])
        proc.kill()
        proc.communicate()


SCRIPT_FLEET = """
import os, sys, time
import psutil
from fmukf.fleet.cluster import fleet_client


def hold_the_gil(marker):
    import re
    open(marker, "w").close()
    # a long match in C that never releases the GIL: no Python thread of this process runs
    return re.match(r"(a|aa)+$", "a" * 40 + "b")


if __name__ == "__main__":
    with fleet_client(workers=1) as client:
        busy = client.submit(hold_the_gil, sys.argv[1])
        while not os.path.exists(sys.argv[1]):
            time.sleep(0.01)
        processes = psutil.Process().children(recursive=True)
        print(*[p.pid for p in processes], flush=True)
        busy.result()
"""


def test_a_killed_fleet_client_leaves_no_cluster_process_running(tmp_path):
    """The fleet's local cluster: its worker and every other process the client started
    end once the client is killed, even while a task holds the GIL."""
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    script = tmp_path / "client.py"
    script.write_text(SCRIPT_FLEET)
    marker = tmp_path / "task-started"
    proc = subprocess.Popen([sys.executable, str(script), str(marker)], cwd=tmp_path,
                            env=_env(tmp), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, start_new_session=True)
    processes = []
    try:
        line = proc.stdout.readline()
        pids = [int(p) for p in line.split()]
        assert pids, proc.stderr.read()
        processes = [psutil.Process(p) for p in pids]
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=10)
        assert _seconds_until_ended(processes, 5.0) is not None, \
            f"left running: {[p.cmdline() for p in processes if not _ended(p)]}"
    finally:
        _kill_all(processes)
        proc.kill()
        proc.communicate()


# ---- item 13: a death mid-write --------------------------------------------------------------


def test_a_worker_killed_while_writing_is_named_as_such_and_leaves_no_partial_file(dirs):
    work, tmp = dirs
    proc = _start(["run", "f.toml", "big.csv", "-o", "est.csv"], work, tmp)
    try:
        worker = _wait_for(lambda: _worker_of(proc), "worker", proc)
        _wait_for(lambda: _temporaries(work), "temporary output file", proc)
        worker.kill()
        _, err = proc.communicate(timeout=60)
    finally:
        proc.kill()
    assert proc.returncode == 1, err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("fmukf run: error: "), lines[0]
    assert "SIGKILL while writing est.csv" in lines[0], lines[0]
    assert "crashed" not in lines[0] and "fmi2" not in lines[0], lines[0]   # not the FMU's
    assert not (work / "est.csv").exists()
    assert _temporaries(work) == []
    assert list(tmp.iterdir()) == []


def test_the_next_write_removes_the_partial_file_of_dead_processes_and_nothing_else(dirs):
    """Supervisor and worker killed together mid-write: nobody was left to remove the
    partial file. The next run writing into that folder removes it; a file of the same
    name with a live process's pid, one without a pid (another program's or an older
    fmukf's), a link named like a stale one, the same name in another folder, another
    user's file of that name (as root only) and other files stay."""
    work, tmp = dirs
    proc = _start(["run", "f.toml", "big.csv", "-o", "est.csv"], work, tmp)
    try:
        worker = _wait_for(lambda: _worker_of(proc), "worker", proc)
        (stale,) = _wait_for(lambda: _temporaries(work), "temporary output file", proc)
        os.killpg(proc.pid, signal.SIGKILL)   # both at once: no clean-up
        proc.communicate(timeout=60)
    finally:
        proc.kill()
    assert _seconds_until_ended([worker], 5.0) is not None
    assert _temporaries(work) == [stale] and f"-{worker.pid}-" in stale
    keep = work / "precious.txt"
    keep.write_text("mine")
    live = stale.replace(f"-{worker.pid}-", f"-{os.getpid()}-")
    (work / live).write_text("a live process's")
    (work / ".est.csv.ab3x_k9q.tmp").write_text("no pid in the name")
    (work / "notes.tmp").write_text("notes")
    link = stale.replace(".tmp", "x.tmp").replace(".est.csv.", ".other.csv.")
    (work / link).symlink_to(keep)
    (work / "other").mkdir()
    (work / "other" / stale).write_text("another folder")
    expected = sorted([live, ".est.csv.ab3x_k9q.tmp", "notes.tmp", link])
    if os.geteuid() == 0:   # another user's file of a dead process's name
        someone = stale.replace(".est.csv.", ".theirs.csv.")
        (work / someone).write_text("theirs")
        os.chown(work / someone, 65534, 65534)
        expected = sorted([*expected, someone])
    out = subprocess.run([sys.executable, "-m", "fmukf", "run", "f.toml", "small.csv", "-o",
                          "est.csv"], cwd=work, env=_env(tmp), capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0, out.stderr
    assert _temporaries(work) == expected
    assert keep.read_text() == "mine" and (work / "other" / stale).exists()
    assert (work / "est.csv").stat().st_size > 0
