"""A worker process for FMU code, and what its death by a signal means.

Workers are started with :mod:`multiprocessing`'s ``spawn`` method (a fresh
interpreter: nothing of the parent's FMU libraries or threads is inherited) and
get a breadcrumb buffer (:mod:`fmukf.isolation.breadcrumb`) shared with the
parent, and end with the parent (:mod:`fmukf.isolation.lifeline`). The command
line's own process, which has loaded no FMU and runs one thread when it starts
its worker, forks it instead (:class:`ForkedWorker`, on Linux): the worker then
starts without a second interpreter start and the imports that come with it. When a worker
dies by a signal, :func:`crash_error` turns the signal and the breadcrumb into an
:class:`~fmukf.errors.FMUCrashError` (a :class:`~fmukf.errors.WriteCrashError` where
it was writing an output); when the watchdog (:mod:`fmukf.isolation.watchdog`)
stops a worker whose FMI call hangs, :func:`timeout_error` names the call;
:func:`reap` removes the worker's extraction folder and the partial file of a write
it did not finish.
"""

from __future__ import annotations

import math
import os
import select
import signal
import sys
import tempfile
import threading
import time

from fmukf import tempfiles
from fmukf.errors import FMUCrashError, FmukfError, FMUTimeoutError, WriteCrashError
from fmukf.isolation import breadcrumb, lifeline, tempdirs


def context():
    """The ``spawn`` multiprocessing context."""
    import multiprocessing

    return multiprocessing.get_context("spawn")


def shared_breadcrumb(call_timeout: float = breadcrumb.DEFAULT_CALL_TIMEOUT):
    """Like :func:`new_breadcrumb`, for a worker forked from this process: the buffer is
    an anonymous shared mapping, which the forked worker shares."""
    import mmap

    buffer = mmap.mmap(-1, breadcrumb.SIZE)
    crumb = breadcrumb.Breadcrumb(buffer)
    crumb.set_limit(call_timeout)
    return buffer, crumb


def can_fork() -> bool:
    """Whether this process may fork its worker (:class:`ForkedWorker`): on Linux, while it
    runs one thread and has not imported FMPy (so has loaded no FMU)."""
    return sys.platform.startswith("linux") and hasattr(os, "fork") \
        and threading.active_count() == 1 and "fmpy" not in sys.modules


class ForkedWorker:
    """A worker forked from this process, with the part of :class:`multiprocessing.Process`'s
    interface a supervisor uses (``pid``, ``exitcode``, ``start``, ``join``, ``kill``).

    :meth:`fork` returns True in the worker, which then goes on with the caller's code
    (:func:`start_worker` with ``parent=`` :attr:`parent` first), and False here. The
    supervisor waits on a pidfd where the kernel has them (it wakes as the worker ends),
    else polls.
    """

    name = "fmukf-worker"

    def __init__(self):
        self.pid: int | None = None
        self.parent: tuple[int, int] | None = None
        self._status: int | None = None
        self._pidfd: int | None = None
        self._poll = None
        self._pipe: int | None = None

    def fork(self) -> bool:
        """Fork the worker; True in the worker, False in this process."""
        for stream in (sys.stdout, sys.stderr):   # nothing buffered is written twice
            if stream is not None:
                stream.flush()
        parent = os.getpid()
        read_end, write_end = os.pipe()   # its end of file: the parent's death (lifeline)
        try:
            pid = os.fork()
        except OSError:
            os.close(read_end)
            os.close(write_end)
            raise
        if pid == 0:
            os.close(write_end)
            self.parent = (parent, read_end)
            if sys.stdin is not None:   # as multiprocessing's children: stdin is os.devnull
                try:
                    sys.stdin.close()
                    sys.stdin = open(os.devnull)
                except (OSError, ValueError):
                    pass
            return True
        os.close(read_end)
        self._pipe, self.pid = write_end, pid
        try:
            self._pidfd = os.pidfd_open(pid)
        except (AttributeError, OSError):
            self._pidfd = None
        else:
            self._poll = select.poll()
            self._poll.register(self._pidfd, select.POLLIN)
        return False

    def start(self) -> None:
        """Nothing: :meth:`fork` started it."""

    @property
    def exitcode(self) -> int | None:
        """The exit status; ``-N`` for a death by signal N; None while it runs."""
        if self._status is None and self.pid is not None:
            pid, status = os.waitpid(self.pid, os.WNOHANG)
            if pid:
                self._status = os.waitstatus_to_exitcode(status)
                self._close()
        return self._status

    def join(self, timeout: float | None = None) -> None:
        """Wait until it has ended, at most ``timeout`` seconds."""
        deadline = None if timeout is None else time.monotonic() + timeout
        while self.exitcode is None:
            left = None if deadline is None else deadline - time.monotonic()
            if left is not None and left <= 0:
                return
            if self._poll is not None:
                self._poll.poll(None if left is None else max(1, math.ceil(left * 1000)))
            else:
                time.sleep(0.005 if left is None else min(0.005, left))

    def kill(self) -> None:
        """SIGKILL it, unless it has ended (and been reaped) already."""
        if self.exitcode is None:
            try:
                os.kill(self.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass

    def _close(self) -> None:
        for fd in (self._pidfd, self._pipe):
            if fd is not None:
                os.close(fd)
        self._pidfd = self._pipe = self._poll = None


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


def start_worker(crumb_buffer, temp_root: str, *, pdeathsig: bool = True,
                 parent: tuple[int, int] | None = None) -> None:
    """First thing a worker does: end with its parent
    (:func:`~fmukf.isolation.lifeline.die_with_parent`: a worker whose supervisor was
    killed does no more work and writes nothing; ``pdeathsig``: the parent's thread
    that started it outlives it), write its breadcrumb into the shared
    ``crumb_buffer`` (which also names the output being written), extract under the
    parent's temp directory ``temp_root`` (where the parent will look for its folder),
    and let only the first SIGINT interrupt it (a terminal's Ctrl-C reaches it both
    directly and forwarded by the parent). ``parent``: ``(pid, pipe)`` of a
    :class:`ForkedWorker` (:func:`~fmukf.isolation.lifeline.die_with`)."""
    global _in_worker
    if parent is not None:
        lifeline.die_with(*parent)
    else:
        lifeline.die_with_parent(pdeathsig=pdeathsig)
    _in_worker = True
    tempfile.tempdir = temp_root
    breadcrumb.install(crumb_buffer)
    if sys.platform != "win32":
        signal.signal(signal.SIGINT, _interrupt_once)


def _interrupt_once(signum, frame):
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    raise KeyboardInterrupt
