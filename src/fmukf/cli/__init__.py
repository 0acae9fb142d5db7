"""The ``fmukf`` command line: init, simulate, run, tune, report, demo, export.

Every command has ``--help``. Mistakes in the command line exit with status 2,
failures of the work (bad files, names, data, numerical trouble) with status 1;
both print one line on stderr and no traceback unless ``--verbose`` is given.
Every file is written atomically, so a failed command leaves no partial output.

The commands that run FMU code (init, simulate, run, tune, demo, export) run in a supervised
worker process (:mod:`fmukf.isolation.command`): a crash of the FMU's native code
becomes one line naming the FMU, the FMI function, the signal and the simulation
time, with exit status 1; so does an FMI call that has not returned within
``--call-timeout`` seconds. ``--no-isolate`` or ``FMUKF_ISOLATE=0`` run them in this
process instead (``main(argv, isolate=False)`` from Python). ``report`` runs no FMU code
and has neither option.

Each command is a module here (its parser and its body: :mod:`fmukf.cli.run`, ...);
:mod:`fmukf.cli.options` holds what they share, :mod:`fmukf.cli.parser` assembles
them, :mod:`fmukf.cli.entry` is :func:`main`.
"""

from __future__ import annotations

from fmukf.cli.entry import main

__all__ = ["main", "build_parser"]


def __getattr__(name: str):
    if name == "build_parser":  # imports every command's module: only when asked for
        from fmukf.cli.parser import build_parser

        return build_parser
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
