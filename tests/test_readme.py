"""The README's examples run as printed: the Python filter example ends consistent with the
truth, the command-line block runs without a warning, the Estimator example runs on its files."""

from __future__ import annotations

import re
import shlex
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

README = Path(__file__).resolve().parents[1] / "README.md"


def _python_blocks() -> list[str]:
    return re.findall(r"```python\n(.*?)```", README.read_text(encoding="utf-8"), flags=re.S)


def test_readme_filter_example_runs_and_its_error_lies_within_four_sd(capsys):
    block = next(b for b in _python_blocks() if "make_filter" in b)
    ns: dict = {}
    exec(compile(block, str(README), "exec"), ns)
    run, x_true = ns["run"], ns["x"]
    # final estimation error against the filter's own standard deviation: a
    # consistent filter is inside 4 sd with probability > 0.9999 per state
    z = np.abs(run.means[-1] - x_true) / run.stds[-1]
    assert np.all(z < 4.0), z
    assert ns["F"].shape == (6, 6) and np.all(np.isfinite(ns["F"]))
    assert set(ns["table"]) >= {"time", "prismatic.s", "prismatic.s:sd", "s:innovation", "nis"}


def _command_line_block() -> list[str]:
    """The commands of the README's "Command line" block, continuation lines joined."""
    text = README.read_text(encoding="utf-8")
    section = text[text.index("## Command line"):]
    block = re.search(r"```sh\n(.*?)```", section, flags=re.S).group(1)
    return [line.strip() for line in block.replace("\\\n", " ").splitlines() if line.strip()]


@pytest.fixture(scope="module")
def cli_folder(tmp_path_factory):
    """A folder where the README's command-line block has run, command by command."""
    folder = tmp_path_factory.mktemp("readme_cli")
    runs = []
    for command in _command_line_block():
        argv = shlex.split(command)
        assert argv[0] == "fmukf", command
        proc = subprocess.run([sys.executable, "-m", "fmukf", *argv[1:]], cwd=folder,
                              capture_output=True, text=True, timeout=300)
        runs.append((command, proc))
    return folder, runs


def test_readme_command_line_runs_as_written_without_warnings(cli_folder):
    folder, runs = cli_folder
    assert [c.split()[1] for c, _ in runs] == ["init", "simulate", "run", "report"]
    for command, proc in runs:
        assert proc.returncode == 0, (command, proc.stderr)
        assert "warning" not in proc.stderr.lower(), (command, proc.stderr)
    assert "<td>rad/s</td>" in (folder / "report" / "index.html").read_text()
    assert 'path = "fmukf:examples/double_pendulum"' in (folder / "filter.toml").read_text()
    assert "RMSE after settling (t >= t0 + 2 s)" in runs[2][1].stdout


def test_readme_estimator_example_runs_on_the_command_line_files(cli_folder, monkeypatch,
                                                                capsys):
    folder, _ = cli_folder
    monkeypatch.chdir(folder)
    block = next(b for b in _python_blocks() if "Estimator.from_spec" in b)
    ns: dict = {}
    exec(compile(block, str(README), "exec"), ns)
    assert capsys.readouterr().out.strip() == "(6,) (6, 6)"
    offline = ns["offline"]
    assert offline.result.means.shape == (501, 6)
    # step() once per row gives what run() gives on the table
    np.testing.assert_allclose(ns["estimate"].mean, offline.result.means[-1], rtol=0,
                               atol=1e-12)
