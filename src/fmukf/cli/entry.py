"""``fmukf``'s entry point: hand an FMU command to a supervised worker process, or parse
the command line, run the command and turn its failure into one line and an exit status."""

from __future__ import annotations

import os
import sys
import traceback
import warnings
from collections.abc import Sequence

from fmukf.errors import FmukfError
from fmukf.messages import failure_line, one_line

ISOLATED_COMMANDS = ("init", "simulate", "run", "tune", "demo", "export")
"""The commands that run FMU code, and so run in a worker process unless told otherwise."""
HELP = {"-h", "--help", "--version"}
"""The options that print help (or the version) rather than run a command."""


def main(argv: Sequence[str] | None = None, *, isolate: bool | None = None) -> int:
    """Run the command line; return the exit status.

    ``isolate``: run an FMU command in a supervised worker process (default: yes,
    unless ``--no-isolate`` is given or ``FMUKF_ISOLATE=0`` is set).
    """
    program = argv is None   # this process is the command (no FMU loaded): the worker forks
    argv = list(sys.argv[1:] if argv is None else argv)
    if _isolation_wanted(argv, isolate):
        from fmukf.isolation.command import run_command

        words = _operands(argv)
        fmu = "the FMU" if len(words) < 2 else \
            f"the FMU of {words[1]}" if words[0] in ("run", "tune", "export") else words[1]
        return run_command(_in_process, argv, prog=f"fmukf {words[0]}", fmu=fmu, fork=program)
    from fmukf.cli.options import CommandLineError
    from fmukf.cli.parser import NAMES, build_parser

    words = _operands(argv)
    only = words[0] if words and words[0] in NAMES and not HELP & set(argv) else None
    args = build_parser(complete=False, only=only).parse_args(argv)
    if getattr(args, "call_timeout", None) is not None:  # read by the supervisor's watchdog
        from fmukf.isolation import breadcrumb
        breadcrumb.current().set_limit(args.call_timeout, fixed=True)
    verbose = getattr(args, "verbose", False)
    if verbose:  # list every validation problem of a modelDescription, not the first few
        from fmukf.fmu import description
        description.MAX_LISTED_PROBLEMS = None
    prog = f"fmukf {args.command}"
    out = sys.stdout
    try:
        sys.stdout = _ReaderMayLeave(out)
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
    finally:
        sys.stdout = out


class _ReaderMayLeave:
    """Standard output whose reader may stop reading (``fmukf run ... | head -1``): from
    the first write that finds the pipe closed on, what the command prints goes to the null
    device and the command goes on to its end, its files and exit status as without the
    pipe (rather than failing on that line with a broken pipe and removing what it wrote)."""

    def __init__(self, stream) -> None:
        self._stream = stream

    def write(self, text: str) -> int:
        try:
            return self._stream.write(text)
        except BrokenPipeError:
            self._reader_left()
            return len(text)

    def flush(self) -> None:
        try:
            self._stream.flush()
        except BrokenPipeError:
            self._reader_left()

    def _reader_left(self) -> None:
        null = open(os.devnull, "w")
        try:   # the descriptor too, so that the interpreter's last flush finds no pipe
            os.dup2(null.fileno(), self._stream.fileno())
        except (AttributeError, OSError, ValueError):
            pass
        self._stream = null

    def __getattr__(self, name: str):
        return getattr(self._stream, name)


def _operands(argv: Sequence[str]) -> list[str]:
    """The words of ``argv`` that are not options (the command first)."""
    return [a for a in argv if not a.startswith("-")]


def _isolation_wanted(argv: Sequence[str], isolate: bool | None) -> bool:
    """Whether to hand ``argv`` to a worker without parsing it here (the worker parses it,
    so the parent does not pay for the imports the parser needs)."""
    words = _operands(argv)
    if not words or words[0] not in ISOLATED_COMMANDS:
        return False
    if HELP & set(argv):
        return False
    if isolate is not None:
        return isolate
    return "--no-isolate" not in argv and os.environ.get("FMUKF_ISOLATE", "1") != "0"


def _in_process(argv: list[str]) -> int:
    """The worker's body: the whole command, in the worker's process."""
    return main(argv, isolate=False)


def _inputs_of(args) -> str:
    """The files a command was given, for messages about failures fmukf did not foresee."""
    files = [" ".join(map(str, v)) if isinstance(v, list) else str(v)
             for v in (getattr(args, k, None) for k in ("spec", "data", "fmu", "estimates",
                                                         "measurements")) if v is not None]
    return f" (inputs: {', '.join(files)})" if files else ""


def _warning_line(message, category, filename, lineno, file=None, line=None) -> None:
    print(f"fmukf: warning: {' '.join(str(message).split())}", file=sys.stderr)
