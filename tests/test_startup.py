"""Start-up cost: ``fmukf --help`` and ``import fmukf`` load no heavy library.

The heavy libraries (matplotlib ~1 s, scipy.stats ~0.9 s, scikit-sundae ~0.7 s with
SciPy's optimizers, FMPy ~0.2 s) are imported by the code that uses them, so the
help and the commands that do not need them start fast. The check is on
``sys.modules`` in a fresh interpreter, not on a timing.
"""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

HEAVY = ("matplotlib", "scipy", "sksundae", "fmpy", "tqdm", "pyarrow")


def _modules_after(code: str) -> set[str]:
    probe = code + "\nimport sys, json\nprint(json.dumps(sorted(sys.modules)))\n"
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True,
                         timeout=60, check=True)
    return set(json.loads(out.stdout.strip().splitlines()[-1]))


def _heavy(modules: set[str]) -> list[str]:
    return sorted(m for m in modules if m.split(".")[0] in HEAVY)


@pytest.mark.parametrize("argv", [["--help"], ["run", "--help"], ["report", "--help"],
                                  ["simulate", "--help"]])
def test_help_imports_no_heavy_library(argv):
    code = ("from fmukf.cli import main\n"
            "import contextlib, io\n"
            "with contextlib.redirect_stdout(io.StringIO()):\n"
            "    try:\n"
            f"        main({argv!r})\n"
            "    except SystemExit as exc:\n"
            "        assert exc.code == 0, exc.code\n")
    modules = _modules_after(code)
    assert "fmukf.cli" in modules
    assert _heavy(modules) == []


def test_import_fmukf_is_light_and_exports_stay_reachable():
    modules = _modules_after("import fmukf")
    assert _heavy(modules) == []
    assert "numpy" not in modules and "fmukf.estimator" not in modules
    import fmukf

    for name in fmukf.__all__:  # every export still resolves, lazily
        assert getattr(fmukf, name) is not None
    with pytest.raises(AttributeError, match="no attribute 'nope'"):
        fmukf.nope  # noqa: B018


def test_cvode_module_imports_sundials_only_when_solving():
    modules = _modules_after("import fmukf.integrators\nfrom fmukf.integrators import Cvode\n"
                             "Cvode(rtol=1e-6)")
    assert "sksundae" not in {m.split(".")[0] for m in modules}
    modules = _modules_after("import numpy as np\nfrom fmukf.integrators import Cvode\n"
                             "Cvode().integrate(lambda t, x: -x, 0.0, 1.0, np.ones((1, 1)))")
    assert "sksundae" in {m.split(".")[0] for m in modules}
