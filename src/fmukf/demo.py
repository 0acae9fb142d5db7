"""``fmukf demo``: the crane double pendulum end to end.

Build the crane FMU, simulate 10 s of a trolley pushed by a force pulse train with
measured trolley position ``s`` and upper joint angle ``phi``, run an EKF and a UKF
from a wrong initial guess, write a report per filter and print a summary.

The simulated truth is what the filters assume, so their consistency checks mean
what they say: the plant is disturbed at every sample by Gaussian process noise
``w_k`` of standard deviation :data:`PROCESS_NOISE` (a random force on the trolley
and random torques on the joints, as velocity kicks, and a far smaller drift in the
positions), and the filters' ``Q`` is its variance; the sensors add noise of
:data:`NOISE`, and ``R`` is its variance. The only differences left are the
filters' model error (RK4 with a 5 ms step against the truth's CVODE at
``rtol = 1e-8``) and their linearization (EKF) or sigma-point approximation
(UKF). With a consistent filter the mean NEES after settling is about ``nx = 6``
and the mean NIS about ``ny = 2``. The bounds the report prints for these means
treat the samples as independent; along one run the errors are correlated, so
the bounds are narrower than the real spread of a single run's mean.
"""

from __future__ import annotations

import dataclasses
import html
import shutil
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from fmukf.io import atomic_folder
from fmukf.settling import DEFAULT_SETTLE_FRACTION, describe, number

__all__ = ["run_demo", "STOP", "SAMPLE_TIME", "STEP", "FORCE", "NOISE", "PROCESS_NOISE",
           "GUESS_ERROR", "SETTLE_TIME"]

STOP = 10.0
"""Simulated time [s]."""
SAMPLE_TIME = 0.02
"""Sample period of the measurements and the filters [s]."""
STEP = 0.005
"""RK4 step of the filters' model of the crane [s]."""
FORCE = "prbs(amplitude=5, period=0.5, seed=2, order=5)"
"""The force on the trolley [N]: a pseudo-random pulse train."""
NOISE = {"s": 0.005, "phi": 0.005}
"""Measurement noise sd: trolley position [m], upper joint angle [rad]."""
PROCESS_NOISE = {"prismatic.s": 1e-4, "prismatic.v": 1e-3, "rev.phi": 1e-4, "rev.w": 1e-3,
                 "revolute2.phi": 1e-4, "revolute2.w": 1e-3}
"""Process noise sd per sample: positions [m], [rad]; velocities [m/s], [rad/s]."""
GUESS_ERROR = {"prismatic.s": 0.2, "rev.phi": 0.15, "revolute2.phi": -0.15}
"""How far the filters' initial guess is off the true start state [m], [rad]."""
SETTLE_TIME = DEFAULT_SETTLE_FRACTION * STOP
"""Seconds skipped before RMSE and consistency are judged: the rule of
:mod:`fmukf.settling` that ``fmukf run`` and ``fmukf report`` apply by default."""
SEED = 1
"""Seed of the simulated noise."""


def demo_spec(fmu: Path, x_true: dict[str, float], algorithm: str = "ekf"):
    """The crane filter spec: the wrong initial guess with a ``P0`` covering it
    (twice the error, at least 0.1), ``Q`` and ``R`` the variances of the simulated noise."""
    from fmukf.spec import FilterSpec

    spec = FilterSpec.from_fmu(fmu, algorithm=algorithm, sample_time=SAMPLE_TIME,
                               integrator="rk4", step=STEP)
    states = {}
    for name in spec.state_names:
        error = GUESS_ERROR.get(name, 0.0)
        states[name] = {"init": x_true[name] + error,
                        "P0": max((2.0 * error) ** 2, 0.1 ** 2),
                        "Q": PROCESS_NOISE[name] ** 2}
    outputs = {name: {"R": NOISE[name] ** 2} for name in spec.output_names}
    return spec.with_states(**states).with_outputs(**outputs)


def run_demo(out_dir: Path, *, echo: Callable[[str], Any] = print,
             progress: bool = False) -> dict[str, dict]:
    """Crane demo: build the FMU, simulate, run EKF and UKF, write reports; return metrics.

    Files in ``out_dir``: ``crane.fmu``, ``measurements.csv``, ``filter-<alg>.toml``,
    ``estimates-<alg>.csv``, ``report-<alg>/index.html`` and an ``index.html``
    linking both reports. The result maps ``"ekf"`` and ``"ukf"`` to their
    ``runtime`` [s], ``report`` folder and ``metrics``
    (:class:`fmukf.report.ReportMetrics`). The folder is built under a temporary
    name and moved into place at the end, so a failed demo leaves nothing behind;
    an existing ``out_dir`` is replaced only if it is empty or a previous demo.
    """
    t_start = time.perf_counter()
    out_dir = Path(out_dir)
    with atomic_folder(out_dir, "demo folder") as work:
        results, lines = _run(work, out_dir, echo, progress)
    for line in lines:
        echo(line)
    echo(f"reports: {out_dir / 'index.html'} (total {time.perf_counter() - t_start:.1f} s)")
    return {alg: dict(r, report=out_dir / r["report"].relative_to(work))
            for alg, r in results.items()}


def _run(work: Path, out_dir: Path, echo, progress: bool):
    """The demo's steps, writing into ``work`` (moved onto ``out_dir`` when all succeeded)."""
    from fmukf.estimator import Estimator
    from fmukf.examples import double_pendulum
    from fmukf.io import atomic_write_text, write_csv
    from fmukf.report import report_metrics, units_of, write_report
    from fmukf.simulate import simulate

    fmu = work / "crane.fmu"
    shutil.copyfile(double_pendulum(), fmu)
    echo(f"built the crane FMU: {out_dir / fmu.name}")
    data = simulate(fmu, stop=STOP, sample_time=SAMPLE_TIME, inputs={"u": FORCE}, noise=NOISE,
                    process_noise=PROCESS_NOISE, seed=SEED, progress=progress)
    write_csv(work / "measurements.csv", data)
    echo(f"simulated {STOP:g} s at {SAMPLE_TIME:g} s: force u = {FORCE}; sensor noise sd "
         + ", ".join(f"{k} {v:g}" for k, v in NOISE.items())
         + "; process noise sd per sample 1e-4 on positions, 1e-3 on velocities: "
         + str(out_dir / "measurements.csv"))
    echo("filters: Q and R are the variances of that noise, P0 covers the wrong initial guess")
    x_true = {k[:-len(":true")]: float(v[0]) for k, v in data.items() if k.endswith(":true")}
    spec = demo_spec(fmu, x_true)
    echo(_prepare_core())
    results: dict[str, dict] = {}
    for algorithm in ("ekf", "ukf"):
        spec_file = dataclasses.replace(spec, algorithm=algorithm).save(
            work / f"filter-{algorithm}.toml")
        estimator = Estimator.from_spec(spec_file)   # loads the FMU: not in the run time
        tic = time.perf_counter()
        run = estimator.run(data, progress=progress, source="measurements.csv")
        runtime = time.perf_counter() - tic
        table = run.to_table()
        write_csv(work / f"estimates-{algorithm}.csv", table)
        report = write_report(table, data, work / f"report-{algorithm}",
                              settle_time=SETTLE_TIME, units=units_of(fmu),
                              title=f"fmukf demo: crane, {algorithm.upper()}")
        results[algorithm] = {"runtime": runtime, "report": report,
                              "metrics": report_metrics(table, data, settle_time=SETTLE_TIME)}
    atomic_write_text(work / "index.html", _index_html(spec.state_names, results))
    return results, summary_lines(spec.state_names, x_true, spec, results)


def _prepare_core() -> str:
    """Build (on a machine's first run; then cached) and load the compiled filter core, so
    that the filters' run times hold no one-off compile; one line saying how it went."""
    from fmukf import engine

    if not engine.enabled():
        return "compiled filter core: off (FMUKF_ENGINE); the filters run in Python"
    tic = time.perf_counter()
    if engine.library() is None:
        return (f"compiled filter core: unavailable ({engine.unavailable_reason()}); the "
                f"filters run in Python")
    return (f"compiled filter core: ready in {time.perf_counter() - tic:.1f} s (built on a "
            f"machine's first run, then cached; not part of the run times below)")


def summary_lines(states, x_true, spec, results) -> list[str]:
    """The summary table: per state the true start, the guess and each filter's RMSE after
    settling, then run time and mean NEES / NIS against their chi-square means."""
    width = max(len(n) for n in states)
    head = f"  {'state':<{width}}  {'true x0':>9}  {'guess':>9}"
    for alg in results:
        head += f"  {alg.upper() + ' RMSE':>10}"
    lines = [f"RMSE and mean NEES / NIS {describe(SETTLE_TIME)}:", head]
    for n in states:
        line = f"  {n:<{width}}  {x_true[n]:>9.4g}  {spec.state(n).init:>9.4g}"
        for alg in results:
            line += f"  {results[alg]['metrics'].rmse(n):>10.3g}"
        lines.append(line)
    line = f"  {'runtime [s]':<{width}}  {'':>9}  {'':>9}"
    for alg in results:
        line += f"  {results[alg]['runtime']:>10.2f}"
    lines.append(line)
    for stat in ("nees", "nis"):
        line = f"  {'mean ' + stat.upper():<{width}}  {'':>9}  {'':>9}"
        found = None
        for alg in results:
            s = getattr(results[alg]["metrics"], stat)
            found = found or s
            line += f"  {number(s.mean) if s else '-':>10}"
        if found is not None:   # the same samples and dof for both filters
            lo, hi = found.mean_bounds
            line += (f"   (dof {found.dof}, {found.samples} samples; 95 % bounds of the mean "
                     f"[{number(lo)}, {number(hi)}])")
        lines.append(line)
    return lines


def _index_html(states, results) -> str:
    rows = "".join(
        f"<tr><td>{html.escape(n)}</td>"
        + "".join(f"<td>{r['metrics'].rmse(n):.3g}</td>" for r in results.values()) + "</tr>"
        for n in states)
    head = "".join(f"<th>{a.upper()} RMSE</th>" for a in results)
    links = "".join(f"<li><a href='report-{a}/index.html'>{a.upper()} report</a> "
                    f"(run time {r['runtime']:.2f} s)</li>" for a, r in results.items())
    return ("<!DOCTYPE html>\n<html><head><meta charset='utf-8'><title>fmukf demo</title>"
            "</head><body><h1>fmukf demo: crane state estimation</h1>"
            f"<ul>{links}</ul><table border='1'><tr><th>state</th>{head}</tr>{rows}</table>"
            "</body></html>\n")
