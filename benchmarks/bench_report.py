"""Wall and CPU time of ``fmukf report`` (and of ``fmukf --help``) on the demo's data.

Run: ``python benchmarks/bench_report.py [DEMO_FOLDER]``. Without a folder, runs
``fmukf demo`` into a temporary one first. Then runs, 3 times each in a fresh process,
``fmukf --help``, ``fmukf run --help`` and ``fmukf report estimates-ukf.csv
--measurements measurements.csv -o report``, and prints the median wall time and the
median CPU time (user + system; on a shared machine the wall time also holds the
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


def main(folder: str | None = None, repeats: int = 3) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        demo = Path(folder) if folder else Path(tmp) / "demo"
        if not folder:
            subprocess.run(FMUKF + ["demo", "-o", str(demo)], check=True,
                           stdout=subprocess.DEVNULL)
        cases = {
            "fmukf --help": FMUKF + ["--help"],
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
