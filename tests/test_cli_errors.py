"""Bad input on the command line: a one-line message on stderr naming the culprit,
a non-zero exit status, no traceback, and no output file left behind."""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from conftest import crane_cli_folder

from fmukf.cli import main
from fmukf.errors import DataError
from fmukf.io import read_csv, write_csv

STATES = ["prismatic.s", "prismatic.v", "rev.phi", "rev.w", "revolute2.phi", "revolute2.w"]


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    """crane.fmu, a good spec (filter.toml) and good measurements (meas.csv)."""
    return crane_cli_folder(tmp_path_factory.mktemp("cli_errors"), "ekf", 0.5)


@pytest.fixture
def work(folder, tmp_path, monkeypatch):
    """A fresh copy of the folder as the current directory of each test."""
    for p in folder.iterdir():
        shutil.copy(p, tmp_path / p.name)
    monkeypatch.chdir(tmp_path)
    return tmp_path


def cli(argv, capsys):
    """Run the command line in this process: ``(exit status, stdout, stderr)``."""
    try:
        code = main([str(a) for a in argv], isolate=False)
    except SystemExit as exc:  # argparse's own exits
        code = exc.code
    out, err = capsys.readouterr()
    return code, out, err


def assert_refused(result, fragments, output: Path, status=1):
    code, out, err = result
    assert code == status, (code, out, err)
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert "Traceback" not in err
    for fragment in fragments:
        assert fragment in err, (fragment, err)
    assert not output.exists()
    if output.parent.is_dir():  # no temporary file or folder left beside it either
        assert [p.name for p in output.parent.iterdir()
                if p.name.startswith(f".{output.name}")] == []


SIM = ["simulate", "crane.fmu", "--stop", "1", "--sample-time", "0.05", "-o", "out.csv"]


@pytest.mark.parametrize("extra, fragments, status", [
    (["--input", "force=1"], ["'force' is not an input of the plant (its inputs: u)"], 1),
    (["--noise", "theta=0.1"], ["'theta' is not an output of the plant (its outputs: s, phi)"], 1),
    (["--noise", "s=-0.1"], ["noise sd of 's' must be finite and >= 0"], 1),
    (["--noise", "s=inf"], ["noise sd of 's' must be finite and >= 0"], 1),
    (["--noise", "s=loud"], ["--noise s=loud: 'loud' is not a number"], 2),
    (["--process-noise", "theta=0.1"],
     ["'theta' is not a state of the plant (its states: prismatic.s, prismatic.v, rev.phi"], 1),
    (["--process-noise", "rev.w=-1"], ["process noise sd of 'rev.w' must be finite and >= 0"], 1),
    (["--input", "u=sine(amplitude=1)"], ["sine needs frequency", "Valid signals"], 1),
    (["--input", "u=open('x').read()"], ["expected one call", "prbs(amplitude"], 1),
    (["--input", "u"], ["'u' must have the form NAME=VALUE"], 2),
    (["--initial", "rev.theta=0.1"], ["'rev.theta' is not a state", "rev.phi"], 1),
    (["--parameter", "mass=2"], ["mass", "m_load"], 1),
])
def test_simulate_refuses(work, capsys, extra, fragments, status):
    assert_refused(cli(SIM + extra, capsys), fragments, work / "out.csv", status)


def test_missing_required_option_is_a_usage_error(work, capsys):
    assert_refused(cli(["simulate", "crane.fmu", "-o", "out.csv"], capsys),
                   ["required", "--stop", "--sample-time"], work / "out.csv", status=2)


def test_missing_fmu_is_named(work, capsys):
    assert_refused(cli(["simulate", "nope.fmu", "--stop", "1", "--sample-time", "0.1", "-o",
                        "out.csv"], capsys), ["nope.fmu"], work / "out.csv")


def edit_csv(path: Path, change) -> None:
    lines = path.read_text().splitlines()
    change(lines)
    path.write_text("\n".join(lines) + "\n")


def drop_column(name):
    def change(lines):
        header = lines[0].split(",")
        j = header.index(name)
        lines[:] = [",".join(c for i, c in enumerate(line.split(",")) if i != j)
                    for line in lines]
    return change


def set_cell(row, name, text):
    def change(lines):
        j = lines[0].split(",").index(name)
        cells = lines[row].split(",")
        cells[j] = text
        lines[row] = ",".join(cells)
    return change


@pytest.mark.parametrize("change, fragments", [
    (drop_column("phi"), ["meas.csv", "lacks column(s) 'phi'", "columns present"]),
    (drop_column("u"), ["meas.csv", "lacks column(s) 'u'"]),
    (set_cell(3, "s", "abc"), ["meas.csv, line 4, column 's': 'abc' is not a number"]),
    (set_cell(4, "time", "0.1"), ["meas.csv", "'time' must be strictly increasing",
                                  "row 4 has 0.1 after 0.1"]),
    (lambda lines: lines.__setitem__(2, lines[2] + ",7"), ["meas.csv, line 3", "cells"]),
    (lambda lines: lines.__setitem__(slice(None), []), ["meas.csv is empty"]),
])
def test_run_refuses_bad_data(work, capsys, change, fragments):
    edit_csv(work / "meas.csv", change)
    assert_refused(cli(["run", "filter.toml", "meas.csv", "-o", "est.csv"], capsys), fragments,
                   work / "est.csv")


def edit_spec(path: Path, pattern: str, replacement: str) -> None:
    text = path.read_text()
    new, n = re.subn(pattern, replacement, text, count=1, flags=re.M)
    assert n == 1, pattern
    path.write_text(new)


def line_of(path: Path, pattern: str) -> int:
    for i, line in enumerate(path.read_text().splitlines(), start=1):
        if re.search(pattern, line):
            return i
    raise AssertionError(pattern)


@pytest.mark.parametrize("pattern, replacement, fragments", [
    (r'^R = .*$', "R = -1e-4", ["R: must be a positive finite variance, got -0.0001"]),
    (r'^Q = .*$', "Q = nan", ['.Q: must be a finite variance >= 0, got nan']),
    (r'^P0 = .*$', "P0 = inf", ['.P0: must be a positive finite variance, got inf']),
    (r'^\[outputs\."?phi"?\]', '[outputs."theta"]',
     ["'theta' is not an output of crane.fmu", "valid outputs: 's', 'phi'"]),
    (r'^\[states\."rev.phi"\]', '[states."rev.theta"]',
     ["'rev.theta' is not a state of crane.fmu", "its states are: 'prismatic.s'"]),
    (r'^algorithm = .*$', 'algorithm = "pf"', ["filter.algorithm", "unknown algorithm 'pf'",
                                               "ekf, ekf-sr, ukf, ukf-sr"]),
])
def test_run_refuses_bad_spec_naming_key_and_line(work, capsys, pattern, replacement, fragments):
    spec = work / "filter.toml"
    edit_spec(spec, pattern, replacement)
    line = line_of(spec, re.escape(replacement))
    code, out, err = result = cli(["run", "filter.toml", "meas.csv", "-o", "est.csv"], capsys)
    assert_refused(result, fragments + ["filter.toml"], work / "est.csv")
    if "not a state" not in fragments[0] and "not an output" not in fragments[0]:
        assert f"line {line}" in err


def test_run_refuses_malformed_toml_with_line(work, capsys):
    spec = work / "filter.toml"
    edit_spec(spec, r'^Q = .*$', "Q = 1e-6 1e-7")
    line = line_of(spec, "Q = 1e-6 1e-7")
    assert_refused(cli(["run", "filter.toml", "meas.csv", "-o", "est.csv"], capsys),
                   ["filter.toml", f"line {line}", "malformed TOML"], work / "est.csv")


def test_run_refuses_wrong_type_with_key_and_line(work, capsys):
    spec = work / "filter.toml"
    edit_spec(spec, r'^init = .*$', 'init = "small"')
    line = line_of(spec, 'init = "small"')
    assert_refused(cli(["run", "filter.toml", "meas.csv", "-o", "est.csv"], capsys),
                   ["filter.toml", f"line {line}", "init"], work / "est.csv")


def test_run_into_missing_folder_writes_nothing(work, capsys):
    assert_refused(cli(["run", "filter.toml", "meas.csv", "-o", "no/est.csv"], capsys),
                   ["folder no does not exist"], work / "no" / "est.csv")


def test_init_keeps_an_existing_spec(work, capsys):
    before = (work / "filter.toml").read_bytes()
    code, out, err = cli(["init", "crane.fmu", "-o", "filter.toml"], capsys)
    assert code == 1 and "filter.toml exists; pass --force" in err
    assert (work / "filter.toml").read_bytes() == before


@pytest.mark.parametrize("argv, fragments, status", [
    (["init", "crane.fmu", "-o", "new.toml", "--algorithm", "pf"], ["invalid choice: 'pf'"], 2),
    (["init", "crane.fmu", "-o", "new.toml", "--integrator", "rk9"],
     ["unknown integrator 'rk9'", "rk4", "cvode"], 1),
    (["init", "crane.fmu", "-o", "new.toml", "--sample-time", "-1"], ["'-1' must be > 0"], 2),
])
def test_init_refuses(work, capsys, argv, fragments, status):
    assert_refused(cli(argv, capsys), fragments, work / "new.toml", status)


def test_report_refuses_a_table_without_estimates(work, capsys):
    assert_refused(cli(["report", "meas.csv", "-o", "rep"], capsys),
                   ["meas.csv: no estimated variables", "as written by 'fmukf run'"],
                   work / "rep")


def test_report_refuses_bad_measurements(work, capsys):
    write_csv(work / "est.csv", {"time": [0.0, 0.1], "x": [1.0, 2.0], "x:sd": [0.1, 0.1]})
    edit_csv(work / "meas.csv", set_cell(2, "time", "-1"))
    assert_refused(cli(["report", "est.csv", "--measurements", "meas.csv", "-o", "rep"], capsys),
                   ["meas.csv: column 'time' must be strictly increasing"], work / "rep")


def test_real_process_exit_status_and_no_traceback(work):
    proc = subprocess.run([sys.executable, "-m", "fmukf", *SIM, "--input", "force=1"],
                          capture_output=True, text=True, cwd=work, timeout=120)
    assert proc.returncode == 1
    assert proc.stderr.strip() == ("fmukf simulate: error: simulate: 'force' is not an input of "
                                   "the plant (its inputs: u)")
    assert not (work / "out.csv").exists()
    verbose = subprocess.run([sys.executable, "-m", "fmukf", *SIM, "--input", "force=1",
                              "--verbose"], capture_output=True, text=True, cwd=work, timeout=120)
    assert verbose.returncode == 1 and "Traceback" in verbose.stderr


def test_good_run_still_works_in_process(work, capsys):
    code, out, err = cli(["run", "filter.toml", "meas.csv", "-o", "est.csv"], capsys)
    assert code == 0, err
    est = read_csv(work / "est.csv")
    assert list(est)[:7] == ["time"] + STATES
    assert np.all(np.isfinite(est["nis"]))  # the first sample is an update too


def test_failed_demo_leaves_no_folder(work, capsys, monkeypatch):
    """A failure in the last step (the second report) leaves neither the folder nor any
    temporary folder beside it; a folder that is not a previous demo is refused untouched."""
    import fmukf.report

    real = fmukf.report.write_report

    def failing(table, data, out_dir, **kwargs):
        if out_dir.name == "report-ukf":
            raise DataError("the disk is full")
        return real(table, data, out_dir, **kwargs)

    monkeypatch.setattr(fmukf.report, "write_report", failing)
    assert_refused(cli(["demo", "-o", "demo"], capsys), ["the disk is full"], work / "demo")
    (work / "mine").mkdir()
    (work / "mine" / "thesis.tex").write_text("keep me")
    code, out, err = cli(["demo", "-o", "mine"], capsys)
    assert code == 1 and "demo folder mine exists and does not hold a previous demo" in err
    assert [p.name for p in (work / "mine").iterdir()] == ["thesis.tex"]
