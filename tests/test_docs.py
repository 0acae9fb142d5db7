"""The documentation site: it builds with warnings as errors (``make docs``: ``mkdocs build
--strict``, which also refuses a page missing from the navigation and a broken link), its CLI
reference is the argument parser's own help, its API reference holds the public API, and
every code block of every page runs as printed.

Fences say what a block is (:mod:`doc_blocks`): ``python`` and ``sh`` blocks run, in page
order, in a new folder per page; ``toml`` blocks must parse; ``output`` blocks must be lines
the run block above them printed; ``text`` and ``console`` blocks (and code in other
languages) are shown, never run: write ``console`` for commands a test cannot run (another
machine, a download, your own FMU)."""

from __future__ import annotations

import html
import os
import re
import subprocess
import sys

import numpy as np
import pytest
from doc_blocks import ROOT, blocks, pages, run_page

DOCS = [p for p in pages() if p.name != "README.md"]   # the README: tests/test_readme.py
PYTHON_GUIDE = ROOT / "docs" / "python.md"
RUN_HERE = [p for p in DOCS if p != PYTHON_GUIDE]        # the Python guide: its own test


@pytest.fixture(scope="module")
def site(tmp_path_factory):
    """The site built by ``mkdocs build --strict`` into a new folder."""
    out = tmp_path_factory.mktemp("site")
    proc = subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "--quiet",
                           "-f", str(ROOT / "mkdocs.yml"), "-d", str(out)], cwd=ROOT,
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    return out


def _text(path) -> str:
    return html.unescape(re.sub(r"<[^>]+>", "", path.read_text(encoding="utf-8")))


def test_the_site_builds_with_warnings_as_errors(site):
    assert (site / "index.html").is_file()
    assert (site / "tutorial" / "index.html").is_file()


def test_the_cli_reference_is_the_help_of_the_parser_for_every_command(site):
    from fmukf.cli.parser import COMMANDS, build_parser

    page = _text(site / "cli" / "index.html")
    env = os.environ.get("COLUMNS")
    os.environ["COLUMNS"] = "80"
    try:
        parser = build_parser()
        helps = {name: p.format_help() for name, p in
                 parser._subparsers._group_actions[0].choices.items()}
    finally:
        if env is None:
            os.environ.pop("COLUMNS")
        else:
            os.environ["COLUMNS"] = env
    assert sorted(helps) == sorted(m.__name__.rsplit(".", 1)[-1] for m in COMMANDS)
    for name, text in helps.items():
        for line in text.splitlines():
            assert line in page, (name, line)


def test_the_api_reference_documents_the_public_api_from_its_docstrings(site):
    import fmukf.filters
    import fmukf.io
    import fmukf.models
    import fmukf.spec

    found = set()
    for page in (site / "api").rglob("index.html"):
        found |= set(re.findall(r'id="(fmukf\.[\w.]+)"', page.read_text(encoding="utf-8")))
    for module in (fmukf.filters, fmukf.models, fmukf.io, fmukf.spec):
        for name in module.__all__:
            assert f"{module.__name__}.{name}" in found, f"{module.__name__}.{name}"
    for name in ("Estimator", "EstimatorRun", "tune", "FmukfError", "FMUCrashError"):
        assert any(i.endswith(f".{name}") for i in found), name
    api = _text(site / "api" / "index.html")
    assert "Feed one clock sample" in api            # Estimator.step's docstring
    assert ":meth:" not in api and ":class:" not in api   # roles rendered as code


def test_every_fence_says_what_its_block_is():
    kinds = {b.kind for page in pages() for b in blocks(page)}   # raises on a bare fence
    assert {"python", "sh", "output"} <= kinds


@pytest.mark.parametrize("page", RUN_HERE,
                         ids=[str(p.relative_to(ROOT / "docs")) for p in RUN_HERE])
def test_every_block_of_the_page_runs_as_printed(page, tmp_path):
    run_page(page, tmp_path)


def test_the_python_guide_s_filter_ends_within_four_sd_of_the_truth(tmp_path):
    ran = run_page(PYTHON_GUIDE, tmp_path)
    run, x_true = ran.namespace["run"], ran.namespace["x"]
    # final estimation error against the filter's own standard deviation: a consistent
    # filter is inside 4 sd with probability > 0.9999 per state
    z = np.abs(run.means[-1] - x_true) / run.stds[-1]
    assert np.all(z < 4.0), z
    assert ran.namespace["F"].shape == (6, 6) and np.all(np.isfinite(ran.namespace["F"]))
    assert set(ran.namespace["table"]) >= {"time", "prismatic.s", "prismatic.s:sd",
                                           "s:innovation", "nis"}


def test_the_spec_page_documents_every_table_key_and_filter_option():
    """docs/spec.md has a section per top-level table of fmukf.spec.schema, naming each of
    its keys (and each option of [filter.options]) in backticks."""
    from fmukf.spec.choices import filter_option_names
    from fmukf.spec.schema import KEYS, TOP_KEYS

    text = (ROOT / "docs" / "spec.md").read_text(encoding="utf-8")
    sections = {}
    for part in re.split(r"^## ", text, flags=re.M)[1:]:
        heading, _, body = part.partition("\n")
        for table in re.findall(r"`\[(\w+)", heading):
            sections.setdefault(table, "")
            sections[table] += body
    assert set(TOP_KEYS) <= set(sections), set(TOP_KEYS) - set(sections)
    for path, keys in KEYS.items():
        for key in keys:
            assert f"`{key}`" in sections[path[0]], (path, key)
    for option in filter_option_names():
        assert f"`{option}`" in sections["filter"], option
