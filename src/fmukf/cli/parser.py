"""The ``fmukf`` argument parser: the top-level options and one sub-command per module."""

from __future__ import annotations

import argparse
import importlib

from fmukf.cli.options import Parser, parent_parsers

NAMES = ("init", "simulate", "run", "tune", "report", "demo", "export")
"""The commands, in the order ``fmukf --help`` lists them; each is the module
``fmukf.cli.<name>`` with ``add_parser(sub, parents)`` and ``command(args) -> int``."""


def __getattr__(name: str):
    if name == "COMMANDS":  # the command modules, in that order
        return tuple(_module(n) for n in NAMES)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def _module(name: str):
    return importlib.import_module(f"fmukf.cli.{name}")


def version() -> str:
    """``fmukf <version>``."""
    from fmukf import __version__

    return f"fmukf {__version__}"


def build_parser(complete: bool = True, only: str | None = None) -> argparse.ArgumentParser:
    """The ``fmukf`` argument parser with its sub-commands; ``complete=False`` leaves what a
    sub-command defers (:meth:`~fmukf.cli.options.Parser.later`) until it is used (what
    :func:`fmukf.cli.main` does, so that ``fmukf --help`` stays light). ``only``: the
    command line names this command and asks for no help: only its sub-command is
    added (the others' modules are not imported)."""
    parents = parent_parsers()
    parser = Parser(prog="fmukf", parents=[parents.top],
                    description="Kalman-type state estimation (EKF, SR-EKF, UKF, SR-UKF) "
                                "for plant models packaged as FMUs.",
                    epilog="Typical use: fmukf init plant.fmu -o filter.toml; edit it; "
                           "fmukf run filter.toml data.csv -o estimates.csv; "
                           "fmukf report estimates.csv -o report/. Try: fmukf demo")
    parser.add_argument("--version", action="version", version=version())
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=Parser)
    sub.required = True
    for name in NAMES if only is None else (only,):
        _module(name).add_parser(sub, parents)
    if complete:
        for command in sub.choices.values():
            command.complete()
    return parser
