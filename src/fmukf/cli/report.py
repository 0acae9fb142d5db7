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
                   help="the filter spec of the run: its FMU's units label the axes and tables")
    p.add_argument("--title", help="report title")
    p.set_defaults(func=command)


def command(args: argparse.Namespace) -> int:
    """Write the report; print its page and the consistency figures."""
    if Path(args.estimates).is_dir():
        from fmukf.fleet.report import write_fleet_report

        out = write_fleet_report(args.estimates, args.output, settle_time=args.settle_time)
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
    print_metrics(metrics)
    return 0


def print_metrics(metrics) -> None:
    """RMSE, mean sd and share inside ±3 sd per variable; mean NEES / NIS and verdicts."""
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
