"""``fmukf demo``: the crane example end to end (:mod:`fmukf.demo`)."""

from __future__ import annotations

import argparse
from pathlib import Path

from fmukf.cli.options import ParentParsers, progress_wanted


def add_parser(sub: argparse._SubParsersAction, parents: ParentParsers) -> None:
    """The ``demo`` sub-command's parser."""
    p = sub.add_parser("demo", parents=[parents.supervised], help="crane example end to end",
                       description="Build the crane FMU (double pendulum on a trolley), "
                                   "simulate 10 s of measured s and phi under a force input "
                                   "and random disturbances, run EKF and UKF (Q and R the "
                                   "variances of the simulated noise) from a wrong initial "
                                   "guess, write reports and print a summary.")
    p.add_argument("-o", "--output", default="fmukf-demo", metavar="DIR",
                   help="folder for all files (default: fmukf-demo)")
    p.set_defaults(func=command)


def command(args: argparse.Namespace) -> int:
    """Run the demo into the output folder, printing as it goes."""
    from fmukf.demo import run_demo

    run_demo(Path(args.output), echo=print, progress=progress_wanted())
    return 0
