"""A filter step on 1, 2 and 3 threads (``make_filter(..., threads=N)``), side by side.

Run: ``python benchmarks/bench_threads.py [--quick] [--states 50 100] [--threads 1 2 3]``.

Plants: the crane (6 states, config A: 20 ms sample, RK4 at 5 ms) and the chain of
masses (``chain_plant.py``, 20 ms sample, RK4 at 5 ms) with the given state counts (50
states: 25 masses, 101 sigma points; 100 states: 50 masses). Each filter runs
``run_filter`` over the same data on the compiled core; the variants run interleaved
(the measurement of ``bench_engine.py``: a warm-up round, then shuffled repetitions,
median) and every run's final mean is checked equal to the one-thread run's, bit for
bit. The table gives microseconds per filter step (predict + update) and the speed-up
over one thread. The machine's load (1-minute average) is printed before and after:
the threads share the cores with whatever else runs, so on a loaded machine the wall
times show no speed-up at all. The second table is independent of the load: the CPU
time per step of the whole process and of the calling thread alone (which runs its own
chunk and everything serial: Python, the linear algebra outside the shared-out outer
product), median of 3 runs; ``free-core bound`` = one thread's CPU time over the calling
thread's with N threads, the speed-up N free cores would give. Nothing is asserted.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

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


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer steps (a smoke run)")
    ap.add_argument("--states", type=int, nargs="+", default=[50, 100],
                    help="chain sizes in states (default 50 100)")
    ap.add_argument("--threads", type=int, nargs="+", default=[1, 2, 3])
    ap.add_argument("--algorithms", nargs="+", default=["ukf", "ukf-sr", "ekf"])
    args = ap.parse_args()
    steps = 40 if args.quick else 200
    print(run_header("bench_threads.py"))
    print(f"microseconds per filter step (predict + update) over {steps} steps, median of "
          f"interleaved runs; x N: speed-up over 1 thread\n")
    cols = [f"{a} t{n}" for a in args.algorithms for n in args.threads]
    print(f"{'case':24s} " + " ".join(f"{c:>10s}" for c in cols) + " | "
          + " ".join(f"{a + ' x' + str(n):>10s}" for a in args.algorithms
                     for n in args.threads if n != 1))
    cases = [crane_case("crane (A) 6 states", 0.02, 0.005, steps + 1)]
    cases += [chain_case(n, steps + 1) for n in args.states]
    splits = []
    for case in cases:
        variants = [(f"{a} t{n}", threaded_run(case, a, n, steps))
                    for a in args.algorithms for n in args.threads]
        med, final = measure(variants)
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
    print(f"\nload {os.getloadavg()[0]:.1f} at the end; every run's final mean equal to one "
          f"thread's, bit for bit")


if __name__ == "__main__":
    main()
