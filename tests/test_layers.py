"""The import layers hold: import-linter's contracts in pyproject.toml (layers that import
only downward, no cycle between sibling modules) are kept, they fail on an upward import or
a cycle, and docs/architecture.md draws the same layers as the contract."""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
LINT = Path(sys.executable).with_name("lint-imports")


def _contracts() -> list[dict]:
    config = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))
    return config["tool"]["importlinter"]["contracts"]


def _lint(src: Path, config: Path) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=str(src))
    return subprocess.run([str(LINT), "--no-cache", "--config", str(config)], cwd=config.parent,
                          env=env, capture_output=True, text=True, timeout=120)


@pytest.fixture()
def src_copy(tmp_path):
    """A copy of the package (sources only) and of pyproject.toml, for mutations."""
    shutil.copytree(ROOT / "src" / "fmukf", tmp_path / "src" / "fmukf",
                    ignore=shutil.ignore_patterns("__pycache__", "*.so", "*.c", "*.h"))
    shutil.copy(ROOT / "pyproject.toml", tmp_path / "pyproject.toml")
    return tmp_path


def test_the_import_contracts_are_kept():
    proc = _lint(ROOT / "src", ROOT / "pyproject.toml")
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-2000:]
    assert "Contracts: 2 kept, 0 broken." in proc.stdout


def test_a_lazy_upward_import_breaks_the_layers_contract(src_copy):
    probe = src_copy / "src" / "fmukf" / "fmu" / "probe.py"
    probe.write_text(probe.read_text() + "\n\ndef _late():\n    from fmukf.estimator import "
                     "Estimator\n    return Estimator\n")
    proc = _lint(src_copy / "src", src_copy / "pyproject.toml")
    assert proc.returncode != 0
    assert "fmukf.fmu is not allowed to import fmukf.estimator" in proc.stdout
    assert "fmukf.fmu.probe -> fmukf.estimator" in proc.stdout


def test_a_cycle_inside_a_layer_breaks_the_acyclic_contract(src_copy):
    # filters.base imports filters.linalg; linalg importing base closes a cycle
    linalg = src_copy / "src" / "fmukf" / "filters" / "linalg.py"
    linalg.write_text(linalg.read_text() + "\n\ndef _late():\n    from fmukf.filters.base "
                      "import Filter\n    return Filter\n")
    proc = _lint(src_copy / "src", src_copy / "pyproject.toml")
    assert proc.returncode != 0
    assert "No cycles are allowed in fmukf.filters." in proc.stdout


def _documented_layers() -> list[str]:
    """The first column of docs/architecture.md's layer table, top to bottom."""
    text = (ROOT / "docs" / "architecture.md").read_text(encoding="utf-8")
    table = text[text.index("## Layers"):]
    return [" | ".join(re.findall(r"`([\w.]+)`", re.split(r"(?<!\\)\|", row)[1]))
            for row in table.splitlines()
            if row.startswith("| `")]


def test_the_architecture_page_draws_the_contract_layers():
    layers = next(c for c in _contracts() if c["type"] == "layers")["layers"]
    normalized = [" | ".join(part.strip() for part in layer.split("|")) for layer in layers]
    assert _documented_layers() == normalized
    # every module and package of fmukf is in one layer
    src = ROOT / "src" / "fmukf"
    named = {name for layer in normalized for name in layer.split(" | ")}
    present = {p.stem for p in src.glob("*.py") if p.stem != "__init__"}
    present |= {p.name for p in src.iterdir() if (p / "__init__.py").is_file()}
    assert present == named
