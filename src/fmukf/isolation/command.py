"""Run a whole command-line command in a supervised worker process.

The worker runs the command body exactly as in-process (its own one-line errors,
``--verbose`` tracebacks, warnings, progress bar; stdout and stderr are the
parent's), so isolation costs one process start per command (a fork of the command
line's own process, which has imported no FMU library: ``run_command(..., fork=True)``)
and nothing per FMI call beyond the breadcrumb. The parent only waits: it forwards SIGINT / SIGTERM,
removes the worker's extraction folder (and the partial file of a write the worker
did not finish) when it ends, turns a death by a signal into one line on stderr
(naming the output where the worker was writing one), and stops a worker whose FMI
call has not returned within the call limit (:mod:`fmukf.isolation.watchdog`;
``--call-timeout S``, a spec's ``[fmu] call_timeout``, default
:data:`~fmukf.isolation.breadcrumb.DEFAULT_CALL_TIMEOUT`).
The worker ends with the parent (:mod:`fmukf.isolation.lifeline`): a parent killed
with SIGKILL leaves no worker running on, unsupervised, to write its output.
"""

from __future__ import annotations

import os
import signal
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Sequence

from fmukf.isolation import process, tempdirs
from fmukf.isolation.watchdog import Watchdog

#: exit status of a command whose worker crashed
CRASH_STATUS = 1
#: seconds an interrupted worker gets to stop before it is killed
STOP_GRACE = 10.0
#: how a command's call limit is changed, for the message of a stopped worker
TIMEOUT_HINT = "allow longer calls with --call-timeout S or [fmu] call_timeout = S (0: no limit)"


def _worker(crumb_buffer, temp_root: str, function: Callable[[list[str]], int],
            argv: list[str]) -> None:
    process.start_worker(crumb_buffer, temp_root)
    sys.exit(function(argv))


def run_command(function: Callable[[list[str]], int], argv: Sequence[str], *, prog: str,
                fmu: str, fork: bool = False) -> int:
    """``function(argv)`` (an importable function returning an exit status) in a worker.

    Returns its exit status; if it dies by a signal, prints ``"{prog}: error: <FMU>
    crashed with <SIGNAL> in <FMI function> at t = <time>; ..."`` and returns
    :data:`CRASH_STATUS`; if one FMI call runs over the call limit, kills the worker,
    prints ``"{prog}: error: <FMU>: <FMI function> did not return within <limit> s
    (at t = <time>); ..."`` and returns :data:`CRASH_STATUS`. ``fmu`` names the FMU
    while no FMI call was made yet.

    ``fork``: this process is the command itself (the program's ``main``, no FMU loaded):
    where :func:`~fmukf.isolation.process.can_fork`, the worker is forked from it
    (:class:`~fmukf.isolation.process.ForkedWorker`) rather than spawned; in the worker
    this function then returns ``function(argv)``'s status, for the caller to exit with.
    """
    tempdirs.remove_stale_folders()
    if fork and process.can_fork():
        buffer, crumb = process.shared_breadcrumb()
        worker = process.ForkedWorker()
        if worker.fork():   # here: the worker
            tempdirs.swept_before_fork()
            process.start_worker(buffer, tempfile.gettempdir(), parent=worker.parent)
            return function(list(argv))
    else:
        buffer, crumb = process.new_breadcrumb()
        worker = process.context().Process(
            target=_worker, args=(buffer, tempfile.gettempdir(), function, list(argv)),
            name="fmukf-worker")
    interrupted, interrupted_at = [], []

    def forward(signum, frame):
        if not interrupted:
            interrupted_at.append(time.monotonic())
        interrupted.append(signum)
        if worker.pid is not None and worker.exitcode is None:
            try:
                os.kill(worker.pid, signum)
            except OSError:  # it has just ended
                pass

    watched = [signal.SIGINT] + ([signal.SIGTERM] if hasattr(signal, "SIGTERM") else [])
    if threading.current_thread() is not threading.main_thread():
        watched = []  # only the main thread may set handlers; signals then stay as they are
    previous = {s: signal.signal(s, forward) for s in watched}
    watchdog = Watchdog(crumb)
    hung = None
    try:
        worker.start()
        while worker.exitcode is None:
            worker.join(watchdog.interval() or 1.0)  # no limit now: the worker may set one
            if worker.exitcode is None and (hung := watchdog.check()) is not None:
                limit = watchdog.limit
                worker.kill()
                worker.join()
            elif interrupted and time.monotonic() - interrupted_at[0] > STOP_GRACE:
                worker.kill()  # it does not react (stuck in the FMU's code)
                worker.join()
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)
        if worker.exitcode is None and worker.pid is not None:
            worker.kill()
            worker.join()
        process.reap(worker, crumb)
    code = worker.exitcode
    if hung is not None and not interrupted:  # after a Ctrl-C the stop is the user's
        print(f"{prog}: error: {process.timeout_error(hung, limit, TIMEOUT_HINT)}",
              file=sys.stderr)
        return CRASH_STATUS
    if interrupted and (code is None or code < 0 or code == 128 + interrupted[0]):
        # stopped by the user: no crash message; the worker printed "interrupted" unless
        # the signal ended it before it could
        if code != 128 + interrupted[0]:
            print(f"{prog}: interrupted", file=sys.stderr)
        return 128 + interrupted[0]
    if code is not None and code < 0:
        error = process.crash_error(code, crumb, fmu)
        print(f"{prog}: error: {error}", file=sys.stderr)
        return CRASH_STATUS
    return code
