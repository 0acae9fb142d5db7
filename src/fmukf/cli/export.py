"""``fmukf export FILTER.toml -o ESTIMATOR.fmu``: the filter as a Co-Simulation FMU
(:mod:`fmukf.export`)."""

from __future__ import annotations

import argparse

from fmukf.cli.options import ParentParsers, output_file, spec_files


def add_parser(sub: argparse._SubParsersAction, parents: ParentParsers) -> None:
    """The ``export`` sub-command's parser."""
    p = sub.add_parser("export", parents=[parents.supervised], help="write the filter as an FMU",
                       description="Write the filter of a spec as a Co-Simulation FMU that "
                                   "holds the plant FMU and runs the compiled filter with no "
                                   "Python (the documentation's page \"The filter as an "
                                   "FMU\": its inputs, outputs, parameters and limits).")
    p.add_argument("spec", metavar="FILTER.toml", help="filter spec")
    p.add_argument("-o", "--output", required=True, metavar="ESTIMATOR.fmu",
                   help="FMU file to write")
    p.add_argument("--fmi-version", type=int, choices=(2, 3), default=2,
                   help="FMI version of the exported FMU (default 2)")
    p.set_defaults(func=command)


def command(args: argparse.Namespace) -> int:
    """Write the FMU; print what it is."""
    from fmukf.export import export_fmu

    out = output_file(args.output, spec_files(args.spec))
    path = export_fmu(args.spec, out, fmi_version=args.fmi_version)
    print(f"wrote {path}: FMI {args.fmi_version}.0 Co-Simulation estimator of {args.spec}")
    return 0
