"""Reading and writing a large table: 1e6 rows, 4 columns, CSV and Parquet.

Run: ``python benchmarks/bench_io.py [ROWS]``. Writes the table once with
``fmukf.io.write_csv`` (17 significant digits per number), then reads it in a fresh
interpreter per format, 3 times, and prints the median wall time of ``read_csv``
and the growth of the peak resident memory (Linux ``VmHWM``) during the read
against the file size.
The line-by-line reader (what Arrow falls back to) is timed too for comparison.
"""

from __future__ import annotations

import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from fmukf.io import write_csv

_PROBE = r"""
import json, sys, time
from pathlib import Path
import numpy as np
from fmukf import io as fio
import pyarrow.csv, pyarrow.parquet  # imported before the baseline: count the read only

def peak_rss():  # the high-water mark of this process (kB); ru_maxrss would count the parent
    for line in open("/proc/self/status"):
        if line.startswith("VmHWM:"):
            return int(line.split()[1])

path, how = Path(sys.argv[1]), sys.argv[2]
base = peak_rss()
t0 = time.perf_counter()
data = fio.read_csv(path) if how == "read_csv" else fio._read_csv_lines(path, path.read_bytes())
wall = time.perf_counter() - t0
peak = peak_rss()
print(json.dumps({"wall": wall, "grow_bytes": (peak - base) * 1024,
                  "rows": len(next(iter(data.values())))}))
"""


def _probe(path: Path, how: str) -> dict:
    out = subprocess.run([sys.executable, "-c", _PROBE, str(path), how], check=True,
                         capture_output=True, text=True)
    return json.loads(out.stdout)


def main(rows: int = 1_000_000, repeats: int = 3) -> None:
    rng = np.random.default_rng(0)
    table = {"time": np.arange(rows) * 1e-3, "u": rng.standard_normal(rows),
             "s": rng.standard_normal(rows) * 1e-2, "phi": rng.standard_normal(rows)}
    with tempfile.TemporaryDirectory() as folder:
        for name, how in (("t.csv", "read_csv"), ("t.parquet", "read_csv"),
                          ("t.csv", "line-by-line")):
            path = Path(folder) / name
            if not path.exists():
                t0 = time.perf_counter()
                write_csv(path, table)
                print(f"write {name}: {time.perf_counter() - t0:.2f} s, "
                      f"{path.stat().st_size / 1e6:.1f} MB")
            runs = [_probe(path, how) for _ in range(repeats if how == "read_csv" else 1)]
            wall = statistics.median(r["wall"] for r in runs)
            grow = statistics.median(r["grow_bytes"] for r in runs)
            size = path.stat().st_size
            print(f"read {name:10s} {how:13s} {rows} rows: {wall:6.2f} s, peak memory "
                  f"+{grow / 1e6:.0f} MB = {grow / size:.2f}x the file")


if __name__ == "__main__":
    main(*(int(a) for a in sys.argv[1:]))
