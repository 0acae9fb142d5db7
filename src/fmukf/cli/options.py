"""What the commands share: the parser class, the options every command has, argument
types, help texts, and the checks of input and output files."""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import NamedTuple

from fmukf.errors import DataError, FmukfError

FMU_HELP = ("the plant FMU (a .fmu file or an extracted FMU folder), or "
            "fmukf:examples/double_pendulum for the example crane")
SETTLE_HELP = ("seconds skipped at the start for the mean NIS / NEES and RMSE (default: the "
               "first 20 %% of the run; the same rule in run, report, tune, demo and a "
               "fleet's summary, printed with each figure)")
FLEET_GROUP = "fleet (several datasets on a Dask cluster)"


class CommandLineError(FmukfError):
    """A command-line argument is malformed (exit status 2)."""


class Parser(argparse.ArgumentParser):
    """An ArgumentParser whose mistakes are one line on stderr and exit status 2."""

    def error(self, message: str):  # noqa: D401 - argparse hook
        self.exit(2, f"{self.prog}: error: {message} (see --help)\n")

    _pending = None

    def later(self, fill) -> None:
        """Let ``fill(self)`` add what needs heavier imports (options naming the algorithms,
        an epilog listing the signals) when this parser is first used: parsed, or its help
        or usage formatted. ``fmukf --help`` and the other commands then do not pay for it."""
        self._pending = fill

    def complete(self) -> Parser:
        """This parser with what :meth:`later` deferred added."""
        fill, self._pending = self._pending, None
        if fill is not None:
            fill(self)
        return self

    def parse_known_args(self, args=None, namespace=None):
        return super(Parser, self.complete()).parse_known_args(args, namespace)

    def format_help(self) -> str:
        return super(Parser, self.complete()).format_help()

    def format_usage(self) -> str:
        return super(Parser, self.complete()).format_usage()


class ParentParsers(NamedTuple):
    """The options a command inherits: ``common`` (every command: ``--verbose``),
    ``supervised`` (the commands that run FMU code in a worker process: ``common``,
    ``--no-isolate`` and ``--call-timeout``) and ``top`` (``fmukf`` itself: ``--verbose``
    and ``--no-isolate``, which may come before the command)."""

    common: argparse.ArgumentParser
    supervised: argparse.ArgumentParser
    top: argparse.ArgumentParser


def parent_parsers() -> ParentParsers:
    """``--verbose`` for every command; ``--no-isolate`` and ``--call-timeout`` for those
    that run FMU code (report runs none: it reads the FMU's modelDescription only)."""
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("-v", "--verbose", action="store_true", default=argparse.SUPPRESS,
                        help="show the full traceback on errors")
    top = argparse.ArgumentParser(add_help=False, parents=[common])
    supervised = argparse.ArgumentParser(add_help=False, parents=[common])
    for parser in (top, supervised):
        parser.add_argument("--no-isolate", action="store_true", default=argparse.SUPPRESS,
                            help="run the FMU in this process, not in a supervised worker "
                                 "process (also: environment FMUKF_ISOLATE=0); a crash of the "
                                 "FMU's code then ends fmukf without a message")
    supervised.add_argument("--call-timeout", type=seconds_or_zero, metavar="S",
                            default=argparse.SUPPRESS,
                            help="stop the worker process when one FMI call has not "
                                 "returned within S seconds (an FMU stuck in an endless "
                                 "loop), with a message naming the call; 0: no limit "
                                 "(default 60, or the spec's [fmu] call_timeout; it holds "
                                 "in a fleet's Dask workers too)")
    return ParentParsers(common, supervised, top)


def add_settle_time(parser: argparse.ArgumentParser) -> None:
    """``--settle-time S`` (run, report, tune)."""
    parser.add_argument("--settle-time", type=finite, metavar="S", help=SETTLE_HELP)


def add_cluster_options(group, scheduler_example: str = "tcp://host:8786") -> None:
    """``--workers N`` and ``--scheduler ADDRESS`` of a fleet command's option group."""
    group.add_argument("--workers", type=count, metavar="N",
                       help="worker processes of the local Dask cluster (default: the "
                            "machine's cores)")
    group.add_argument("--scheduler", metavar="ADDRESS",
                       help=f"use a running Dask scheduler (e.g. {scheduler_example}) instead "
                            f"of a local cluster")


def names_a_fleet(data: Sequence[str]) -> bool:
    """Whether the DATA operands are several datasets: more than one, a folder or a glob."""
    if len(data) > 1:
        return True
    first = Path(data[0])
    return first.is_dir() or (not first.exists() and any(c in data[0] for c in "*?["))


# ---- argument types ------------------------------------------------------------------


def finite(text: str) -> float:
    """A finite number."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"{text!r} is not a finite number")
    return value


def positive(text: str) -> float:
    """A finite number > 0."""
    value = finite(text)
    if value <= 0:
        raise argparse.ArgumentTypeError(f"{text!r} must be > 0")
    return value


def seconds_or_zero(text: str) -> float:
    """A finite number >= 0."""
    value = finite(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"{text!r} must be >= 0")
    return value


def count(text: str) -> int:
    """A whole number >= 1."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"{text!r} must be >= 1")
    return value


def count_or_zero(text: str) -> int:
    """A whole number >= 0."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"{text!r} must be >= 0")
    return value


def assignment(text: str) -> tuple[str, str]:
    """``NAME=VALUE``, both stripped and not empty."""
    name, sep, value = text.partition("=")
    if not sep or not name.strip() or not value.strip():
        raise argparse.ArgumentTypeError(f"{text!r} must have the form NAME=VALUE")
    return name.strip(), value.strip()


def pairs(items: Iterable[tuple[str, str]] | None, option: str, numeric: bool) -> dict:
    """The ``NAME=VALUE`` assignments of a repeatable ``option`` as a dict (values as
    numbers when ``numeric``); a name given twice is an error."""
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


# ---- files and the terminal ----------------------------------------------------------


def output_file(path: str, inputs: Sequence = ()) -> Path:
    """The ``-o`` file: its folder must exist, it must not be a folder, a link or a device
    (only a new or a regular file is written), nor one of ``inputs``."""
    from fmukf.io import check_output_not_input, check_replaceable, output_folder

    p = Path(path)
    if p.is_dir() and not p.is_symlink():
        raise DataError(f"output {p} is a folder; give a file name")
    output_folder(p)
    check_output_not_input(p, inputs)
    check_replaceable(p)
    return p


def spec_files(spec: str | Path) -> list[Path]:
    """The spec file and the files it names (its FMU), none of which an output may replace;
    a spec that cannot be read names only itself (its own error comes later, in context)."""
    from fmukf.errors import FmukfError
    from fmukf.spec import FilterSpec

    files = [Path(spec)]
    try:
        loaded = FilterSpec.load(spec)
    except (FmukfError, OSError):
        return files
    if not loaded.fmu.startswith("fmukf:"):
        files.append(loaded.fmu_path)
    return files


def data_file(path: str, what: str = "data file") -> Path:
    """An input table: a regular file (never a device or FIFO, which would block)."""
    from fmukf.io import check_input_file

    return check_input_file(path, what)


def progress_wanted() -> bool:
    """Whether to draw progress bars: stderr is a terminal."""
    return sys.stderr.isatty()
