"""``fmukf report ESTIMATES.csv|OUT_DIR``: figures and an HTML page of a run, or of a
fleet run (:mod:`fmukf.fleet.report`)."""

from __future__ import annotations

import argparse
from pathlib import Path

from fmukf.cli.options import CommandLineError, ParentParsers, add_settle_time, data_file, \
    spec_files


def add_parser(sub: argparse._SubParsersAction, parents: ParentParsers) -> None:
    """The ``report`` sub-command's parser."""
    p = sub.add_parser("report", parents=[parents.common],
                       help="plot estimates into an HTML report",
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
    add_settle_time(p)
    p.add_argument("--spec", metavar="FILTER.toml",
                   help="the filter spec of the run: its FMU's units label the axes and "
                        "tables, its estimated parameters get their own figure and table, "
                        "its output columns find the measurements")
    p.add_argument("--title", help="report title")
    p.set_defaults(func=command)


def command(args: argparse.Namespace) -> int:
    """Write the report; print its page and the consistency figures."""
    if Path(args.estimates).is_dir():
        from fmukf.fleet.report import write_fleet_report

        spec = None
        if args.spec is not None:
            from fmukf.spec import FilterSpec

            spec = FilterSpec.load(args.spec)
        out = write_fleet_report(args.estimates, args.output, settle_time=args.settle_time,
                                 spec=spec)
        print(f"wrote {out / 'index.html'}")
        return 0
    if args.output is None:
        raise CommandLineError("-o/--output is required for an estimates file (the report "
                               "folder to write)")
    from fmukf.io import check_output_not_input, read_csv
    from fmukf.report import report_metrics, units_of, write_report

    check_output_not_input(args.output, [args.estimates, args.measurements,
                                         *([] if args.spec is None else spec_files(args.spec))])
    estimates = read_csv(data_file(args.estimates, "estimates file"))
    measurements = (None if args.measurements is None
                    else read_csv(data_file(args.measurements, "measurements file")))
    sources = (str(args.estimates), str(args.measurements))
    units, parameters, columns = {}, (), None
    if args.spec is not None:
        from fmukf.spec import FilterSpec

        spec = FilterSpec.load(args.spec)
        units = units_of(spec.fmu_path)
        parameters = tuple(p.name for p in spec.estimated)
        columns = {o.name: o.column for o in spec.outputs}
    metrics = report_metrics(estimates, measurements, settle_time=args.settle_time,
                             sources=sources, parameters=parameters)
    out = write_report(estimates, measurements, args.output, settle_time=args.settle_time,
                       title=args.title or f"fmukf report: {Path(args.estimates).name}",
                       sources=sources, units=units, parameters=parameters,
                       measured_columns=columns)
    print(f"wrote {out / 'index.html'}")
    print_metrics(metrics, units)
    return 0


def print_metrics(metrics, units=None) -> None:
    """Estimated parameters; RMSE, mean sd and share inside ±3 sd per variable; mean NEES /
    NIS and verdicts, all after settling (:mod:`fmukf.settling`)."""
    from fmukf.settling import describe, number, stat_line

    units = units or {}
    if metrics.parameters:
        print("estimated parameters (at the last sample):")
        width = max(len(p.name) for p in metrics.parameters)
        for p in metrics.parameters:
            unit = f" {units[p.name]}" if p.name in units else ""
            true = f"  (true {number(p.true)})" if p.true == p.true else ""
            print(f"  {p.name:<{width}}  {number(p.value)} (sd {number(p.sd)}){unit}{true}")
    print(f"{describe(metrics.settle_time)}:")
    if metrics.variables:
        smoothed = any(v.rmse_smoothed == v.rmse_smoothed for v in metrics.variables)
        width = max(len("variable"), *(len(v.name) for v in metrics.variables))
        head = f"  {'RMSE smoothed':>13}" if smoothed else ""
        print(f"  {'variable':<{width}}  {'kind':<9}  {'RMSE':>10}  {'mean sd':>10}  "
              f"{'in ±3 sd':>8}{head}")
        for v in metrics.variables:
            cell = number(v.rmse_smoothed) if v.rmse_smoothed == v.rmse_smoothed else "-"
            tail = f"  {cell:>13}" if smoothed else ""
            print(f"  {v.name:<{width}}  {v.kind:<9}  {number(v.rmse):>10}  "
                  f"{number(v.mean_sd):>10}  {100 * v.inside_3sd:>7.1f}%{tail}")
    for s in (metrics.nees, metrics.nis):
        if s is not None:
            print(f"  {stat_line(s)}")
