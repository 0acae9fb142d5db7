"""Wall time of ``fmukf run`` over a fleet of 40 crane datasets (10 s each, UKF, rk4) with a
local Dask cluster of 1 and of 2 worker processes, and serially (one ``fmukf run`` per
file in this process).

    python benchmarks/bench_fleet.py [SECONDS_PER_DATASET]
"""

from __future__ import annotations

import contextlib
import io
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

DATASETS = 40
STOP = float(sys.argv[1]) if len(sys.argv) > 1 else 10.0
"""Seconds of data per dataset (first argument)."""


def main() -> None:
    from fmukf.cli import main as fmukf
    from fmukf.examples import double_pendulum
    from fmukf.fleet.summary import read_summary
    from fmukf.io import write_csv
    from fmukf.simulate import simulate

    d = Path(tempfile.mkdtemp(prefix="bench-fleet-"))
    try:
        shutil.copy(double_pendulum(), d / "crane.fmu")
        (d / "data").mkdir()
        for i in range(DATASETS):
            write_csv(d / "data" / f"unit{i:02d}.csv",
                      simulate(d / "crane.fmu", stop=STOP, sample_time=0.02, seed=i,
                               inputs={"u": f"prbs(amplitude=5, period=0.5, seed={i})"},
                               noise={"s": 0.005, "phi": 0.005}, integrator="rk4",
                               step=0.005))
        fmukf(["init", str(d / "crane.fmu"), "-o", str(d / "ukf.toml"), "--sample-time",
               "0.02", "--integrator", "rk4", "--step", "0.005"], isolate=False)
        start = time.perf_counter()
        for f in sorted((d / "data").glob("*.csv")):
            with contextlib.redirect_stdout(io.StringIO()):
                fmukf(["run", str(d / "ukf.toml"), str(f), "-o", str(d / f"s-{f.name}")],
                      isolate=False)
        print(f"serial, in one process: {time.perf_counter() - start:.1f} s; load average "
              f"{os.getloadavg()[0]:.1f}")
        for workers in (1, 2):
            start = time.perf_counter()
            subprocess.run([sys.executable, "-m", "fmukf", "run", str(d / "ukf.toml"),
                            str(d / "data"), "-o", str(d / f"out{workers}"), "--workers",
                            str(workers)], check=True, capture_output=True)
            wall = time.perf_counter() - start
            rows = read_summary(d / f"out{workers}")
            busy = sum(r["run_time_s"] for r in rows) / len(rows)
            print(f"fmukf run --workers {workers}: {wall:.1f} s (command wall time, cluster "
                  f"start included); {busy:.3f} s per dataset in the workers; load average "
                  f"{os.getloadavg()[0]:.1f}")
    finally:
        shutil.rmtree(d)


if __name__ == "__main__":
    main()
