"""Start-up cost: ``fmukf --help`` and ``import fmukf`` load no heavy library.

The heavy libraries (matplotlib ~1 s, scipy.stats ~0.9 s, scikit-sundae ~0.7 s with
SciPy's optimizers, FMPy ~0.2 s) are imported by the code that uses them, so the
help and the commands that do not need them start fast. ``fmukf run`` forks its
worker from a supervisor that has imported none of them (nor NumPy), and a short
run's summary takes its chi-square bounds from :mod:`fmukf.chi2`'s table, not SciPy.
The check is on ``sys.modules`` in a fresh interpreter, not on a timing.
"""

from __future__ import annotations

import json
import os
import shutil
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


RUN_PROBE = """
import json, os, sys
sys.argv = ["fmukf", "run", "f.toml", "two.csv", "-o", "e.csv"]
supervisor = os.getpid()
from fmukf.cli import main
code = main()
print(json.dumps({"worker": os.getpid() != supervisor, "code": code,
                  "modules": sorted(sys.modules)}), flush=True)
"""


def test_run_forks_its_worker_from_a_light_supervisor_and_imports_no_scipy(tmp_path):
    from conftest import build_test_fmu

    from fmukf.cli import main

    shutil.copy(build_test_fmu("gain_fixed", 2), tmp_path / "lag.fmu")
    assert main(["init", str(tmp_path / "lag.fmu"), "-o", str(tmp_path / "f.toml"),
                 "--algorithm", "ukf", "--sample-time", "0.01"], isolate=False) == 0
    (tmp_path / "two.csv").write_text("time,u,y\n0.0,1.0,0.5\n0.01,1.0,0.51\n")
    env = {k: v for k, v in os.environ.items() if k != "FMUKF_ISOLATE"}
    out = subprocess.run([sys.executable, "-c", RUN_PROBE], cwd=tmp_path, env=env,
                         capture_output=True, text=True, timeout=120)
    lines = [json.loads(line) for line in out.stdout.splitlines() if line.startswith("{")]
    assert len(lines) == 2, out.stdout + out.stderr   # the supervisor's and its worker's
    worker, = [line for line in lines if line["worker"]]
    supervisor, = [line for line in lines if not line["worker"]]
    assert worker["code"] == supervisor["code"] == 0, out.stderr
    assert (tmp_path / "e.csv").is_file()
    assert "scipy" not in {m.split(".")[0] for m in worker["modules"]}
    assert "numpy.ma" not in worker["modules"]   # estimator_data.median_step, not np.median
    assert not {"fmukf.cli.tune", "fmukf.cli.report"} & set(worker["modules"])  # run's parser only
    assert {"numpy", "fmpy"} <= set(worker["modules"])   # it did the work
    assert _heavy(set(supervisor["modules"])) == []
    assert not {"numpy", "multiprocessing"} & set(supervisor["modules"])


def test_median_step_is_numpys_median_of_the_steps():
    import numpy as np

    from fmukf.estimator_data import median_step

    rng = np.random.default_rng(0)
    for n in (2, 3, 4, 7, 10, 501):
        for scale in (1e-3, 0.02, 1e5):
            t = np.cumsum(rng.random(n) * scale)
            for times in (t, np.round(t, 1 if scale > 1 else 4)):
                times = np.unique(times)
                if times.size >= 2:
                    assert median_step(times) == float(np.median(np.diff(times)))
