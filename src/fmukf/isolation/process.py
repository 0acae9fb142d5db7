"""A worker process for FMU code, and what its death by a signal means.

Workers are started with :mod:`multiprocessing`'s ``spawn`` method (a fresh
interpreter: nothing of the parent's FMU libraries or threads is inherited) and
get a breadcrumb buffer (:mod:`fmukf.isolation.breadcrumb`) shared with the
parent, and end with the parent (:mod:`fmukf.isolation.lifeline`). When a worker
dies by a signal, :func:`crash_error` turns the signal and the breadcrumb into an
:class:`~fmukf.errors.FMUCrashError` (a :class:`~fmukf.errors.WriteCrashError` where
it was writing an output); when the watchdog (:mod:`fmukf.isolation.watchdog`)
stops a worker whose FMI call hangs, :func:`timeout_error` names the call;
:func:`reap` removes the worker's extraction folder and the partial file of a write
it did not finish.
"""

from __future__ import annotations

import math
import multiprocessing
import os
import signal
import sys
import tempfile

from fmukf import tempfiles
from fmukf.errors import FMUCrashError, FmukfError, FMUTimeoutError, WriteCrashError
from fmukf.isolation import breadcrumb, lifeline, tempdirs


def context():
    """The ``spawn`` multiprocessing context."""
    return multiprocessing.get_context("spawn")


def new_breadcrumb(call_timeout: float = breadcrumb.DEFAULT_CALL_TIMEOUT):
    """``(shared buffer for the worker, Breadcrumb reading it here)``, with the call limit
    ``call_timeout`` seconds (0: none) for the supervisor's watchdog."""
    buffer = context().RawArray("b", breadcrumb.SIZE)
    crumb = breadcrumb.Breadcrumb(buffer)
    crumb.set_limit(call_timeout)
    return buffer, crumb


def check_call_timeout(value, what: str = "call_timeout") -> float:
    """``value`` as a call limit in seconds (a finite number >= 0; 0: no limit), or a
    ``ValueError`` naming ``what``."""
    if isinstance(value, bool) or not isinstance(value, (int, float)) \
            or not math.isfinite(value) or value < 0:
        raise ValueError(f"{what} must be a number of seconds >= 0 (0: no limit), "
                         f"got {value!r}")
    return float(value)


def timeout_error(last: breadcrumb.LastCall, limit: float, hint: str) -> FMUTimeoutError:
    """The error for a worker stopped because the FMI call ``last`` ran over ``limit``."""
    return FMUTimeoutError(last.fmu, last.function, last.time, limit, hint)


def signal_name(signum: int) -> str:
    """``"SIGSEGV"`` for 11, ...; ``"signal N"`` for one without a name."""
    try:
        return signal.Signals(signum).name
    except ValueError:
        return f"signal {signum}"


def crash_error(exitcode: int, crumb: breadcrumb.Breadcrumb, fmu: str) -> FmukfError:
    """The error for a worker that ended by signal ``-exitcode``: a
    :class:`~fmukf.errors.WriteCrashError` naming the output it was writing, else an
    :class:`~fmukf.errors.FMUCrashError` naming its last FMI call (``fmu`` names the
    FMU when the breadcrumb holds no call yet)."""
    output = crumb.output()
    if output is not None:
        return WriteCrashError(output.path, signal_name(-exitcode), output.in_place)
    last = crumb.read()
    if last is None:
        return FMUCrashError(fmu, None, signal_name(-exitcode), float("nan"))
    return FMUCrashError(last.fmu, last.function, signal_name(-exitcode), last.time)


def reap(process, crumb: breadcrumb.Breadcrumb | None = None) -> None:
    """Remove the extraction folder of an ended worker ``process`` and, where its breadcrumb
    ``crumb`` names an output it was writing, the partial temporary file of that write."""
    if process.pid is None:
        return
    tempdirs.remove_process_folder(process.pid)
    output = crumb.output() if crumb is not None else None
    if output is not None and output.absolute:
        tempfiles.remove_stale(os.path.dirname(output.absolute), pid=process.pid)


_in_worker = False


def in_worker() -> bool:
    """Whether this process is an fmukf worker (FMU code here is already supervised)."""
    return _in_worker


def mark_supervised() -> None:
    """Declare this process supervised from outside (a Dask worker of a fleet, whose nanny
    restarts it when FMU code crashes it): FMU code then runs here, in-process."""
    global _in_worker
    _in_worker = True


def start_worker(crumb_buffer, temp_root: str, *, pdeathsig: bool = True) -> None:
    """First thing a worker does: end with its parent
    (:func:`~fmukf.isolation.lifeline.die_with_parent`: a worker whose supervisor was
    killed does no more work and writes nothing; ``pdeathsig``: the parent's thread
    that started it outlives it), write its breadcrumb into the shared
    ``crumb_buffer`` (which also names the output being written), extract under the
    parent's temp directory ``temp_root`` (where the parent will look for its folder),
    and let only the first SIGINT interrupt it (a terminal's Ctrl-C reaches it both
    directly and forwarded by the parent)."""
    global _in_worker
    lifeline.die_with_parent(pdeathsig=pdeathsig)
    _in_worker = True
    tempfile.tempdir = temp_root
    breadcrumb.install(crumb_buffer)
    if sys.platform != "win32":
        signal.signal(signal.SIGINT, _interrupt_once)


def _interrupt_once(signum, frame):
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    raise KeyboardInterrupt
