"""``fmukf run FILTER.toml DATA... -o ESTIMATES.csv|OUT_DIR``: a filter over logged data,
one dataset here or a fleet of them on Dask (:mod:`fmukf.fleet.command`)."""

from __future__ import annotations

import argparse
import math
import sys

from fmukf.cli.options import FLEET_GROUP, ParentParsers, add_cluster_options, \
    add_settle_time, add_threads, count_or_zero, data_file, names_a_fleet, output_file, \
    progress_wanted, use_threads
from fmukf.messages import gated_warning


def add_parser(sub: argparse._SubParsersAction, parents: ParentParsers) -> None:
    """The ``run`` sub-command's parser."""
    p = sub.add_parser("run", parents=[parents.supervised],
                       help="run a filter spec over a CSV file or a fleet of them",
                       description="Run the filter of a spec over logged data and write the "
                                   "estimates: time, every state and output, '<name>:sd', "
                                   "'<output>:innovation', nis (and nees, nees_dof when the "
                                   "data hold '<state>:true' columns); an output named like "
                                   "a state has '<output>:output' columns. It prints mean "
                                   "NIS / NEES and RMSE after settling.",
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
    add_settle_time(p)
    add_threads(p)
    p.add_argument("--allow-gaps", action="store_true",
                   help="restart the filter after each time gap of more than 100 filter "
                        "periods, the states from the spec's initial estimate, estimated "
                        "parameters from their estimate before the gap (default: such data "
                        "are refused before integration, naming the rows)")
    p.add_argument("--smooth", action="store_true",
                   help="add the fixed-interval smoothed estimates (RTS for ekf / ekf-sr, "
                        "unscented RTS for ukf / ukf-sr) as '<state>:smoothed' and "
                        "'<state>:smoothed_sd' columns")
    p.add_argument("--lag", type=count_or_zero, metavar="N",
                   help="fixed-lag smoothing (implies --smooth): each sample's smoothed "
                        "estimate given the data up to N filter samples later, as an "
                        "online smoother N samples behind would have it (default: fixed "
                        "interval, all the data; 0 gives the filter's own estimates)")
    p.add_argument("--first", choices=("update", "predict"), default="update",
                   help="the first sample: 'update' takes the spec's init / P0 as the prior "
                        "at the first row (default); 'predict' as the estimate one filter "
                        "period earlier, predicted to the first row and then updated, like "
                        "every later sample (filterpy's convention)")
    fleet = p.add_argument_group(FLEET_GROUP)
    add_cluster_options(fleet, scheduler_example="tcp://host:8786, from 'dask scheduler' with "
                                                 "'dask worker ADDRESS' on each machine")
    fleet.add_argument("--retries", type=count_or_zero, metavar="N",
                       help="deaths of a worker running a dataset before the dataset is "
                            "recorded as failed (local cluster; default 2)")
    fleet.add_argument("--resume", action="store_true",
                       help="skip datasets whose estimates are complete from an earlier run "
                            "of the same spec and options into OUT_DIR")
    p.set_defaults(func=command)


JACOBIAN_ROUTES = {"sensitivity": "directional-derivative sensitivities through the RK step",
                   "central": "central differences",
                   "forward": "forward differences of the whole step"}
"""How ``fmukf run`` names an FMU plant's EKF Jacobian route (``jacobian_method``)."""


def ekf_jacobians(estimator) -> str | None:
    """The line naming the route of an EKF's Jacobians (the cheaper for the plant, chosen
    when the FMU was loaded: docs/performance.md, "EKF Jacobian routes"), or None."""
    if not estimator.spec.algorithm.startswith("ekf"):
        return None
    model = getattr(estimator.model, "base", estimator.model)
    method = getattr(model, "jacobian_method", None)
    return None if method is None else f"EKF Jacobians: {JACOBIAN_ROUTES[method]}"


def fleet_wanted(args: argparse.Namespace) -> bool:
    """Whether ``run`` estimates a fleet: several DATA, a folder or glob, or a fleet option."""
    return bool(args.workers or args.scheduler or args.resume or args.retries is not None) \
        or names_a_fleet(args.data)


def command(args: argparse.Namespace) -> int:
    """Estimate, write the estimates; print the run's summary."""
    if fleet_wanted(args):
        from fmukf.fleet.command import run_fleet_command

        use_threads(None, args, fleet=True)
        return run_fleet_command(args, progress=progress_wanted())
    from fmukf.estimator import Estimator

    args.data = args.data[0]
    out = output_file(args.output, [args.spec, args.data])
    data_path = data_file(args.data)
    estimator = Estimator.from_spec(args.spec)
    use_threads(estimator, args)
    output_file(args.output, [estimator.spec.fmu_path])
    # a long log is read, filtered and written in chunks (fmukf.estimator_stream)
    result = estimator.run_file(data_path, out, progress=progress_wanted(),
                                source=str(args.data), allow_gaps=args.allow_gaps,
                                smooth=args.smooth, lag=args.lag, first=args.first,
                                settle_time=args.settle_time)
    print(f"wrote {out}")
    print(result.path_line() + (f" on {estimator.threads} threads"
                                if result.path == "compiled core" and estimator.threads > 1
                                else ""))
    jacobians = ekf_jacobians(estimator)
    if jacobians:
        print(jacobians)
    route = getattr(estimator.model, "route", None)   # estimated parameters: how they were set
    if route and not getattr(estimator.model, "route_warned", False):   # else said on stderr
        print(route)
    if args.lag is not None:
        period = estimator.spec.filter_period
        span = f" ({args.lag * period:g} s)" if period else ""
        print(f"smoothed columns: fixed lag of {args.lag} filter sample(s){span}, each sample "
              f"given the data up to that much later")
    units = {}
    if estimator.parameter_names:
        from fmukf.report import units_of

        units = units_of(estimator.spec.fmu_path)
    print_summary(result.summary(args.settle_time), units)
    return 0


def summary_stat(summary: dict, name: str):
    """The :class:`~fmukf.settling.ConsistencyStat` of ``name`` (``nis`` / ``nees``) that
    a run's summary holds, or None."""
    from fmukf.settling import ConsistencyStat

    mean = summary.get(f"mean_{name}")
    if mean is None or not math.isfinite(mean) or not summary.get(f"{name}_samples"):
        return None
    return ConsistencyStat(name.upper(), summary[f"{name}_dof"], summary[f"{name}_samples"],
                           mean, (summary[f"{name}_low"], summary[f"{name}_high"]),
                           summary.get(f"{name}_in_95", math.nan), summary["settle_time"])


def print_summary(summary: dict, units: dict | None = None) -> None:
    """The run's figures: mean NIS / NEES after settling, gated measurements, the
    estimated parameters, RMSE after settling."""
    from fmukf.settling import describe, number, stat_line

    units = units or {}
    print(f"{summary.get('algorithm', '?')}: {summary.get('samples', '?')} samples")
    for name in ("nis", "nees"):
        stat = summary_stat(summary, name)
        if stat is not None:
            print(stat_line(stat))
    if summary.get("gated"):
        print(f"innovation gate: skipped {summary['gated']} implausible measurement(s), data "
              f"rows {summary['gated_rows']} (marked in the '<output>:gated' columns)")
        warning = gated_warning(summary["gated"], summary["samples"])
        if warning is not None:
            print(f"fmukf: warning: {warning} (check init, P0, Q and R) rather than met "
                  f"outliers", file=sys.stderr)
    params = {k[len("parameter:"):]: v for k, v in summary.items()
              if k.startswith("parameter:")}
    if params:
        width = max(len(k) for k in params)
        print("estimated parameters (at the last sample):")
        for name, value in params.items():
            unit = f" {units[name]}" if name in units else ""
            print(f"  {name:<{width}}  {number(value)} "
                  f"(sd {number(summary[f'parameter_sd:{name}'])}){unit}")
    rmse = {k[len("rmse:"):]: v for k, v in summary.items() if k.startswith("rmse:")}
    if rmse:
        width = max(len(k) for k in rmse)
        print(f"RMSE {describe(summary['settle_time'])}:")
        for name, value in rmse.items():
            smoothed = summary.get(f"rmse_smoothed:{name}")
            tail = "" if smoothed is None else f"  (smoothed {number(smoothed)})"
            print(f"  {name:<{width}}  {number(value)}{tail}")
