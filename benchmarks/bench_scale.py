"""``fmukf run`` on long logs: wall time and peak memory at 1e5 to 1e7 samples, Ctrl-C.

Run: ``python benchmarks/bench_scale.py [ROWS ...] [--parquet] [--smooth] [--stop-test]
[--work DIR]`` (default ``1000000`` rows, CSV in and out, in ``$TMPDIR/fmukf-bench-scale``).

The log: the crane example (``fmukf.examples.double_pendulum``, FMI 2) at 1 kHz under a
20 N, 0.2 Hz sine force, s and phi measured with the noise the spec's R says, 100 s
simulated once by :func:`fmukf.simulate.simulate` (RK4 at 1 ms; cached in the work
folder) and repeated to make ``ROWS`` samples, each repetition 1 s after the one before
ends, as a logger restarted with the plant (``fmukf run --allow-gaps`` restarts the
filter from the spec's initial estimate after each such gap). The spec: UKF, RK4 at 1 ms
(one step per sample), the generated defaults otherwise.

Each figure is one ``fmukf run SPEC LOG -o OUT`` in its own subprocess (isolated, as a
user runs it): its wall time and the peak resident memory of its processes
(``resource.getrusage(RUSAGE_CHILDREN).ru_maxrss`` in a fresh wrapper process, the
largest of the supervisor and the worker) and CPU time (user + system, all its processes
and threads; on a machine shared with other work the wall time grows with the load, the
CPU time much less). ``--stop-test`` also starts the run in a
pseudo-terminal, waits for the progress bar, sends SIGINT to its process group and
prints how long the run took to stop (exit status 130, no output left).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import re
import select
import shutil
import signal
import struct
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

_WRAP = r"""
import json, resource, subprocess, sys, time
t0 = time.perf_counter()
p = subprocess.run(sys.argv[1:], capture_output=True, text=True)
wall = time.perf_counter() - t0
use = resource.getrusage(resource.RUSAGE_CHILDREN)
rss, cpu = use.ru_maxrss * 1024, use.ru_utime + use.ru_stime
print(json.dumps({"rc": p.returncode, "wall": wall, "rss": rss, "cpu": cpu, "out": p.stdout,
                  "err": p.stderr[-2000:]}))
"""

BASE_SECONDS = 100.0
GAP = 1.0
DT = 0.001


def _log(work: Path, rows: int, parquet: bool) -> Path:
    """The log of ``rows`` samples (made once per size and format)."""
    from fmukf.examples import double_pendulum
    from fmukf.io import read_csv
    from fmukf.spec import FilterSpec
    from fmukf.table_stream import TableWriter

    fmu = work / "crane.fmu"
    if not fmu.exists():
        shutil.copy(double_pendulum(2), fmu)
    spec = work / "ukf.toml"
    if not spec.exists():
        FilterSpec.from_fmu(fmu, algorithm="ukf", sample_time=DT, integrator="rk4",
                            step=DT).save(spec)
    base = work / "base.parquet"
    if not base.exists():
        from fmukf.simulate import simulate
        from fmukf.io import write_csv

        loaded = FilterSpec.load(spec)
        R = {o.name: o.R for o in loaded.outputs}
        print(f"simulating {BASE_SECONDS:g} s of the crane at 1 kHz (once)...", flush=True)
        table = simulate(fmu, stop=BASE_SECONDS - DT, sample_time=DT,
                         inputs={"u": "sine(amplitude=20, frequency=0.2)"},
                         noise={name: float(np.sqrt(r)) for name, r in R.items()}, seed=0,
                         integrator="rk4", step=DT)
        write_csv(base, table)
    path = work / f"log-{rows}.{'parquet' if parquet else 'csv'}"
    if path.exists():
        return path
    table = read_csv(base)
    n = len(table["time"])
    chunk = 100_000
    with TableWriter(path) as writer:
        for a in range(0, rows, chunk):
            idx = np.arange(a, min(rows, a + chunk))
            piece = {k: v[idx % n] for k, v in table.items()}
            piece["time"] = (idx // n) * (BASE_SECONDS + GAP) + (idx % n) * DT
            writer.write(piece)
    return path


def _timed(cmd: list[str]) -> dict:
    out = subprocess.run([sys.executable, "-c", _WRAP, *cmd], check=True,
                         capture_output=True, text=True)
    return json.loads(out.stdout)


def _stop_test(work: Path, log: Path) -> dict:
    """Seconds from SIGINT to the run's exit, in a pseudo-terminal, 1 s after its bar shows."""
    import fcntl
    import termios

    fmukf = Path(sys.executable).with_name("fmukf")
    master, slave = os.openpty()
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 24, 100, 0, 0))
    out = work / "stopped.csv"
    proc = subprocess.Popen([str(fmukf), "run", "ukf.toml", log.name, "-o", out.name,
                             "--allow-gaps"],
                            cwd=work, stdin=slave, stdout=slave, stderr=slave,
                            start_new_session=True)
    os.close(slave)
    seen, bar, end = b"", None, time.monotonic() + 120
    while bar is None and time.monotonic() < end:
        if select.select([master], [], [], 0.1)[0]:
            seen += os.read(master, 65536)
            bar = re.search(rb"ukf filter:.*?\d+/\d+ \[\d\d:\d\d<\d\d:\d\d", seen)
    time.sleep(1.0)
    sent = time.monotonic()
    os.killpg(proc.pid, signal.SIGINT)
    rc = proc.wait(timeout=60)
    stopped = time.monotonic() - sent
    os.close(master)
    left = out.exists() or any(p.name.startswith(f".{out.name}.") for p in work.iterdir())
    return {"bar": bar is not None, "rc": rc, "stop_s": stopped, "left": left}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("rows", nargs="*", type=float, default=[1e6])
    parser.add_argument("--parquet", action="store_true", help="the log as Parquet")
    parser.add_argument("--smooth", action="store_true", help="also fmukf run --smooth")
    parser.add_argument("--stop-test", action="store_true", help="Ctrl-C in a terminal")
    parser.add_argument("--work", type=Path,
                        default=Path(tempfile.gettempdir()) / "fmukf-bench-scale")
    args = parser.parse_args()
    args.work.mkdir(exist_ok=True)
    fmukf = str(Path(sys.executable).with_name("fmukf"))
    print(f"{time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}, {platform.node()}, "
          f"{os.cpu_count()} cores, load average {os.getloadavg()[0]:.2f}")
    for rows in (int(r) for r in args.rows):
        log = _log(args.work, rows, args.parquet)
        out = args.work / f"est-{rows}.{'parquet' if args.parquet else 'csv'}"
        for smooth in (False, True) if args.smooth else (False,):
            cmd = [fmukf, "run", str(args.work / "ukf.toml"), str(log), "-o", str(out),
                   "--allow-gaps"]
            cmd += ["--smooth"] if smooth else []
            r = _timed(cmd)
            line = next((ln for ln in r["out"].splitlines() if ln.startswith("path:")), "?")
            print(f"{rows:>9} rows {log.suffix[1:]:>7}{' --smooth' if smooth else '':9}: "
                  f"rc {r['rc']}, {r['wall']:7.2f} s wall, {r['cpu']:7.2f} s CPU, peak RSS {r['rss'] / 2**20:7.0f} MiB, "
                  f"log {log.stat().st_size / 1e6:.0f} MB, estimates "
                  f"{out.stat().st_size / 1e6 if out.exists() else 0:.0f} MB; {line}",
                  flush=True)
            if r["rc"]:
                print(r["err"])
        if args.stop_test:
            s = _stop_test(args.work, log)
            print(f"{rows:>9} rows: Ctrl-C 1 s after the bar showed ({s['bar']}): exit "
                  f"{s['rc']} after {s['stop_s']:.2f} s, output left: {s['left']}")
    print(f"load average after: {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
