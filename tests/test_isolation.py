"""A crashing FMU does not take the user's process down.

The crash_* test FMUs (tests/fmus/crash_*, tests/fmus/shared/crash.c) write to a
null pointer or call abort() inside instantiate, get FMU state or the 200th get
derivatives. The command line runs FMU work in a worker process: it must exit
with one line naming the FMU, the FMI function, the signal and the simulation
time, and leave nothing in its (private) temp directory. A Python caller with
``isolate=True`` gets :class:`FMUCrashError` and goes on. A plant that does not
crash gives the same numbers, bit for bit, isolated or not.
"""

from __future__ import annotations

import dataclasses
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from conftest import build_test_fmu
from fmukf.errors import FMUCrashError, FMUError, SpecError

# RK4 with step h makes 4 get-derivatives calls per step, the last at the step's end:
# call 200 is the last stage of step 50, at t = 50 h (nothing else asks for derivatives)
H = 0.01
T_CALL_200 = 50 * H
DERIVATIVES = {2: "fmi2GetDerivatives", 3: "fmi3GetContinuousStateDerivatives"}
INSTANTIATE = {2: "fmi2Instantiate", 3: "fmi3InstantiateModelExchange"}
MESSAGE = re.compile(r"(?P<prog>fmukf \w+): error: (?P<fmu>\S+\.fmu) crashed with (?P<sig>SIG\w+) "
                     r"in (?P<fn>\w+) (at t = (?P<t>\S+)|\(before the simulation started\)); "
                     r"its worker process ended and the extracted files were removed")


def fmukf(args, tmp: Path, cwd: Path, **kwargs):
    """``python -m fmukf ARGS`` with the private temp directory ``tmp`` (isolation on)."""
    env = {k: v for k, v in os.environ.items() if k != "FMUKF_ISOLATE"}
    env["TMPDIR"] = str(tmp)
    return subprocess.run([sys.executable, "-m", "fmukf", *map(str, args)], cwd=cwd, env=env,
                          capture_output=True, text=True, timeout=120, **kwargs)


@pytest.fixture
def dirs(tmp_path):
    """``(work folder, private temp folder)``."""
    tmp = tmp_path / "tmp"
    work = tmp_path / "work"
    tmp.mkdir()
    work.mkdir()
    return work, tmp


def assert_crash_line(proc, fmu: Path, function: str, sig: str, t: float | None, tmp: Path,
                      prog: str = "fmukf simulate"):
    assert proc.returncode == 1, (proc.returncode, proc.stderr)
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    m = MESSAGE.fullmatch(lines[0])
    assert m, lines[0]
    assert (m["prog"], m["fmu"], m["fn"], m["sig"]) == (prog, fmu.name, function, sig)
    if t is None:
        assert m["t"] is None
    else:
        assert float(m["t"]) == pytest.approx(t, abs=1e-12)
    assert list(tmp.iterdir()) == []


SIM = ["--stop", 1.0, "--sample-time", H, "--integrator", "rk4", "--step", H]


@pytest.mark.parametrize("fmi", [2, 3])
def test_cli_reports_a_segfault_in_instantiate(dirs, fmi):
    work, tmp = dirs
    fmu = build_test_fmu("crash_instantiate", fmi)
    proc = fmukf(["simulate", fmu, *SIM, "-o", "out.csv"], tmp, work)
    assert_crash_line(proc, fmu, INSTANTIATE[fmi], "SIGSEGV", None, tmp)
    assert not (work / "out.csv").exists()


@pytest.mark.parametrize("fmi, plant, sig", [(2, "crash_derivatives", "SIGSEGV"),
                                             (3, "crash_abort", "SIGABRT")])
def test_cli_reports_the_function_signal_and_time_of_a_crash(dirs, fmi, plant, sig):
    work, tmp = dirs
    fmu = build_test_fmu(plant, fmi)
    proc = fmukf(["simulate", fmu, *SIM, "-o", "out.csv"], tmp, work)
    assert_crash_line(proc, fmu, DERIVATIVES[fmi], sig, T_CALL_200, tmp)
    assert not (work / "out.csv").exists()


def test_cli_init_reports_a_segfault_in_get_fmu_state(dirs):
    """The FMU state a Co-Simulation FMU declares is probed at load: the first get FMU state crashes."""
    work, tmp = dirs
    fmu = build_test_fmu("crash_fmu_state", 2)
    proc = fmukf(["init", fmu, "-o", "f.toml", "--integrator", "fmu"], tmp, work)
    assert_crash_line(proc, fmu, "fmi2GetFMUstate", "SIGSEGV", 0.0, tmp, prog="fmukf init")
    assert not (work / "f.toml").exists()


def test_cli_removes_stale_folders_of_dead_processes_only(dirs, crane_fmu2):
    work, tmp = dirs
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                          capture_output=True, text=True).stdout.strip()
    (tmp / f"fmukf-{dead}-x1" / "fmu_left").mkdir(parents=True)
    os.chmod(tmp / f"fmukf-{dead}-x1", 0o700)
    alive = tmp / f"fmukf-{os.getpid()}-x2"
    alive.mkdir(mode=0o700)
    other = tmp / "someone-elses"
    other.mkdir()
    proc = fmukf(["simulate", crane_fmu2, "--stop", 0.1, "--sample-time", 0.05, "-o", "o.csv"],
                 tmp, work)
    assert proc.returncode == 0, proc.stderr
    assert sorted(p.name for p in tmp.iterdir()) == sorted([alive.name, other.name])


def test_cli_ctrl_c_stops_worker_and_parent_without_output(dirs, crane_fmu2):
    """SIGINT to the process group (as a terminal's Ctrl-C): exit 130, one line, no file."""
    work, tmp = dirs
    env = {k: v for k, v in os.environ.items() if k != "FMUKF_ISOLATE"}
    env["TMPDIR"] = str(tmp)
    proc = subprocess.Popen([sys.executable, "-m", "fmukf", "simulate", str(crane_fmu2),
                             "--stop", "1e5", "--sample-time", "0.01", "-o", "o.csv"],
                            cwd=work, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, start_new_session=True)
    deadline = time.monotonic() + 60
    while not any(tmp.glob("fmukf-*/fmu_*")) and time.monotonic() < deadline:
        time.sleep(0.1)  # wait until the worker has extracted the FMU
    time.sleep(0.5)
    os.killpg(proc.pid, signal.SIGINT)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert err.strip() == "fmukf simulate: interrupted; nothing was written"
    assert not (work / "o.csv").exists() and list(work.iterdir()) == []
    assert list(tmp.iterdir()) == []


# ---- the Python API ----------------------------------------------------------------------


@pytest.fixture
def private_tmp(tmp_path, monkeypatch):
    """A private TMPDIR for the worker processes started by the test."""
    import tempfile

    tmp = tmp_path / "tmp"
    tmp.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(tmp))
    return tmp


@pytest.mark.parametrize("plant, fmi, function, sig, t", [
    ("crash_instantiate", 2, "fmi2Instantiate", "SIGSEGV", None),
    ("crash_derivatives", 3, "fmi3GetContinuousStateDerivatives", "SIGSEGV", T_CALL_200),
    ("crash_abort", 2, "fmi2GetDerivatives", "SIGABRT", T_CALL_200),
])
def test_python_caller_survives_a_crash_and_gets_the_error(private_tmp, plant, fmi, function,
                                                           sig, t):
    from fmukf.models import load_fmu_model

    fmu = build_test_fmu(plant, fmi)
    with pytest.raises(FMUCrashError) as info:
        model = load_fmu_model(fmu, isolate=True, integrator="rk4", step=H)
        for k in range(100):
            model.propagate(np.array([1.0, 0.0]), [0.0], k * H, (k + 1) * H)
    err = info.value
    assert isinstance(err, FMUError)
    assert (err.fmu, err.function, err.signal_name) == (fmu.name, function, sig)
    if t is None:
        assert np.isnan(err.time)
    else:
        assert err.time == pytest.approx(t, abs=1e-12)
    assert str(err).count("\n") == 0 and fmu.name in str(err) and sig in str(err)
    if plant != "crash_instantiate":
        with pytest.raises(FMUCrashError):  # the dead model keeps saying so
            model.propagate(np.array([1.0, 0.0]), [0.0], 0.0, H)
    assert list(private_tmp.iterdir()) == []


def test_python_cs_get_fmu_state_crash(private_tmp):
    from fmukf.models import load_fmu_model

    fmu = build_test_fmu("crash_fmu_state", 3)
    with pytest.raises(FMUCrashError, match=r"SIGSEGV in fmi3GetFMUState at t = 0;"):
        model = load_fmu_model(fmu, mode="cs", step=H, isolate=True)  # remembers its state
        model.propagate(np.array([1.0, 0.0]), [0.0], 0.0, H)
    assert list(private_tmp.iterdir()) == []


def test_isolated_model_errors_keep_their_type_and_message(private_tmp, crane_fmu2):
    from fmukf.models import load_fmu_model

    with pytest.raises(FMUError) as inproc:
        load_fmu_model(crane_fmu2, inputs=["nope"])
    with pytest.raises(FMUError) as isolated:
        load_fmu_model(crane_fmu2, isolate=True, inputs=["nope"])
    assert type(isolated.value) is type(inproc.value)
    assert str(isolated.value) == str(inproc.value) and "'nope'" in str(inproc.value)
    assert list(private_tmp.iterdir()) == []


def test_isolated_crane_equals_in_process_bit_for_bit(private_tmp, crane_fmu):
    """The same model code in the worker: propagate, output and both Jacobians, and an
    Estimator run (UKF, RK4 5 ms over 20 ms) through a spec with [fmu] isolate = true."""
    from fmukf import Estimator
    from fmukf.models import load_fmu_model
    from fmukf.simulate import simulate
    from fmukf.spec import FilterSpec

    local = load_fmu_model(crane_fmu, step=0.005)
    remote = load_fmu_model(crane_fmu, step=0.005, isolate=True)
    X = np.random.default_rng(1).normal(scale=0.1, size=(13, 6))
    u = np.array([2.0])
    np.testing.assert_array_equal(remote.propagate(X, u, 0.0, 0.02), local.propagate(X, u, 0.0, 0.02))
    np.testing.assert_array_equal(remote.output(X, u, 0.0), local.output(X, u, 0.0))
    big = np.repeat(X, 10, axis=0)  # beyond the shared buffers: pickled through the pipe
    np.testing.assert_array_equal(remote.propagate(big, u, 0.0, 0.02), local.propagate(big, u, 0.0, 0.02))
    for a, b in zip(remote.propagate_jacobian(X[0], u, 0.0, 0.02),
                    local.propagate_jacobian(X[0], u, 0.0, 0.02)):
        np.testing.assert_array_equal(a, b)
    for a, b in zip(remote.output_jacobian(X[0], u, 0.0), local.output_jacobian(X[0], u, 0.0)):
        np.testing.assert_array_equal(a, b)
    assert remote.state_names == local.state_names and remote.output_names == local.output_names
    np.testing.assert_array_equal(remote.state_nominals, local.state_nominals)
    remote.close()

    data = simulate(crane_fmu, stop=1.0, sample_time=0.02, inputs={"u": "sine(amplitude=5, frequency=0.5)"},
                    noise={"s": 0.01, "phi": 0.01}, seed=4)
    spec = FilterSpec.from_fmu(crane_fmu, algorithm="ukf", sample_time=0.02, integrator="rk4",
                               step=0.005)
    plain = Estimator(spec).run(data).to_table()
    estimator = Estimator(dataclasses.replace(spec, isolate=True))
    assert type(estimator.model).__name__ == "IsolatedModel"
    isolated = estimator.run(data).to_table()
    assert list(isolated) == list(plain)
    for name in plain:
        np.testing.assert_array_equal(isolated[name], plain[name], err_msg=name)
    estimator.model.close()
    # the workers' folders are gone; this process's in-process models keep theirs
    assert [p.name for p in private_tmp.iterdir()
            if not p.name.startswith(f"fmukf-{os.getpid()}-")] == []


def test_spec_isolate_key_is_validated_and_round_trips(tmp_path, crane_fmu2):
    from fmukf.spec import FilterSpec

    spec = FilterSpec.from_fmu(crane_fmu2)
    assert spec.isolate is False
    spec.save(tmp_path / "f.toml")
    text = (tmp_path / "f.toml").read_text()
    assert "isolate = true: run the FMU in a worker process" in text  # the comment
    assert "\nisolate" not in text  # the key only when true
    dataclasses.replace(spec, isolate=True).save(tmp_path / "g.toml")
    assert FilterSpec.load(tmp_path / "g.toml").isolate is True
    (tmp_path / "h.toml").write_text(text.replace('mode = "auto"', 'mode = "auto"\nisolate = "yes"'))
    with pytest.raises(SpecError, match=r"h\.toml.*isolate.*must be true or false, got 'yes'"):
        FilterSpec.load(tmp_path / "h.toml")


def test_no_isolate_runs_in_process_and_help_says_so(dirs):
    """--no-isolate (and FMUKF_ISOLATE=0) run the FMU in the command's own process: the
    crash then ends it by the signal, as documented in --help."""
    work, tmp = dirs
    fmu = build_test_fmu("crash_instantiate", 2)
    proc = fmukf(["simulate", fmu, *SIM, "-o", "out.csv", "--no-isolate"], tmp, work)
    assert proc.returncode == -signal.SIGSEGV
    assert [p.name.startswith("fmukf-") for p in tmp.iterdir()] == [True]  # left behind
    proc = fmukf(["simulate", fmu, *SIM, "-o", "out.csv"], tmp, work)  # cleans it up
    assert proc.returncode == 1 and list(tmp.iterdir()) == []
    helptext = fmukf(["simulate", "--help"], tmp, work).stdout
    assert "--no-isolate" in helptext and "FMUKF_ISOLATE=0" in helptext


def test_export_runs_the_plant_in_a_supervised_worker_and_report_runs_none(dirs):
    """``export`` loads and initializes the plant FMU: like every command that runs FMU
    code it does so in a supervised worker (a crash is one line, no FMU written) and takes
    ``--call-timeout``; ``report`` runs no FMU code and takes neither option."""
    work, tmp = dirs
    proc = fmukf(["init", build_test_fmu("crash_derivatives", 2), "-o", "f.toml"], tmp, work)
    assert proc.returncode == 0, proc.stderr
    fmu = build_test_fmu("crash_instantiate", 2)   # the same variables, crashing at load
    spec = work / "f.toml"
    spec.write_text(re.sub(r'(?m)^path = .*$', f"path = {str(fmu)!r}", spec.read_text()))
    proc = fmukf(["export", "f.toml", "-o", "est.fmu", "--call-timeout", 30], tmp, work)
    assert_crash_line(proc, fmu, INSTANTIATE[2], "SIGSEGV", None, tmp, prog="fmukf export")
    assert not (work / "est.fmu").exists()
    for command, options in (("export", True), ("report", False)):
        helptext = fmukf([command, "--help"], tmp, work).stdout
        assert ("--no-isolate" in helptext) is options
        assert ("--call-timeout" in helptext) is options
    proc = fmukf(["report", "est.csv", "-o", "r", "--no-isolate"], tmp, work)
    assert proc.returncode == 2 and "unrecognized arguments: --no-isolate" in proc.stderr


def test_isolated_estimator_run_reports_data_errors_and_warnings_in_the_caller(private_tmp,
                                                                             crane_fmu2):
    """Estimator.run of an isolated spec runs in the worker; its errors and warnings are
    the caller's, with the in-process type and message."""
    from fmukf import Estimator
    from fmukf.errors import DataError
    from fmukf.spec import FilterSpec

    spec = FilterSpec.from_fmu(crane_fmu2, sample_time=0.02, integrator="rk4", step=0.005)
    data = {"time": 0.04 * np.arange(5), "u": np.zeros(5), "s": np.zeros(5), "phi": np.zeros(5)}
    isolated = Estimator(dataclasses.replace(spec, isolate=True))
    with pytest.warns(RuntimeWarning) as caught_isolated:
        isolated.run(data)
    with pytest.warns(RuntimeWarning) as caught_local:
        Estimator(spec).run(data)
    assert [str(w.message) for w in caught_isolated] == [str(w.message) for w in caught_local]
    del data["phi"]
    with pytest.raises(DataError) as local_error:
        Estimator(spec).run(data)
    with pytest.raises(DataError) as isolated_error:
        isolated.run(data)
    assert str(isolated_error.value) == str(local_error.value)
    isolated.model.close()


def test_breadcrumb_names_the_last_call_and_survives_a_full_table():
    from fmukf.isolation.breadcrumb import SLOTS, Breadcrumb

    crumb = Breadcrumb()
    assert crumb.read() is None
    crumb.enter("a.fmu", "fmi2SetTime")
    crumb.time[0] = 0.25
    crumb.function[0] = crumb.code("b.fmu", "fmi3DoStep")
    last = crumb.read()
    assert (last.fmu, last.function, last.time) == ("b.fmu", "fmi3DoStep", 0.25)
    for k in range(SLOTS + 5):  # more distinct calls than slots: the rest share one
        crumb.enter("c.fmu", f"f{k}")
    assert crumb.read().function == "(an FMI function)"
    crumb.enter("a.fmu", "fmi2SetTime")  # an early code still reads back right
    assert crumb.read().function == "fmi2SetTime"


def test_a_script_that_exits_without_closing_leaves_nothing(dirs, crane_fmu2):
    work, tmp = dirs
    script = work / "script.py"
    script.write_text("import sys\nimport numpy as np\nfrom fmukf.models import load_fmu_model\n"
                      "if __name__ == '__main__':\n"
                      "    m = load_fmu_model(sys.argv[1], isolate=True)\n"
                      "    print(m.propagate(np.zeros(6), [0.0], 0.0, 0.01).shape)\n")
    env = {**os.environ, "TMPDIR": str(tmp)}
    proc = subprocess.run([sys.executable, str(script), str(crane_fmu2)], cwd=work, env=env,
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0 and proc.stdout.strip() == "(6,)", proc.stderr
    assert list(tmp.iterdir()) == []


def test_isolated_commands_keep_usage_and_work_errors(dirs, crane_fmu2):
    """The worker parses and reports: a usage error exits 2, a bad input name 1, each as
    the one line the in-process command prints, and the temp directory stays empty."""
    work, tmp = dirs
    proc = fmukf(["simulate", crane_fmu2, "--stop"], tmp, work)
    assert proc.returncode == 2
    assert proc.stderr.strip() == ("fmukf simulate: error: argument --stop: expected one "
                                   "argument (see --help)")
    proc = fmukf(["simulate", crane_fmu2, "--stop", 1, "--sample-time", 0.1, "--input", "f=1",
                  "-o", "o.csv"], tmp, work)
    assert proc.returncode == 1
    assert proc.stderr.strip() == ("fmukf simulate: error: simulate: 'f' is not an input of the "
                                   "plant (its inputs: u)")
    assert list(tmp.iterdir()) == [] and list(work.iterdir()) == []


@pytest.mark.parametrize("engine", ["on", "off"])
def test_cli_names_a_crash_inside_the_compiled_filter_core(dirs, monkeypatch, engine):
    """``fmukf run``'s UKF (2 states: 5 sigma points x 4 RK4 stages per predict) reaches
    get derivatives call 200 in the 10th predict, at its last stage t = 10 H, inside the
    compiled core (which writes the breadcrumb before each FMI call) or on the Python path."""
    work, tmp = dirs
    fmu = build_test_fmu("crash_derivatives", 2)
    t = np.arange(101) * H
    (work / "data.csv").write_text("time,u,y\n" + "".join(
        f"{float(ti)!r},0.0,{float(np.exp(-0.2 * ti) * np.cos(2 * ti))!r}\n" for ti in t))
    monkeypatch.setenv("FMUKF_ENGINE", engine)
    proc = fmukf(["init", fmu, "-o", "f.toml", "--integrator", "rk4", "--step", H], tmp, work)
    assert proc.returncode == 0, proc.stderr
    proc = fmukf(["run", "f.toml", "data.csv", "-o", "est.csv"], tmp, work)
    assert proc.returncode == 1, proc.stderr
    where = " (compiled filter core)" if engine == "on" else ""
    m = re.fullmatch(rf"fmukf run: error: {re.escape(fmu.name)} crashed with SIGSEGV in "
                     rf"fmi2GetDerivatives{re.escape(where)} at t = (\S+); its worker process "
                     rf"ended and the extracted files were removed", proc.stderr.strip())
    assert m, proc.stderr
    assert float(m[1]) == pytest.approx(10 * H, abs=1e-12)
    assert not (work / "est.csv").exists() and list(tmp.iterdir()) == []
