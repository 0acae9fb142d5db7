"""A filter step on 1, 2 and 3 threads (``make_filter(..., threads=N)``), side by side.

Run: ``python benchmarks/bench_threads.py [--quick] [--states 50 100] [--threads 1 2 3]
[--repeats 9]``, or ``python benchmarks/bench_threads.py --pairs 10 [--sets 6] [--states
100]`` for the UKF on 1 and 2 threads alternated in pairs of 50-step runs (``--sets`` sets
of ``--pairs`` pairs, the round trip probed before and after each set, the median ratio
of each set's pairs): the speed-up where the cores are near and where they are far apart.

Plants: the crane (6 states, config A: 20 ms sample, RK4 at 5 ms) and the chain of
masses (``chain_plant.py``, 20 ms sample, RK4 at 5 ms) with the given state counts (50
states: 25 masses, 101 sigma points; 100 states: 50 masses). Each filter runs
``run_filter`` over the same data on the compiled core; the variants run interleaved
(the measurement of ``bench_engine.py``: a warm-up round, then 9 shuffled repetitions,
median) and every run's final mean is checked equal to the one-thread run's, bit for
bit. The table gives microseconds per filter step (predict + update) and the speed-up
over one thread. The machine's load (1-minute average) is printed before and after:
the threads share the cores with whatever else runs, so on a loaded machine the wall
times show no speed-up at all. The second table is independent of the load: the CPU
time per step of the whole process and of the calling thread alone (which runs its own
chunk and everything serial: Python, the linear algebra outside the shared-out outer
product), median of 3 runs; ``free-core bound`` = one thread's CPU time over the calling
thread's with N threads, the speed-up N free cores would give. Before and after, the
round trip of a cache line between two threads (``core_latency.c``, compiled here): where
it is several times its usual value (a virtual machine's host has put the vCPUs far apart)
every hand-off costs that much more and threads gain less. Nothing is asserted.
"""

from __future__ import annotations

import argparse
import ctypes
import os
import statistics
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np

from bench_engine import ALPHA, BETA, KAPPA, chain_case, crane_case, measure, run_header
from fmukf.filters import make_filter, run_filter


def threaded_run(case, alg: str, threads: int, steps: int):
    """``run_filter`` of a fresh filter on ``threads`` instances (set-up not timed)."""
    opts = dict(alpha=ALPHA, beta=BETA, kappa=KAPPA) if alg.startswith("ukf") else {}
    filters = []
    t, u, y = case.t[:steps + 1], case.u[:steps + 1], case.y[:steps + 1]

    def prepare():
        filters.append(make_filter(alg, case.model, x0=case.x0, P0=case.P0, Q=case.Q,
                                   R=case.R, threads=threads, **opts))

    def run():
        f = filters.pop()
        mean = run_filter(f, t, u, y).means[-1]
        assert f.engine_steps == 2 * t.size - 1, "the compiled core was not taken"
        return mean, t.size - 1
    run.prepare = prepare
    return run


def core_latency() -> ctypes.CDLL:
    """``core_latency.c`` compiled (``round_trip_ns(seconds)``)."""
    with tempfile.TemporaryDirectory(prefix="fmukf-bench-") as folder:
        lib = Path(folder) / "core_latency.so"
        subprocess.run([os.environ.get("CC", "cc"), "-O2", "-shared", "-fPIC", "-pthread", "-o",
                        str(lib), str(Path(__file__).with_name("core_latency.c"))], check=True)
        dll = ctypes.CDLL(str(lib))
    dll.round_trip_ns.restype = ctypes.c_double
    dll.round_trip_ns.argtypes = [ctypes.c_double]
    return dll


def cpu_split(case, alg: str, threads: int, steps: int) -> tuple[float, float]:
    """Seconds of CPU per step: the whole process's and the calling thread's (median of 3)."""
    total, main = [], []
    for _ in range(3):
        run = threaded_run(case, alg, threads, steps)
        run.prepare()
        c0, m0 = time.process_time(), time.thread_time()
        run()
        total.append((time.process_time() - c0) / steps)
        main.append((time.thread_time() - m0) / steps)
    return statistics.median(total), statistics.median(main)


def paired(states: list[int], pairs: int, sets: int, latency: ctypes.CDLL) -> None:
    """The ``--pairs`` measurement (see the module's docstring)."""
    steps = 50
    print(f"UKF, 1 and 2 threads alternated, {pairs} pairs of {steps}-step runs a set; "
          f"microseconds per step (medians) and the median of the pairs' ratios\n")
    for n in states:
        case = chain_case(n, steps + 1)
        for _ in range(sets):
            before = latency.round_trip_ns(0.2)
            times = {1: [], 2: []}
            for k in range(pairs):
                for threads in ((1, 2) if k % 2 == 0 else (2, 1)):
                    run = threaded_run(case, "ukf", threads, steps)
                    run.prepare()
                    t = time.perf_counter()
                    run()
                    times[threads].append((time.perf_counter() - t) / steps * 1e6)
            ratios = [a / b for a, b in zip(times[1], times[2])]
            print(f"chain {n} states: round trip {before:.0f} / "
                  f"{latency.round_trip_ns(0.2):.0f} ns, 1 thread "
                  f"{statistics.median(times[1]):.0f} us, 2 threads "
                  f"{statistics.median(times[2]):.0f} us, x2 {statistics.median(ratios):.2f} "
                  f"({min(ratios):.2f}-{max(ratios):.2f})", flush=True)
        case.model.close()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer steps (a smoke run)")
    ap.add_argument("--states", type=int, nargs="+",
                    help="chain sizes in states (default 50 100; with --pairs, 100)")
    ap.add_argument("--threads", type=int, nargs="+", default=[1, 2, 3])
    ap.add_argument("--algorithms", nargs="+", default=["ukf", "ukf-sr", "ekf"])
    ap.add_argument("--repeats", type=int, default=9,
                    help="interleaved repetitions per variant (default 9)")
    ap.add_argument("--pairs", type=int, default=0,
                    help="the paired measurement instead, this many pairs a set")
    ap.add_argument("--sets", type=int, default=6, help="sets of --pairs (default 6)")
    args = ap.parse_args()
    if args.pairs:
        latency = core_latency()
        print(run_header("bench_threads.py --pairs"))
        paired(args.states or [100], args.pairs, args.sets, latency)
        return
    steps = 40 if args.quick else 200
    latency = core_latency()
    print(run_header("bench_threads.py") + ", a cache line's round trip between two threads "
          f"{latency.round_trip_ns(0.3):.0f} ns")
    print(f"microseconds per filter step (predict + update) over {steps} steps, median of "
          f"{args.repeats} interleaved runs; x N: speed-up over 1 thread\n")
    cols = [f"{a} t{n}" for a in args.algorithms for n in args.threads]
    print(f"{'case':24s} " + " ".join(f"{c:>10s}" for c in cols) + " | "
          + " ".join(f"{a + ' x' + str(n):>10s}" for a in args.algorithms
                     for n in args.threads if n != 1))
    cases = [crane_case("crane (A) 6 states", 0.02, 0.005, steps + 1)]
    cases += [chain_case(n, steps + 1) for n in args.states or [50, 100]]
    splits = []
    for case in cases:
        variants = [(f"{a} t{n}", threaded_run(case, a, n, steps))
                    for a in args.algorithms for n in args.threads]
        med, final = measure(variants, repeats=args.repeats)
        for a in args.algorithms:
            for n in args.threads:
                if not np.array_equal(final[f"{a} t{n}"], final[f"{a} t{args.threads[0]}"]):
                    raise SystemExit(f"{case.label} {a}: {n} threads differ from "
                                     f"{args.threads[0]}")
        us = {k: v * 1e6 for k, v in med.items()}
        label = case.label if "crane" in case.label else f"chain {case.nx} states"
        print(f"{label:24s} " + " ".join(f"{us[c]:10.1f}" for c in cols) + " | "
              + " ".join(f"{us[f'{a} t1'] / us[f'{a} t{n}']:10.2f}" for a in args.algorithms
                         for n in args.threads if n != 1))
        cpu = {n: cpu_split(case, args.algorithms[0], n, steps) for n in args.threads}
        one = cpu[args.threads[0]][0]
        splits.append(f"{label:24s} " + "  ".join(
            f"t{n} {cpu[n][0] * 1e6:8.1f} {cpu[n][1] * 1e6:8.1f} {one / cpu[n][1]:5.2f}"
            for n in args.threads))
        case.model.close()
    print(f"\n{args.algorithms[0]}: CPU microseconds per step, whole process / calling thread, "
          f"and the free-core bound (one thread's CPU / the calling thread's)")
    print("\n".join(splits))
    print(f"\nload {os.getloadavg()[0]:.1f} and a round trip of "
          f"{latency.round_trip_ns(0.3):.0f} ns at the end; every run's final mean equal to "
          f"one thread's, bit for bit")


if __name__ == "__main__":
    main()
