"""The ``fmukf`` command line: init, simulate, run, report, demo.

Every command has ``--help``. Mistakes in the command line exit with status 2,
failures of the work (bad files, names, data, numerical trouble) with status 1;
both print one line on stderr and no traceback unless ``--verbose`` is given.
Every file is written atomically, so a failed command leaves no partial output.

The commands that run FMU code (init, simulate, run, demo) run in a supervised
worker process (:mod:`fmukf.isolation.command`): a crash of the FMU's native code
becomes one line naming the FMU, the FMI function, the signal and the simulation
time, with exit status 1; so does an FMI call that has not returned within
``--call-timeout`` seconds. ``--no-isolate`` or ``FMUKF_ISOLATE=0`` run them in this
process instead (``main(argv, isolate=False)`` from Python).
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import traceback
import warnings
from collections.abc import Sequence
from pathlib import Path

from fmukf.errors import DataError, FmukfError, SpecError
from fmukf.messages import failure_line, gated_warning, one_line

__all__ = ["main", "build_parser"]


class CommandLineError(FmukfError):
    """A command-line argument is malformed (exit status 2)."""


class _Parser(argparse.ArgumentParser):
    """An ArgumentParser whose mistakes are one line on stderr and exit status 2."""

    def error(self, message: str):  # noqa: D401 - argparse hook
        self.exit(2, f"{self.prog}: error: {message} (see --help)\n")


# ---- argument types ------------------------------------------------------------------


def _finite(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"{text!r} is not a finite number")
    return value


def _positive(text: str) -> float:
    value = _finite(text)
    if value <= 0:
        raise argparse.ArgumentTypeError(f"{text!r} must be > 0")
    return value


def _seconds_or_zero(text: str) -> float:
    value = _finite(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"{text!r} must be >= 0")
    return value


def _count(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"{text!r} must be >= 1")
    return value


def _count_or_zero(text: str) -> int:
    return 0 if text.strip() == "0" else _count(text)


def _assignment(text: str) -> tuple[str, str]:
    name, sep, value = text.partition("=")
    if not sep or not name.strip() or not value.strip():
        raise argparse.ArgumentTypeError(f"{text!r} must have the form NAME=VALUE")
    return name.strip(), value.strip()


def _pairs(items, option: str, numeric: bool) -> dict:
    out: dict = {}
    for name, value in items or ():
        if name in out:
            raise CommandLineError(f"{option} {name}=... is given more than once")
        if numeric:
            try:
                number = float(value)
            except ValueError:
                raise CommandLineError(f"{option} {name}={value}: {value!r} is not a "
                                       f"number") from None
            out[name] = number
        else:
            out[name] = value
    return out


def _output_file(path: str, inputs: Sequence = ()) -> Path:
    """The ``-o`` file: its folder must exist, it must not be a folder nor one of ``inputs``."""
    from fmukf.io import check_output_not_input, output_folder

    p = Path(path)
    if p.is_dir():
        raise DataError(f"output {p} is a folder; give a file name")
    output_folder(p)
    check_output_not_input(p, inputs)
    return p


def _data_file(path: str, what: str = "data file") -> Path:
    """An input table: a regular file (never a device or FIFO, which would block)."""
    from fmukf.io import check_input_file

    return check_input_file(path, what)


def _progress_wanted() -> bool:
    return sys.stderr.isatty()


# ---- commands ------------------------------------------------------------------------


def cmd_init(args) -> int:
    from fmukf.spec import FilterSpec

    out = _output_file(args.output, [] if args.fmu.startswith("fmukf:") else [args.fmu])
    if out.exists() and not args.force:
        raise DataError(f"{out} exists; pass --force to overwrite it")
    spec = FilterSpec.from_fmu(args.fmu, algorithm=args.algorithm, sample_time=args.sample_time,
                               integrator=args.integrator, step=args.step,
                               estimate=tuple(args.estimate or ()))
    spec.save(out)
    estimated = (f", estimated parameters: {', '.join(spec.estimated_names)}"
                 if spec.estimated else "")
    print(f"wrote {out}: {len(spec.states)} states ({', '.join(spec.state_names)}){estimated}, "
          f"inputs: {', '.join(spec.input_names) or 'none'}, "
          f"outputs: {', '.join(spec.output_names) or 'none'}; algorithm {spec.algorithm}, "
          f"sample time {spec.sample_time:g} s")
    print(f"edit init / Q / P0 / R there, then: fmukf run {out} DATA.csv -o estimates.csv")
    return 0


def cmd_simulate(args) -> int:
    from fmukf.io import write_csv
    from fmukf.simulate import simulate

    from fmukf.examples import resolve_fmu

    from fmukf.signals import CsvSignal, parse_signal

    fmu = resolve_fmu(args.fmu)
    inputs = _pairs(args.input, "--input", numeric=False)
    signal_files = [sig.file for sig in map(parse_signal, inputs.values())
                    if isinstance(sig, CsvSignal)]
    out = _output_file(args.output, [fmu, *signal_files])
    noise = _pairs(args.noise, "--noise", numeric=True)
    process_noise = _pairs(args.process_noise, "--process-noise", numeric=True)
    table = simulate(fmu, stop=args.stop, sample_time=args.sample_time, start=args.start,
                     inputs=inputs, noise=noise, process_noise=process_noise, seed=args.seed,
                     x0=_pairs(args.initial, "--initial", numeric=True) or None,
                     integrator=args.integrator, step=args.step, rtol=args.rtol, atol=args.atol,
                     parameters=_pairs(args.parameter, "--parameter", numeric=True),
                     progress=_progress_wanted())
    write_csv(out, table)
    n = table["time"].size
    print(f"wrote {out}: {n} samples, t = {table['time'][0]:g} .. {table['time'][-1]:g} s, "
          f"{len(table)} columns")
    return 0


def _print_run_summary(summary: dict) -> None:
    from fmukf.settling import describe

    parts = [f"{summary.get('algorithm', '?')}: {summary.get('samples', '?')} samples"]
    if "mean_nis" in summary and math.isfinite(summary["mean_nis"]):
        parts.append(f"mean NIS {summary['mean_nis']:.3g} (dof {summary.get('nis_dof', '?')})")
    if "mean_nees" in summary:
        parts.append(f"mean NEES {summary['mean_nees']:.3g}")
    print(", ".join(parts))
    if summary.get("gated"):
        print(f"innovation gate: skipped {summary['gated']} implausible measurement(s), data "
              f"rows {summary['gated_rows']} (marked in the '<output>:gated' columns)")
        warning = gated_warning(summary["gated"], summary["samples"])
        if warning is not None:
            print(f"fmukf: warning: {warning} (check init, P0, Q and R) rather than met "
                  f"outliers", file=sys.stderr)
    rmse = {k[len("rmse:"):]: v for k, v in summary.items() if k.startswith("rmse:")}
    if rmse:
        width = max(len(k) for k in rmse)
        print(f"RMSE {describe(summary['settle_time'])}:")
        for name, value in rmse.items():
            smoothed = summary.get(f"rmse_smoothed:{name}")
            tail = "" if smoothed is None else f"  (smoothed {smoothed:.4g})"
            print(f"  {name:<{width}}  {value:.4g}{tail}")


def _fleet_wanted(args) -> bool:
    """Whether ``run`` estimates a fleet: several DATA, a folder or glob, or a fleet option."""
    if len(args.data) > 1 or args.workers or args.scheduler or args.resume \
            or args.retries is not None:
        return True
    data = Path(args.data[0])
    return data.is_dir() or (not data.exists() and any(c in args.data[0] for c in "*?["))


def cmd_run(args) -> int:
    if _fleet_wanted(args):
        from fmukf.fleet.command import run_fleet_command

        return run_fleet_command(args, progress=_progress_wanted())
    from fmukf.estimator import Estimator
    from fmukf.io import read_csv, write_csv

    args.data = args.data[0]
    out = _output_file(args.output, [args.spec, args.data])
    data_path = _data_file(args.data)
    estimator = Estimator.from_spec(args.spec)
    _output_file(args.output, [estimator.spec.fmu_path])
    data = read_csv(data_path)
    result = estimator.run(data, progress=_progress_wanted(), source=str(args.data),
                           allow_gaps=args.allow_gaps, smooth=args.smooth)
    write_csv(out, result.to_table())
    print(f"wrote {out}")
    route = getattr(estimator.model, "route", None)   # estimated parameters: how they were set
    if route:
        print(route)
    _print_run_summary(result.summary(args.settle_time))
    return 0


def _tune_fleet_wanted(args) -> bool:
    """Whether ``tune`` works on a fleet: several DATA, a folder or glob, or a fleet option."""
    if len(args.data) > 1 or args.workers or args.scheduler or args.per_unit:
        return True
    data = Path(args.data[0])
    return data.is_dir() or (not data.exists() and any(c in args.data[0] for c in "*?["))


def cmd_tune(args) -> int:
    if _tune_fleet_wanted(args):
        return _tune_fleet(args)
    from fmukf.estimator import Estimator
    from fmukf.io import read_csv
    from fmukf.tuning import parse_tune, tune

    args.data = args.data[0]
    out = _output_file(args.output, [args.spec, args.data])
    data_path = _data_file(args.data)
    estimator = Estimator.from_spec(args.spec)
    try:
        entries = parse_tune(args.tune, estimator.spec)
    except ValueError as exc:
        raise SpecError(str(exc)) from None
    data = read_csv(data_path)
    res = tune(estimator.spec, data, [str(e) for e in entries], source=str(args.data),
               estimator=estimator)
    res.spec.save(out)
    _print_tuned(out, res)
    return 0


def _tune_fleet(args) -> int:
    from fmukf.fleet import FAILED_STATUS_BASE
    from fmukf.fleet.datasets import expand_inputs
    from fmukf.fleet.tune import tune_fleet, tune_per_unit

    if args.per_unit and Path(args.output).suffix.lower() != ".csv":
        raise CommandLineError(f"-o {args.output}: with --per-unit the output is the CSV table "
                               f"of the tuned values per dataset; give a .csv file name")
    out = _output_file(args.output, [args.spec, *(d.path for d in expand_inputs(args.data))])
    options = {"workers": args.workers, "scheduler": args.scheduler,
               "progress": _progress_wanted(), "call_timeout": getattr(args, "call_timeout", None)}
    try:
        if args.per_unit:
            table = tune_per_unit(args.spec, args.data, args.tune, **options)
        else:
            res = tune_fleet(args.spec, args.data, args.tune, **options)
    except ValueError as exc:
        raise SpecError(str(exc)) from None
    if args.per_unit:
        table.write_csv(out)
        print(f"wrote {out}: {len(table.rows) - table.failed} of {len(table.rows)} dataset(s) "
              f"tuned, {table.failed} failed")
        for r in table.rows:
            if r["status"] != "ok":
                print(f"fmukf tune: failed: {r['dataset']}: {r['error']}", file=sys.stderr)
        return FAILED_STATUS_BASE + min(table.failed, 100) if table.failed else 0
    res.spec.save(out)
    _print_tuned(out, res)
    return 0


def _print_tuned(out: Path, res) -> None:
    from fmukf.tuning import BOUNDARY_LOG_LIKELIHOOD

    lo, hi = res.nis_bounds
    print(f"wrote {out}")
    print(f"log-likelihood {res.log_likelihood_before:.6g} -> {res.log_likelihood_after:.6g} "
          f"({res.evaluations} filter runs)")
    print(f"mean NIS {res.mean_nis_before:.4g} -> {res.mean_nis_after:.4g} "
          f"(95 % bounds {lo:.4g} to {hi:.4g})")
    width = max(len(k) for k in res.after)
    for key in res.after:
        note = (f"  (no drift seen: the best Q > 0 beats Q = 0 by {res.constant[key]:.2g} in "
                f"log-likelihood, below the boundary test's {BOUNDARY_LOG_LIKELIHOOD:.3g}: a "
                f"constant parameter)" if key in res.constant else "")
        print(f"  {key:<{width}}  {res.before[key]:.4g} -> {res.after[key]:.4g}{note}")


def _print_metrics(metrics) -> None:
    from fmukf.settling import describe

    if metrics.variables:
        width = max(len(v.name) for v in metrics.variables)
        print(f"{describe(metrics.settle_time)}:")
        print(f"  {'variable':<{width}}  {'RMSE':>10}  {'mean sd':>10}  {'in ±3 sd':>8}")
        for v in metrics.variables:
            print(f"  {v.name:<{width}}  {v.rmse:>10.4g}  {v.mean_sd:>10.4g}  "
                  f"{100 * v.inside_3sd:>7.1f}%")
    for s in (metrics.nees, metrics.nis):
        if s is not None:
            verdict = "consistent" if s.consistent else "outside the 95% bounds"
            print(f"  mean {s.name} {s.mean:.3g} (dof {s.dof}; 95% bounds of the mean "
                  f"[{s.mean_bounds[0]:.3g}, {s.mean_bounds[1]:.3g}]): {verdict}")


def cmd_report(args) -> int:
    if Path(args.estimates).is_dir():
        from fmukf.fleet.report import write_fleet_report

        out = write_fleet_report(args.estimates, args.output, settle_time=args.settle_time)
        print(f"wrote {out / 'index.html'}")
        return 0
    if args.output is None:
        raise CommandLineError("-o/--output is required for an estimates file (the report "
                               "folder to write)")
    from fmukf.io import read_csv
    from fmukf.report import report_metrics, units_of, write_report

    from fmukf.io import check_output_not_input

    check_output_not_input(args.output, [args.estimates, args.measurements, args.spec])
    estimates = read_csv(_data_file(args.estimates, "estimates file"))
    measurements = (None if args.measurements is None
                    else read_csv(_data_file(args.measurements, "measurements file")))
    sources = (str(args.estimates), str(args.measurements))
    metrics = report_metrics(estimates, measurements, settle_time=args.settle_time,
                             sources=sources)
    units = {}
    if args.spec is not None:
        from fmukf.spec import FilterSpec

        units = units_of(FilterSpec.load(args.spec).fmu_path)
    out = write_report(estimates, measurements, args.output, settle_time=args.settle_time,
                       title=args.title or f"fmukf report: {Path(args.estimates).name}",
                       sources=sources, units=units)
    print(f"wrote {out / 'index.html'}")
    _print_metrics(metrics)
    return 0


def cmd_demo(args) -> int:
    from fmukf.demo import run_demo

    run_demo(Path(args.output), echo=print, progress=_progress_wanted())
    return 0


# ---- the parser -----------------------------------------------------------------------

FMU_HELP = ("the plant FMU (a .fmu file or an extracted FMU folder), or "
            "fmukf:examples/double_pendulum for the example crane")
SETTLE_HELP = ("seconds skipped at the start for RMSE and consistency figures (default: the "
               "first 20 %% of the run; the same rule in run, report and demo)")


def cmd_export(args) -> int:
    from fmukf.export import export_fmu

    out = _output_file(args.output, [args.spec])
    path = export_fmu(args.spec, out, fmi_version=args.fmi_version)
    print(f"wrote {path}: FMI {args.fmi_version}.0 Co-Simulation estimator of {args.spec}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    """The ``fmukf`` argument parser with its five sub-commands."""
    from fmukf.signals import signal_help
    from fmukf.spec import ALGORITHMS, integrator_names

    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("-v", "--verbose", action="store_true", default=argparse.SUPPRESS,
                        help="show the full traceback on errors")
    common.add_argument("--no-isolate", action="store_true", default=argparse.SUPPRESS,
                        help="run the FMU in this process, not in a supervised worker process "
                             "(also: environment FMUKF_ISOLATE=0); a crash of the FMU's code "
                             "then ends fmukf without a message")
    supervised = argparse.ArgumentParser(add_help=False, parents=[common])
    supervised.add_argument("--call-timeout", type=_seconds_or_zero, metavar="S",
                            default=argparse.SUPPRESS,
                            help="stop the worker process when one FMI call has not "
                                 "returned within S seconds (an FMU stuck in an endless "
                                 "loop), with a message naming the call; 0: no limit "
                                 "(default 60, or the spec's [fmu] call_timeout; it holds "
                                 "in a fleet's Dask workers too)")
    parser = _Parser(prog="fmukf", parents=[common],
                     description="Kalman-type state estimation (EKF, SR-EKF, UKF, SR-UKF) "
                                 "for plant models packaged as FMUs.",
                     epilog="Typical use: fmukf init plant.fmu -o filter.toml; edit it; "
                            "fmukf run filter.toml data.csv -o estimates.csv; "
                            "fmukf report estimates.csv -o report/. Try: fmukf demo")
    parser.add_argument("--version", action="version", version=_version())
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    sub.required = True

    p = sub.add_parser("init", parents=[supervised], help="write a filter spec for an FMU",
                       description="Generate a filter spec (TOML) for any FMU, with defaults "
                                   "scaled by the FMU's nominal and start values.")
    p.add_argument("fmu", metavar="PLANT.fmu", help=FMU_HELP)
    p.add_argument("-o", "--output", required=True, metavar="FILTER.toml",
                   help="spec file to write")
    p.add_argument("--algorithm", choices=ALGORITHMS, default="ukf",
                   help="filter algorithm (default: ukf)")
    p.add_argument("--sample-time", type=_positive, metavar="DT",
                   help="clock period in s (default: the FMU's default-experiment step, "
                        "else 0.01)")
    p.add_argument("--integrator", metavar="NAME",
                   help=f"integrator: {', '.join(integrator_names()[:-1])}, or fmu (a "
                        f"Co-Simulation FMU's own solver)")
    p.add_argument("--step", type=_positive, metavar="H",
                   help="integrator step in s (default: sample time / 10)")
    p.add_argument("--estimate", action="append", metavar="PARAMETER",
                   help="estimate this FMU parameter with the states (repeatable): writes "
                        "[parameters.\"PARAMETER\"] with init = its start value, P0 from its "
                        "scale, Q = 0 and the FMU's declared min / max")
    p.add_argument("--force", action="store_true", help="overwrite an existing spec file")
    p.set_defaults(func=cmd_init)

    p = sub.add_parser("simulate", parents=[supervised],
                       help="simulate an FMU and write noisy measurements",
                       description="Simulate the plant with sampled inputs held over each "
                                   "sample interval (zero-order hold) and write time, inputs, "
                                   "measured outputs (with noise) and the true value of every "
                                   "state and output as '<name>:true'.",
                       epilog="Signals (keyword arguments only; times in s, frequencies in Hz): "
                              + "; ".join(signal_help().splitlines())
                              + ". A bare number is a constant.")
    p.add_argument("fmu", metavar="PLANT.fmu", help=FMU_HELP)
    p.add_argument("--stop", type=_finite, required=True, metavar="T", help="stop time in s")
    p.add_argument("--sample-time", type=_positive, required=True, metavar="DT",
                   help="sample period in s")
    p.add_argument("--start", type=_finite, default=0.0, metavar="T0",
                   help="start time in s (default 0)")
    p.add_argument("--input", type=_assignment, action="append", metavar="NAME=SIGNAL",
                   help="input signal, e.g. u='sine(amplitude=2, frequency=0.5)' (repeatable; "
                        "inputs not given hold their start value)")
    p.add_argument("--noise", type=_assignment, action="append", metavar="OUTPUT=SD",
                   help="standard deviation of Gaussian noise on a measured output "
                        "(repeatable)")
    p.add_argument("--process-noise", type=_assignment, action="append", metavar="STATE=SD",
                   help="standard deviation of Gaussian noise added to a state at every sample "
                        "(the discrete-time disturbance a filter's Q = SD^2 models; repeatable)")
    p.add_argument("--seed", type=int, default=None, metavar="N", help="noise seed")
    p.add_argument("--initial", type=_assignment, action="append", metavar="STATE=VALUE",
                   help="override a state's start value (repeatable)")
    p.add_argument("--parameter", type=_assignment, action="append", metavar="NAME=VALUE",
                   help="override a plant parameter (repeatable)")
    p.add_argument("--integrator", metavar="NAME",
                   help="truth integrator (default: cvode with rtol 1e-11, atol 1e-13 x nominal; fmu "
                        "for a Co-Simulation-only FMU)")
    p.add_argument("--step", type=_positive, metavar="H",
                   help="integrator step in s (default: sample time / 10)")
    p.add_argument("--rtol", type=_positive, help="relative tolerance (cvode)")
    p.add_argument("--atol", type=_positive, help="absolute tolerance (cvode)")
    p.add_argument("-o", "--output", required=True, metavar="MEASUREMENTS.csv",
                   help="CSV file to write")
    p.set_defaults(func=cmd_simulate)

    p = sub.add_parser("run", parents=[supervised],
                       help="run a filter spec over a CSV file or a fleet of them",
                       description="Run the filter of a spec over logged data and write the "
                                   "estimates: time, every state and output, '<name>:sd', "
                                   "'<output>:innovation', nis (and nees when the data hold "
                                   "'<state>:true' columns).",
                       epilog="Exit status of a fleet: 0 when every dataset was estimated, "
                              "10 + N when N datasets failed (at most 110; each is a row of "
                              "the summary with its error), 130 when interrupted (rerun with "
                              "--resume).")
    p.add_argument("spec", metavar="FILTER.toml", help="filter spec")
    p.add_argument("data", metavar="DATA", nargs="+",
                   help="data: a CSV (or Parquet) file with the columns the spec names; "
                        "several files, globs or folders (or a Parquet dataset partitioned "
                        "by a 'unit' column) estimate a fleet in parallel on Dask")
    p.add_argument("-o", "--output", required=True, metavar="ESTIMATES.csv|OUT_DIR",
                   help="file to write; for a fleet, the folder for estimates/<dataset>.csv "
                        "and summary.csv / summary.parquet")
    p.add_argument("--settle-time", type=_finite, metavar="S", help=SETTLE_HELP)
    p.add_argument("--allow-gaps", action="store_true",
                   help="restart the filter after each time gap of more than 100 filter "
                        "periods, the states from the spec's initial estimate, estimated "
                        "parameters from their estimate before the gap (default: such data "
                        "are refused before integration, naming the rows)")
    p.add_argument("--smooth", action="store_true",
                   help="add the fixed-interval smoothed estimates (RTS for ekf / ekf-sr, "
                        "unscented RTS for ukf / ukf-sr) as '<state>:smoothed' and "
                        "'<state>:smoothed_sd' columns")
    fleet = p.add_argument_group("fleet (several datasets on a Dask cluster)")
    fleet.add_argument("--workers", type=_count, metavar="N",
                       help="worker processes of the local Dask cluster (default: the "
                            "machine's cores)")
    fleet.add_argument("--scheduler", metavar="ADDRESS",
                       help="use a running Dask scheduler (e.g. tcp://host:8786, from 'dask "
                            "scheduler' with 'dask worker ADDRESS' on each machine) instead "
                            "of a local cluster")
    fleet.add_argument("--retries", type=_count_or_zero, metavar="N",
                       help="deaths of a worker running a dataset before the dataset is "
                            "recorded as failed (local cluster; default 2)")
    fleet.add_argument("--resume", action="store_true",
                       help="skip datasets whose estimates are complete from an earlier run "
                            "of the same spec and options into OUT_DIR")
    p.set_defaults(func=cmd_run)

    p = sub.add_parser("tune", parents=[supervised], help="tune Q and R by maximum likelihood",
                       description="Maximize the filter's innovation log-likelihood on logged "
                                   "data over diagonal Q / R entries (in log space, SciPy's "
                                   "L-BFGS-B) and write the spec with the tuned values, its "
                                   "comments and layout kept. An entry the likelihood is flat "
                                   "in is refused as unidentifiable, by name. Several "
                                   "datasets tune one shared Q / R (the summed "
                                   "log-likelihood), or each its own with --per-unit, in "
                                   "parallel on Dask.",
                       epilog="Exit status with --per-unit: 0 when every dataset was tuned, "
                              "10 + N when N datasets failed (at most 110; each is a row of "
                              "the table with its error).")
    p.add_argument("spec", metavar="FILTER.toml", help="filter spec (the start values)")
    p.add_argument("data", metavar="DATA", nargs="+",
                   help="data: a CSV (or Parquet) file with the columns the spec names; "
                        "several files, globs or folders (or a Parquet dataset partitioned "
                        "by a 'unit' column) tune over a fleet")
    p.add_argument("-o", "--output", required=True, metavar="TUNED.toml|TABLE.csv",
                   help="spec file to write; with --per-unit, the CSV table to write (dataset, "
                        "each tuned entry, log-likelihood before / after, status, error)")
    p.add_argument("--tune", action="append", metavar="ENTRIES",
                   help="what to tune: Q (every state), R (every output), Q:<state>, "
                        "Q:<estimated parameter> (its random-walk variance), R:<output>, "
                        "comma-separated or repeated (default Q,R)")
    fleet = p.add_argument_group("fleet (several datasets on a Dask cluster)")
    fleet.add_argument("--per-unit", action="store_true",
                       help="tune each dataset on its own and write a table, instead of one "
                            "Q / R shared by the fleet")
    fleet.add_argument("--workers", type=_count, metavar="N",
                       help="worker processes of the local Dask cluster (default: the "
                            "machine's cores)")
    fleet.add_argument("--scheduler", metavar="ADDRESS",
                       help="use a running Dask scheduler (e.g. tcp://host:8786) instead of a "
                            "local cluster")
    p.set_defaults(func=cmd_tune)

    p = sub.add_parser("report", parents=[common], help="plot estimates into an HTML report",
                       description="Write PNG figures and index.html: measured vs estimated "
                                   "outputs, states with ±3 sd bands and truth, errors, RMSE "
                                   "after settling, NEES / NIS against chi-square bounds.")
    p.add_argument("estimates", metavar="ESTIMATES.csv|OUT_DIR",
                   help="output of 'fmukf run', or the folder of a fleet run (then the fleet "
                        "report: NIS and RMSE per dataset sorted, outliers marked, links to "
                        "the datasets' own reports)")
    p.add_argument("--measurements", metavar="MEASUREMENTS.csv",
                   help="measured outputs and ':true' columns (e.g. from 'fmukf simulate')")
    p.add_argument("-o", "--output", metavar="DIR",
                   help="report folder (required for an estimates file; a fleet's default: "
                        "OUT_DIR/report)")
    p.add_argument("--settle-time", type=_finite, metavar="S", help=SETTLE_HELP)
    p.add_argument("--spec", metavar="FILTER.toml",
                   help="the filter spec of the run: its FMU's units label the axes and tables")
    p.add_argument("--title", help="report title")
    p.set_defaults(func=cmd_report)

    p = sub.add_parser("demo", parents=[supervised], help="crane example end to end",
                       description="Build the crane FMU (double pendulum on a trolley), "
                                   "simulate 10 s of measured s and phi under a force input "
                                   "and random disturbances, run EKF and UKF (Q and R the "
                                   "variances of the simulated noise) from a wrong initial "
                                   "guess, write reports and print a summary.")
    p.add_argument("-o", "--output", default="fmukf-demo", metavar="DIR",
                   help="folder for all files (default: fmukf-demo)")
    p.set_defaults(func=cmd_demo)

    p = sub.add_parser("export", parents=[common], help="write the filter as an FMU",
                       description="Write the filter of a spec as a Co-Simulation FMU that "
                                   "holds the plant FMU and runs the compiled filter with no "
                                   "Python (docs/export.md).")
    p.add_argument("spec", metavar="FILTER.toml", help="filter spec")
    p.add_argument("-o", "--output", required=True, metavar="ESTIMATOR.fmu",
                   help="FMU file to write")
    p.add_argument("--fmi-version", type=int, choices=(2, 3), default=2,
                   help="FMI version of the exported FMU (default 2)")
    p.set_defaults(func=cmd_export)
    return parser


def _version() -> str:
    from fmukf import __version__

    return f"fmukf {__version__}"


def _inputs_of(args) -> str:
    """The files a command was given, for messages about failures fmukf did not foresee."""
    files = [" ".join(map(str, v)) if isinstance(v, list) else str(v)
             for v in (getattr(args, k, None) for k in ("spec", "data", "fmu", "estimates",
                                                         "measurements")) if v is not None]
    return f" (inputs: {', '.join(files)})" if files else ""


#: commands that run FMU code, and so run in a worker process unless told otherwise
ISOLATED_COMMANDS = ("init", "simulate", "run", "tune", "demo")


def _operands(argv: Sequence[str]) -> list[str]:
    """The words of ``argv`` that are not options (the command first)."""
    return [a for a in argv if not a.startswith("-")]


def _isolation_wanted(argv: Sequence[str], isolate: bool | None) -> bool:
    """Whether to hand ``argv`` to a worker without parsing it here (the worker parses it,
    so the parent does not pay for the imports the parser needs)."""
    words = _operands(argv)
    if not words or words[0] not in ISOLATED_COMMANDS:
        return False
    if {"-h", "--help", "--version"} & set(argv):
        return False
    if isolate is not None:
        return isolate
    return "--no-isolate" not in argv and os.environ.get("FMUKF_ISOLATE", "1") != "0"


def _in_process(argv: list[str]) -> int:
    """The worker's body: the whole command, in the worker's process."""
    return main(argv, isolate=False)


def main(argv: Sequence[str] | None = None, *, isolate: bool | None = None) -> int:
    """Run the command line; return the exit status.

    ``isolate``: run an FMU command in a supervised worker process (default: yes,
    unless ``--no-isolate`` is given or ``FMUKF_ISOLATE=0`` is set).
    """
    argv = list(sys.argv[1:] if argv is None else argv)
    if _isolation_wanted(argv, isolate):
        from fmukf.isolation.command import run_command

        words = _operands(argv)
        fmu = "the FMU" if len(words) < 2 else \
            f"the FMU of {words[1]}" if words[0] == "run" else words[1]
        return run_command(_in_process, argv, prog=f"fmukf {words[0]}", fmu=fmu)
    parser = build_parser()
    args = parser.parse_args(argv)
    if getattr(args, "call_timeout", None) is not None:  # read by the supervisor's watchdog
        from fmukf.isolation import breadcrumb
        breadcrumb.current().set_limit(args.call_timeout, fixed=True)
    verbose = getattr(args, "verbose", False)
    if verbose:  # list every validation problem of a modelDescription, not the first few
        from fmukf.fmu import description
        description.MAX_LISTED_PROBLEMS = None
    prog = f"fmukf {args.command}"
    try:
        with warnings.catch_warnings():
            if not verbose:
                warnings.showwarning = _warning_line
            return args.func(args)
    except KeyboardInterrupt:
        print(f"{prog}: interrupted; nothing was written", file=sys.stderr)
        return 130
    except CommandLineError as exc:
        if verbose:
            traceback.print_exc()
        print(f"{prog}: error: {one_line(exc)}", file=sys.stderr)
        return 2
    except (FmukfError, OSError) as exc:
        if verbose:
            traceback.print_exc()
        print(f"{prog}: error: {one_line(exc)}", file=sys.stderr)
        return 1
    except Exception as exc:  # a failure fmukf did not anticipate: say so, briefly
        if verbose:
            traceback.print_exc()
        print(f"{prog}: error: {failure_line(exc)}{_inputs_of(args)}; run with --verbose "
              f"for the traceback", file=sys.stderr)
        return 1


def _warning_line(message, category, filename, lineno, file=None, line=None) -> None:
    print(f"fmukf: warning: {' '.join(str(message).split())}", file=sys.stderr)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
