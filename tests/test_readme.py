"""The README runs as printed: every block (fences as in :mod:`doc_blocks`: ``sh`` and
``python`` blocks run, ``output`` blocks must be what the block above printed, ``console``
blocks are shown only), the command line without a warning, its quick start ending with a
filter whose mean NIS lies inside the 95 % bounds it prints, and the Python block giving
online what it gives offline."""

from __future__ import annotations

import re
import tomllib

import numpy as np
import pytest
from doc_blocks import ROOT, run_page

README = ROOT / "README.md"
MEAN_NIS = re.compile(r"mean NIS ([-+.\deE]+) \(dof (\d+)[,;][^\n]*?95 ?% bounds of the mean "
                      r"\[([-+.\deE]+), ([-+.\deE]+)\]\)")
"""The report's line of the mean NIS: the mean, its dof and the 95 % bounds of the mean."""


@pytest.fixture(scope="module")
def readme(tmp_path_factory):
    """The README's blocks run in a new folder: (folder, what they printed)."""
    folder = tmp_path_factory.mktemp("readme")
    return folder, run_page(README, folder)


def test_the_readme_is_the_front_page_of_at_most_250_lines():
    text = README.read_text(encoding="utf-8")
    assert len(text.splitlines()) <= 250
    for command in ("make demo", "make test"):
        assert command in text
    assert "docs/demo-states.png" in text and "docs/demo-outputs.png" in text
    ci = (ROOT / ".ci" / "run").read_text(encoding="utf-8")
    assert [line for line in ci.splitlines() if line.startswith("make")] == ["make test"]


def test_the_readme_s_table_of_what_is_where_draws_the_contract_layers():
    """The first column of "What is where", top to bottom, is import-linter's layers
    contract in pyproject.toml (which tests/test_layers.py holds to fmukf's modules)."""
    config = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))
    contract = next(c for c in config["tool"]["importlinter"]["contracts"]
                    if c["type"] == "layers")
    layers = [" | ".join(part.strip() for part in layer.split("|"))
              for layer in contract["layers"]]
    text = README.read_text(encoding="utf-8")
    table = text[text.index("## What is where"):text.index("## Documentation")]
    rows = [" | ".join(re.findall(r"`fmukf\.([\w.]+)`", re.split(r"(?<!\\)\|", row)[1]))
            for row in table.splitlines() if row.startswith("| `")]
    assert rows == layers


def test_the_command_line_runs_as_written_without_warnings(readme):
    folder, ran = readme
    block = next(i for i, b in enumerate(ran.blocks) if b.kind == "sh")
    commands = [line.split()[1] for line in ran.blocks[block].text.replace("\\\n", " ")
                .splitlines() if line.strip()]
    assert commands == ["init", "simulate", "tune", "run", "report"]
    assert "warning" not in ran.stderr[block].lower(), ran.stderr[block]
    assert "<td>rad/s</td>" in (folder / "report" / "index.html").read_text()
    assert 'path = "fmukf:examples/double_pendulum"' in (folder / "tuned.toml").read_text()
    assert "RMSE after settling (t >= t0 + 2 s)" in ran.stdout[block]


def test_the_quick_start_ends_with_a_mean_nis_inside_its_printed_bounds(readme):
    _, ran = readme
    printed = ran.output_of("sh", "fmukf report")
    found = MEAN_NIS.findall(printed)
    assert found, printed   # the report's line (and any other command's that prints one)
    from scipy.stats import chi2

    n = 401   # 10 s at 20 ms, 501 rows, the last 80 % (t >= 2 s)
    for mean, dof, lo, hi in found:
        assert int(dof) == 2   # s and phi are measured
        assert float(lo) < float(mean) < float(hi), printed
        # the bounds printed are those of a consistent filter's mean NIS over the samples
        # after settling: chi2(dof n) / n, independent of fmukf's own chi-square code
        assert float(lo) == pytest.approx(chi2.ppf(0.025, 2 * n) / n, abs=0.006)
        assert float(hi) == pytest.approx(chi2.ppf(0.975, 2 * n) / n, abs=0.006)


def test_the_python_block_steps_online_to_what_run_gives_offline(readme):
    _, ran = readme
    ns = ran.namespace
    offline = ns["offline"]
    assert offline.result.means.shape == (501, 6)
    # step() once per row gives what run() gives on the table
    np.testing.assert_allclose(ns["estimate"].mean, offline.result.means[-1], rtol=0,
                               atol=1e-12)
    assert ns["smoothed"].result.smoothed.means.shape == (501, 6)
