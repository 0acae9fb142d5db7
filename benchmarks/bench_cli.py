"""Wall and CPU time of the command line on the demo's data: help, run start-up, report.

Run: ``python benchmarks/bench_cli.py [DEMO_FOLDER] [--no-bytecode-cache]``. Without a
folder, runs ``fmukf demo`` into a temporary one first. Then runs, 5 times each in a
fresh process: ``fmukf --help``, ``fmukf run --help``; ``fmukf run filter-ukf.toml``
over the first 2 rows of the demo's measurements (start-up: imports, FMU load, spec
checks, one update, the write); ``fmukf run`` over all 501 rows; and ``fmukf report
estimates-ukf.csv --measurements measurements.csv``. Prints the median wall time and
the median CPU time (user + system, the worker's included; on a shared machine the wall
time also holds the waits for a core).

Python's compiled bytecode is cached as for an installed package: the commands write
it into a folder of their own (``PYTHONPYCACHEPREFIX``, even where
``PYTHONDONTWRITEBYTECODE`` is set), and one run of each command before the timed ones
fills it. ``--no-bytecode-cache`` times them with ``PYTHONDONTWRITEBYTECODE`` as the
environment has it instead (where it is set and fmukf's sources have no
``__pycache__``, each start compiles fmukf's modules again, about 0.2 s).
"""

from __future__ import annotations

import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

FMUKF = [sys.executable, "-m", "fmukf"]


def _timed(argv: list[str], cwd: Path, env: dict) -> tuple[float, float]:
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    subprocess.run(argv, cwd=cwd, env=env, check=True, stdout=subprocess.DEVNULL)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return wall, cpu


def main(*args: str, repeats: int = 5) -> None:
    cached = "--no-bytecode-cache" not in args
    folders = [a for a in args if not a.startswith("--")]
    with tempfile.TemporaryDirectory() as tmp:
        env = dict(os.environ)
        if cached:
            env.pop("PYTHONDONTWRITEBYTECODE", None)
            env["PYTHONPYCACHEPREFIX"] = str(Path(tmp) / "pycache")
        demo = Path(folders[0]) if folders else Path(tmp) / "demo"
        if not folders:
            subprocess.run(FMUKF + ["demo", "-o", str(demo)], check=True, env=env,
                           stdout=subprocess.DEVNULL)
        from fmukf.io import read_csv, write_csv

        meas = read_csv(demo / "measurements.csv")
        write_csv(Path(tmp) / "two-rows.csv", {k: v[:2] for k, v in meas.items()})
        spec = str(demo / "filter-ukf.toml")
        cases = {
            "fmukf --help": FMUKF + ["--help"],
            "fmukf run, 2 rows (start-up)": FMUKF + ["run", spec, str(Path(tmp) / "two-rows.csv"),
                                                     "-o", str(Path(tmp) / "e2.csv")],
            "fmukf run, 501 rows": FMUKF + ["run", spec, "measurements.csv", "-o",
                                            str(Path(tmp) / "e.csv")],
            "fmukf run --help": FMUKF + ["run", "--help"],
            "fmukf report (demo, UKF)": FMUKF + ["report", "estimates-ukf.csv", "--measurements",
                                                 "measurements.csv", "-o", str(Path(tmp) / "r")],
        }
        print("bytecode: " + ("cached (as installed; PYTHONPYCACHEPREFIX, one run first)"
                              if cached else "as the environment has it"))
        for name, argv in cases.items():
            if cached:
                _timed(argv, demo, env)
            runs = [_timed(argv, demo, env) for _ in range(repeats)]
            wall = statistics.median(r[0] for r in runs)
            cpu = statistics.median(r[1] for r in runs)
            print(f"{name:28s} wall {wall:5.2f} s   cpu {cpu:5.2f} s   (median of {repeats})")


if __name__ == "__main__":
    main(*sys.argv[1:])
