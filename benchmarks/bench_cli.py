"""Wall and CPU time of the command line on the demo's data: help, run start-up, report.

Run: ``python benchmarks/bench_cli.py [DEMO_FOLDER]``. Without a folder, runs
``fmukf demo`` into a temporary one first. Then runs, 5 times each in a fresh process:
``fmukf --help``, ``fmukf run --help``; ``fmukf run filter-ukf.toml`` over the first
2 rows of the demo's measurements (start-up: imports, FMU load, spec checks, one
update, the write); ``fmukf run`` over all 501 rows; and ``fmukf report
estimates-ukf.csv --measurements measurements.csv``. Prints the median wall time and
the median CPU time (user + system; on a shared machine the wall time also holds the
waits for a core).
"""

from __future__ import annotations

import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

FMUKF = [sys.executable, "-m", "fmukf"]


def _timed(argv: list[str], cwd: Path) -> tuple[float, float]:
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    subprocess.run(argv, cwd=cwd, check=True, stdout=subprocess.DEVNULL)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return wall, cpu


def main(folder: str | None = None, repeats: int = 5) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        demo = Path(folder) if folder else Path(tmp) / "demo"
        if not folder:
            subprocess.run(FMUKF + ["demo", "-o", str(demo)], check=True,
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
        for name, argv in cases.items():
            runs = [_timed(argv, demo) for _ in range(repeats)]
            wall = statistics.median(r[0] for r in runs)
            cpu = statistics.median(r[1] for r in runs)
            print(f"{name:28s} wall {wall:5.2f} s   cpu {cpu:5.2f} s   (median of {repeats})")


if __name__ == "__main__":
    main(*sys.argv[1:])
