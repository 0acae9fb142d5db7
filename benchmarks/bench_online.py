"""The online UKF step of fmukf beside the C reference's step, side by side in one process.

Run: ``python benchmarks/bench_online.py [--quick]`` (about a minute on two cores).

The cases, the C reference (``c_reference.c``) and the interleaved timing (a warm-up
round, then 3 repetitions, each in its own shuffled order, median) are those of
``bench_engine.py``; the UKF with Merwe points alpha 1e-3, beta 2, kappa 0 on the crane
at 20 ms (RK4 at 5 ms) and at 1 kHz (one RK4 step per sample) and on the chain of
masses with n = 2 and 6 states. Columns, in microseconds per filter step (predict +
update), each fmukf variant on a new filter per run:

C
    the C reference's step over ``STEPS`` = 1000 steps;
run_filter
    ``run_filter`` over the same 1000 steps (one compiled loop);
ukf@50
    ``run_filter`` over 50 steps (its fixed cost: checks, set-up, result arrays);
Filter.step
    one ``filter.step(t0, t1, u, y, u1)`` call per sample (the controller's form);
predict+update
    ``filter.predict(u, t0, t1)`` then ``filter.update(y, u1, t1)`` per sample;
Estimator.step
    ``Estimator.step(t, u, y)`` per sample, on a spec with the same x0, P0, Q, R and
    points (``FilterSpec.for_model`` over the case's model); its first call (which
    makes the filter) is not timed.

then each of them over C. Nothing is asserted. ``--cpu`` times each run by the CPU time of
its thread (``time.thread_time``) instead of the wall clock: on a machine shared with other
work it leaves out the time the process waited for a core (every variant runs on the one
thread, the FMU's calls and the core included).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).parent
sys.path.insert(0, str(HERE))

import bench_engine  # noqa: E402
from bench_engine import (  # noqa: E402  (bench_engine and chain_plant live beside this file)
    ALPHA,
    BETA,
    KAPPA,
    SHORT,
    STEPS,
    KeptAlive,
    chain_case,
    compile_reference,
    crane_case,
    fmukf_run,
    measure,
    reference_run,
    run_header,
)
from fmukf.estimator import Estimator  # noqa: E402
from fmukf.filters import make_filter  # noqa: E402
from fmukf.spec import FilterSpec  # noqa: E402

COLUMNS = ("C", "run_filter", "ukf@50", "Filter.step", "predict+update", "Estimator.step")


def predict_update_run(case):
    """``filter.predict`` then ``filter.update`` per sample on a new filter per run."""
    filters = []
    t, u, y = case.t, case.u, case.y

    def prepare():
        filters.append(make_filter("ukf", case.model, x0=case.x0, P0=case.P0, Q=case.Q,
                                   R=case.R, alpha=ALPHA, beta=BETA, kappa=KAPPA))

    def run():
        f = filters.pop()
        f.update(y[0], u[0], t[0])
        for k in range(1, t.size):
            f.predict(u[k - 1], t[k - 1], t[k])
            f.update(y[k], u[k], t[k])
        assert f.engine_steps == 2 * t.size - 1, "the compiled core was not taken"
        return f.mean, t.size - 1
    run.prepare = prepare
    return run


def estimator_step_run(case):
    """``Estimator.step`` per sample; the first call (it makes the filter) in the set-up."""
    spec = FilterSpec.for_model(case.model, init=list(case.x0), P0=list(np.diag(case.P0)),
                                Q=list(np.diag(case.Q)), R=list(np.diag(case.R)),
                                algorithm="ukf", sample_time=case.dt,
                                options=dict(alpha=ALPHA, beta=BETA, kappa=KAPPA))
    est = Estimator(spec, model=case.model)
    t, u, y = case.t, case.u, case.y

    def prepare():
        est.reset()
        est.step(t[0], u[0], y[0])

    def run():
        for k in range(1, t.size):
            e = est.step(t[k], u[k], y[k])
        assert est.filter.engine_steps == 2 * t.size - 1, "the compiled core was not taken"
        return e.mean, t.size - 1
    run.prepare = prepare
    return run


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer samples (a smoke run)")
    ap.add_argument("--cpu", action="store_true", help="the thread's CPU time, not wall time")
    args = ap.parse_args()
    steps = SHORT if args.quick else STEPS
    if args.cpu:   # measure() reads its clock as time.perf_counter of bench_engine's module
        bench_engine.time = type("ThreadClock", (), {"perf_counter": staticmethod(
            time.thread_time)})
    print(run_header("bench_online.py"))
    print(f"UKF, microseconds per filter step (predict + update; "
          f"{'CPU time of the thread' if args.cpu else 'wall time'}), median of 3 interleaved runs "
          f"in shuffled order after a warm-up round; {steps} steps per run, ukf@50 over "
          f"{SHORT}\n")
    ratios = " ".join(f"{c + '/C':>8s}" for c in ("run", "@50", "step", "p+u", "est"))
    print(f"{'case':28s} " + " ".join(f"{c:>8s}" for c in ("C", "run", "ukf@50", "step()",
                                                            "p+u", "est.step")) + f" | {ratios}")
    with tempfile.TemporaryDirectory() as tmp:
        lib = compile_reference(Path(tmp))
        lib.ref_ukf.restype = None
        cases = [crane_case("crane (A) 20 ms / RK4 5 ms", 0.02, 0.005, steps + 1),
                 crane_case("crane (B) 1 kHz / RK4 1 ms", 0.001, 0.001, steps + 1)]
        cases += [chain_case(n, steps + 1) for n in (2, 6)]
        for case in cases:
            plant = KeptAlive(case.path, case.step)
            variants = [("C", reference_run(lib, plant, case, "ukf")),
                        ("run_filter", fmukf_run(case, "ukf")),
                        ("ukf@50", fmukf_run(case, "ukf", samples=SHORT + 1)),
                        ("Filter.step", fmukf_run(case, "ukf", online=True)),
                        ("predict+update", predict_update_run(case)),
                        ("Estimator.step", estimator_step_run(case))]
            med, _ = measure(variants)
            us = {k: v * 1e6 for k, v in med.items()}
            print(f"{case.label:28s} " + " ".join(f"{us[c]:8.1f}" for c in COLUMNS) + " | "
                  + " ".join(f"{us[c] / us['C']:8.2f}" for c in COLUMNS[1:]), flush=True)
            plant.close()
            case.model.close()
    print("\nC = c_reference.c (the same FMU calls and linear algebra in plain C); run = "
          "run_filter; step() = filter.step per sample; p+u = filter.predict + filter.update; "
          "est.step = Estimator.step")


if __name__ == "__main__":
    main()
