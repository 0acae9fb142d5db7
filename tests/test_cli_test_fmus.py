"""Every quirky test FMU through the command line: init -> simulate -> run, defaults only.

The spec is what ``fmukf init`` writes, untouched; ``simulate`` adds measurement
noise equal to the spec's default R (and drives the inputs with a sine, the
experiment); the estimate of every state must lie inside 3 sd of the truth in at
least 90 % of the samples after the first 30 % of the run. FMUs that cannot work
must be refused with the exact reason. A capability that falls back is said once
per command.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import tomlkit

from conftest import build_test_fmu, replace_in_description
from fmukf.io import read_csv
from test_cli import fmukf

STOP = 3.0
SETTLE = 0.3

# name -> (FMI version, input signals, capability notice said once per command or None,
#          extra init options)
# Without a working FMU state a hysteretic mode leaks from one batch member to the next and
# the notice says so; with the default UKF (alpha = 1, weights 1/2n) the leak stays small.
CASES = {
    "directional_error": (2, {"u": "sine(amplitude=2, frequency=0.5)"},
                          "directional derivatives are declared but", ()),
    "directional_wrong": (3, {"u": "sine(amplitude=2, frequency=0.5)"},
                          "disagrees with finite differences", ()),
    "state_error": (2, {}, "canGetAndSetFMUstate is declared but", ()),
    "no_fmu_state": (3, {}, "without a working FMU state", ()),
    "calculated_start": (2, {"u": "sine(amplitude=2, frequency=0.5)"}, None, ()),
    "stick_slip": (3, {"F": "sine(amplitude=3, frequency=0.5)"}, None, ()),
    "completed_step_error": (2, {}, "CompletedIntegratorStep is declared as needed but", ()),
}
#: notices that come with the first integration, not with loading (init integrates nothing)
FIRST_CALL_NOTICES = ("CompletedIntegratorStep",)


def _init_and_simulate(path: Path, d: Path, inputs: dict, options=()):
    """``(init, simulate, spec)``; the spec is d/filter.toml, the data d/data.csv."""
    init = fmukf("init", path, "-o", "filter.toml", *options, cwd=d)
    spec = tomlkit.parse((d / "filter.toml").read_text())
    noise = [f"--noise={name}={math.sqrt(float(o['R'])):.6g}"
             for name, o in spec["outputs"].items()]
    signals = [f"--input={k}={v}" for k, v in inputs.items()]
    sim = fmukf("simulate", path, "--stop", STOP, "--sample-time",
                float(spec["filter"]["sample_time"]), *noise, *signals, "--seed", 1,
                "-o", "data.csv", cwd=d)
    return init, sim, spec


@pytest.mark.parametrize("name", sorted(CASES))
def test_quirky_fmu_end_to_end_with_defaults(name, tmp_path):
    version, inputs, notice, options = CASES[name]
    path = build_test_fmu(name, version)
    init, sim, spec = _init_and_simulate(path, tmp_path, inputs, options)
    run = fmukf("run", "filter.toml", "data.csv", "-o", "estimates.csv", cwd=tmp_path)
    for proc in (init, sim, run):
        if notice is None:
            assert "FmuCapabilityWarning" not in proc.stderr and "declared" not in proc.stderr
        elif proc is init and notice.startswith(FIRST_CALL_NOTICES):
            assert notice not in proc.stderr
        else:
            assert proc.stderr.count(notice) == 1, proc.stderr
    est, data = read_csv(tmp_path / "estimates.csv"), read_csv(tmp_path / "data.csv")
    s = int(SETTLE * est["time"].size)
    for state in spec["states"]:
        err = np.abs(est[state] - data[f"{state}:true"])[s:]
        inside = np.mean(err <= 3 * est[f"{state}:sd"][s:])
        assert inside >= 0.9, (state, inside)


def test_cs_only_without_fmu_state_simulates_and_run_refuses_exactly(tmp_path):
    path = build_test_fmu("cs_only_no_state", 2)
    _init_and_simulate(path, tmp_path, {"u": "sine(amplitude=2, frequency=0.5)"})
    assert read_csv(tmp_path / "data.csv")["x:true"].size == int(STOP / 0.01) + 1
    run = fmukf("run", "filter.toml", "data.csv", "-o", "estimates.csv", cwd=tmp_path,
                check=False)
    assert run.returncode == 1 and not (tmp_path / "estimates.csv").exists()
    lines = run.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("fmukf run: error: ")
    assert (f"{path.name} is Co-Simulation without a working FMU state (canGetAndSetFMUstate "
            f"is false): a filter restarts every sigma point or finite-difference perturbation "
            f"from the same time, which such an FMU cannot do. What would work: a Model "
            f"Exchange export of the model (mode='me'), or a Co-Simulation export that can get "
            f"and set its FMU state (canGetAndSetFMUstate=\"true\") and accepts states written "
            f"at communication points (mode='cs-set-states')") in lines[0]


def _with_validation_problems(src: Path, dst: Path, n: int) -> Path:
    """``src`` with ``n`` extra local variables whose unit is not defined (n problems)."""
    extra = "".join(
        f'<ScalarVariable name="junk{i}" valueReference="{1000 + i}" causality="local" '
        f'variability="continuous" initial="calculated"><Real unit="furlong"/></ScalarVariable>'
        for i in range(n))
    return replace_in_description(src, dst, "</ModelVariables>", extra + "</ModelVariables>")


def test_hundreds_of_validation_problems_warn_once_per_command_and_briefly(tmp_path):
    bad = _with_validation_problems(build_test_fmu("no_directional", 2), tmp_path / "bad.fmu",
                                    300)
    init, sim, _ = _init_and_simulate(bad, tmp_path, {})
    run = fmukf("run", "filter.toml", "data.csv", "-o", "estimates.csv", cwd=tmp_path)
    for proc in (init, sim, run):
        assert proc.stderr.count("failed validation") == 1, proc.stderr
        assert len(proc.stderr.splitlines()) <= 20
        assert len(proc.stderr) < 3000
        assert "300 problems" in proc.stderr and "and 295 more (fmukf --verbose" in proc.stderr
    verbose = fmukf("simulate", bad, "--stop", 0.1, "--sample-time", 0.05, "-o", "v.csv",
                    "--verbose", cwd=tmp_path)
    assert verbose.stderr.count("failed validation") == 1
    assert 'variable "junk299"' in verbose.stderr and "more (fmukf" not in verbose.stderr


@pytest.mark.parametrize("fmu, noted", [("gain_fixed", True), ("gain_tunable", False)])
def test_init_says_what_estimating_a_fixed_parameter_costs(tmp_path, fmu, noted):
    """``init --estimate b`` on the plant that declares b fixed says at once that the run
    stays on the Python path and that export refuses it; the tunable twin gets no note."""
    init = fmukf("init", build_test_fmu(fmu, 2), "-o", "filter.toml", "--estimate", "b",
                 cwd=tmp_path)
    assert init.returncode == 0, init.stderr
    lines = [ln for ln in init.stdout.splitlines() if ln.startswith("note: b is a fixed")]
    assert len(lines) == int(noted)
    if noted:
        assert "Python path" in lines[0] and "`fmukf export` refuses it" in lines[0]
        assert 'variability="tunable" runs on the core' in lines[0]
