"""An FMU whose FMI call never returns is stopped, not waited for forever.

The hang_derivatives test FMU (tests/fmus/hang_derivatives, tests/fmus/shared/crash.c)
loops forever in its 100th get derivatives. The supervisor's watchdog
(:mod:`fmukf.isolation.watchdog`) must stop the worker once the call has run longer
than the limit, print one line naming the FMU, the function, the simulation time and
the limit, exit 1, and leave no output and nothing in the temp directory.
"""

from __future__ import annotations

import re

import numpy as np
import pytest

from conftest import build_test_fmu
from fmukf.errors import FMUTimeoutError, SpecError
from fmukf.isolation.breadcrumb import Breadcrumb
from fmukf.isolation.watchdog import Watchdog
from test_isolation import dirs, fmukf, private_tmp  # noqa: F401 - fixtures

# RK4 with step H makes 4 get-derivatives calls per step, the last at the step's end:
# call 100 is the last stage of step 25, at t = 25 H
H = 0.01
T_CALL_100 = 25 * H
LINE = re.compile(r"(?P<prog>fmukf \w+): error: (?P<fmu>\S+\.fmu): (?P<fn>\w+(?: \(compiled "
                  r"filter core\))?) did not return within (?P<limit>\S+) s \(at t = (?P<t>\S+)\); "
                  r"its worker process was stopped and the extracted files were removed; allow "
                  r"longer calls with --call-timeout S or \[fmu\] call_timeout = S \(0: no limit\)")


def assert_timeout_line(proc, fmu, prog, function, limit, t, tmp, work, output):
    assert proc.returncode == 1, (proc.returncode, proc.stderr)
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    m = LINE.fullmatch(lines[0])
    assert m, lines[0]
    assert (m["prog"], m["fmu"], m["fn"]) == (prog, fmu.name, function)
    assert float(m["limit"]) == limit
    if callable(t):
        assert t(float(m["t"])), m["t"]
    else:
        assert float(m["t"]) == pytest.approx(t, abs=1e-12)
    assert not (work / output).exists()
    assert list(tmp.iterdir()) == []


def test_cli_stops_a_hanging_fmi_call_after_the_limit(dirs):  # noqa: F811
    work, tmp = dirs
    fmu = build_test_fmu("hang_derivatives", 2)
    proc = fmukf(["simulate", fmu, "--stop", 1.0, "--sample-time", H, "--integrator", "rk4",
                  "--step", H, "-o", "out.csv", "--call-timeout", 2], tmp, work)
    assert_timeout_line(proc, fmu, "fmukf simulate", "fmi2GetDerivatives", 2.0, T_CALL_100,
                        tmp, work, "out.csv")


def _run_folder(work, tmp):
    """The hang_derivatives FMU, ``data.csv`` (101 samples at H) and ``f.toml`` (RK4 at H)
    in ``work``."""
    fmu = build_test_fmu("hang_derivatives", 2)
    t = np.arange(101) * H
    (work / "data.csv").write_text("time,u,y\n" + "".join(
        f"{float(ti)!r},0.0,{float(np.exp(-0.2 * ti) * np.cos(2 * ti))!r}\n" for ti in t))
    proc = fmukf(["init", fmu, "-o", "f.toml", "--integrator", "rk4", "--step", H], tmp, work)
    assert proc.returncode == 0, proc.stderr
    return fmu


@pytest.mark.parametrize("spec_limit, cli_limit", [(1.5, None), (1000.0, 1.0)],
                         ids=["spec", "command-line-over-spec"])
def test_cli_run_takes_the_limit_from_the_spec_or_the_command_line(dirs, spec_limit,  # noqa: F811
                                                                   cli_limit):
    """``fmukf run``'s UKF (2 states: 5 sigma points x 4 RK4 stages per predict) enters
    get derivatives call 100 in the 5th predict, at its last stage t = 5 H, inside the
    compiled core."""
    work, tmp = dirs
    fmu = _run_folder(work, tmp)
    spec = work / "f.toml"
    spec.write_text(spec.read_text().replace("[fmu]\n", f"[fmu]\ncall_timeout = {spec_limit}\n"))
    extra = [] if cli_limit is None else ["--call-timeout", cli_limit]
    proc = fmukf(["run", "f.toml", "data.csv", "-o", "est.csv", *extra], tmp, work)
    assert_timeout_line(proc, fmu, "fmukf run", "fmi2GetDerivatives (compiled filter core)",
                        cli_limit or spec_limit, 5 * H, tmp, work, "est.csv")


def test_a_hanging_call_on_a_thread_of_the_core_is_stopped(dirs):  # noqa: F811
    """``--threads 2``: the 5 sigma points on two instances of the FMU, whose get derivatives
    calls count together (the second instance's set-up makes some too), so call 100 falls
    in the 5th or 6th predict, at one of its RK4 stage times, made by either thread. A
    worker writes its own breadcrumb cell, which the waiting caller copies into the
    process's, so the watchdog names the call either way."""
    work, tmp = dirs
    fmu = _run_folder(work, tmp)
    proc = fmukf(["run", "f.toml", "data.csv", "-o", "est.csv", "--threads", 2,
                  "--call-timeout", 1.0], tmp, work)
    stage_time = (lambda t: 8 <= round(2 * t / H) <= 12
                  and abs(2 * t / H - round(2 * t / H)) < 1e-9)
    assert_timeout_line(proc, fmu, "fmukf run", "fmi2GetDerivatives (compiled filter core)",
                        1.0, stage_time, tmp, work, "est.csv")


def test_python_caller_gets_a_timeout_error_and_goes_on(private_tmp):  # noqa: F811
    from fmukf.models import load_fmu_model

    fmu = build_test_fmu("hang_derivatives", 3)
    model = load_fmu_model(fmu, isolate=True, integrator="rk4", step=H, call_timeout=1.0)
    with pytest.raises(FMUTimeoutError) as info:
        for k in range(100):
            model.propagate(np.array([1.0, 0.0]), [0.0], k * H, (k + 1) * H)
    err = info.value
    assert (err.fmu, err.function, err.limit) == (fmu.name, "fmi3GetContinuousStateDerivatives",
                                                  1.0)
    assert err.time == pytest.approx(T_CALL_100, abs=1e-12)
    assert "did not return within 1 s" in str(err) and "call_timeout=S" in str(err)
    with pytest.raises(FMUTimeoutError):  # the stopped model keeps saying so
        model.propagate(np.array([1.0, 0.0]), [0.0], 0.0, H)
    model.close()
    assert list(private_tmp.iterdir()) == []
    with pytest.raises(ValueError, match=r"call_timeout must be a number of seconds >= 0"):
        load_fmu_model(fmu, isolate=True, call_timeout=-1)


def test_watchdog_times_only_a_call_that_makes_no_progress():
    """Progress (a new code or time), a returned call (leave) and no limit are never
    stopped; the same call in progress for the limit is, and not a poll earlier."""
    now = [0.0]
    crumb = Breadcrumb()
    crumb.set_limit(10.0)
    dog = Watchdog(crumb, clock=lambda: now[0])
    get = crumb.code("p.fmu", "fmi2GetDerivatives")

    def poll(dt):
        now[0] += dt
        return dog.check()

    assert poll(0) is None                      # no call yet
    crumb.function[0] = get
    for k in range(50):                         # progress: the time moves
        crumb.time[0] = k * 0.01
        assert poll(1.0) is None
    crumb.leave()                               # returned: long Python work is not timed
    assert all(poll(5.0) is None for _ in range(10))
    crumb.function[0] = get                     # a call that hangs
    assert poll(1.0) is None
    assert poll(9.9) is None
    last = poll(0.1)
    assert (last.fmu, last.function, last.time) == ("p.fmu", "fmi2GetDerivatives", 0.49)
    crumb.set_limit(0.0)                        # no limit
    assert poll(1e6) is None and dog.interval() is None
    crumb.set_limit(4.0, fixed=True)            # the command line's limit wins over later ones
    crumb.set_limit(99.0)
    assert crumb.limit[0] == 4.0 and dog.interval() == pytest.approx(0.2)


def test_spec_call_timeout_is_validated_and_round_trips(tmp_path, crane_fmu2):
    from fmukf.spec import FilterSpec

    spec = FilterSpec.from_fmu(crane_fmu2, sample_time=0.01)
    path = tmp_path / "f.toml"
    spec.save(path)
    text = path.read_text()
    for bad, why in [("-1", "must be a number of seconds >= 0"), ('"long"', "must be a number")]:
        path.write_text(text.replace("[fmu]\n", f"[fmu]\ncall_timeout = {bad}\n"))
        with pytest.raises(SpecError, match=rf"\[fmu\] call_timeout.*{why}|call_timeout.*{why}"):
            FilterSpec.load(path)
    path.write_text(text.replace("[fmu]\n", "[fmu]\ncall_timeout = 2.5\n"))
    loaded = FilterSpec.load(path)
    assert loaded.call_timeout == 2.5 and loaded != spec
    loaded.save(tmp_path / "g.toml")
    assert FilterSpec.load(tmp_path / "g.toml").call_timeout == 2.5


def test_cli_call_timeout_must_be_seconds(dirs, crane_fmu2):  # noqa: F811
    work, tmp = dirs
    proc = fmukf(["simulate", crane_fmu2, "--stop", 0.1, "--sample-time", 0.05, "-o", "o.csv",
                  "--call-timeout", "-1"], tmp, work)
    assert proc.returncode == 2
    assert "argument --call-timeout: '-1' must be >= 0" in proc.stderr
    assert list(work.iterdir()) == [] and list(tmp.iterdir()) == []


@pytest.mark.parametrize("mode", ["me", "cs-set-states"])
def test_a_loaded_model_or_estimator_leaves_no_fmi_call_in_progress(crane_fmu2, mode):
    """The breadcrumb keeps the last call's code after it returns; loading ends FMU work
    for a while (the command line reads the data file next, which may take longer than a
    short call limit), so the load marks its calls as returned, as must an Estimator that
    read its estimated parameters' values. A model's own calls still mark a call."""
    from fmukf.estimator import Estimator
    from fmukf.models import load_fmu_model
    from fmukf.isolation import breadcrumb
    from fmukf.spec import FilterSpec

    crumb = breadcrumb.current()
    model = load_fmu_model(crane_fmu2, mode=mode, step=0.01)
    try:
        assert crumb.read() is not None and not crumb.in_call()
        model.output(np.zeros(6), [0.0], 0.0)
        assert crumb.in_call()   # the code stays after the call (one write per call)
    finally:
        model.close()
    if mode == "me":
        spec = FilterSpec.from_fmu(crane_fmu2, sample_time=0.05, integrator="rk4",
                                   estimate=("m_load",))
        est = Estimator(spec)
        try:
            assert not crumb.in_call()
        finally:
            est.model.close()


def test_ctrl_c_during_a_hanging_call_is_an_interruption_not_a_timeout(dirs):  # noqa: F811
    """The worker stuck in the FMU's code does not react to SIGINT; the watchdog stops it
    at the limit, before the grace period for an interrupted worker ends: the user asked
    for the stop, so the exit is 130 with "interrupted", not the timeout's exit 1."""
    import os
    import signal
    import subprocess
    import sys
    import time

    work, tmp = dirs
    fmu = build_test_fmu("hang_derivatives", 2)
    env = {k: v for k, v in os.environ.items() if k != "FMUKF_ISOLATE"}
    env["TMPDIR"] = str(tmp)
    proc = subprocess.Popen([sys.executable, "-m", "fmukf", "simulate", str(fmu), "--stop", "1",
                             "--sample-time", str(H), "--integrator", "rk4", "--step", str(H),
                             "-o", "out.csv", "--call-timeout", "3"],
                            cwd=work, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, start_new_session=True)
    deadline = time.monotonic() + 60
    while not any(tmp.glob("fmukf-*/fmu_*")) and time.monotonic() < deadline:
        time.sleep(0.1)  # the worker has extracted the FMU; call 100 follows at once
    time.sleep(1.0)
    os.killpg(proc.pid, signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert err.strip() == "fmukf simulate: interrupted"
    assert not (work / "out.csv").exists()
    assert list(tmp.iterdir()) == []
