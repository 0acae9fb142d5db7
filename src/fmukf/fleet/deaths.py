"""Why a fleet's Dask worker died, for the row of the dataset it was running.

Worker side, :func:`watch`: a Dask worker runs FMU code in its own threads, where
nothing can stop a call that does not return. So each task thread gets a breadcrumb
of its own (:func:`fmukf.isolation.breadcrumb.use_in_thread`) with its task's call
limit, and one hang-watch thread per worker process polls them all
(:class:`~fmukf.isolation.watchdog.Watchdog`). Once one FMI call has run longer than
its limit, the watch prints the one-line reason on the worker's stderr, logs it on the
scheduler as an event (:data:`HANG_TOPIC`, waiting at most :data:`REPORT_TIMEOUT`
seconds for the scheduler to store it), removes the process's extracted FMUs and kills
the process: the nanny starts a new one, and the fleet retries the dataset, then
records it failed, as after a crash. Each thread's calls are timed on their own, so
the watch is exact for any number of threads per worker; the kill ends the datasets
of the other threads too (they are retried like the hung one, and a row they fail
names the dataset that hung).

Client side, :func:`death_cause`: the hang event of the run for the dataset (or of a
task the kill ended), else the line in which the dead worker's nanny logged how the
process ended ("Worker process 4787 was killed by signal 11"), asked from the nanny
(best effort: a nanny that is gone, with its machine, tells nothing).
"""

from __future__ import annotations

import contextlib
import os
import re
import sys
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

__all__ = ["watch", "death_cause", "HANG_TOPIC", "HANG_HINT", "GENERIC_DEATH", "REPORT_TIMEOUT"]

HANG_HINT = ("allow longer calls with --call-timeout S (Python: call_timeout=S) or [fmu] "
             "call_timeout = S in the spec (0: no limit)")
GENERIC_DEATH = ("a native crash of the FMU, an FMI call over the call timeout, a kill, or "
                 "too little memory")
"""The causes a death can have, for a row whose worker's death is not known better."""
REPORT_TIMEOUT = 5.0
"""Seconds the hang watch waits for the scheduler to store its event, and the client
for a nanny's log."""
HANG_TOPIC = "fmukf-hang"
"""The scheduler-event topic of the hang watches' reports (each names its run, its
dataset and the keys of the tasks the kill ends)."""


@dataclass
class _Thread:
    """A task thread of this worker: its breadcrumb, the watchdog polling it, its task."""

    crumb: Any
    dog: Any
    job: Any = None


_lock = threading.Lock()
_threads: list[_Thread] = []
_local = threading.local()
_worker: list = []   # the Dask worker of this process, once a task has seen it


@contextlib.contextmanager
def watch(job) -> Iterator[None]:
    """Time this thread's FMI calls against ``job.call_timeout`` (0: no limit) while the
    task ``job`` runs, reporting a hang as the ``job``'s (module docstring); start the
    process's hang-watch thread with the first call. At the end, whatever the outcome,
    the thread's last FMI call is marked returned: a thread idle after a failed call
    (fmi2Instantiate answering NULL) is not one hung in it."""
    from fmukf.isolation import breadcrumb
    from fmukf.isolation.watchdog import Watchdog

    mine = getattr(_local, "thread", None)
    if mine is None:
        crumb = breadcrumb.Breadcrumb()
        breadcrumb.use_in_thread(crumb)
        mine = _local.thread = _Thread(crumb, Watchdog(crumb))
        with _lock:
            first = not _threads
            _threads.append(mine)
            if not _worker:
                _worker.append(_dask_worker())
        if first:
            threading.Thread(target=_watch_loop, name="fmukf-hang-watch", daemon=True).start()
    mine.job = job
    mine.crumb.set_limit(job.call_timeout)
    try:
        yield
    finally:
        mine.crumb.leave()


def _dask_worker():
    try:
        from distributed import get_worker

        return get_worker()
    except (ImportError, ValueError):   # not in a Dask task: the stderr line alone
        return None


def _watch_loop() -> None:
    while True:
        with _lock:
            threads = list(_threads)
        intervals = [i for t in threads if (i := t.dog.interval()) is not None]
        time.sleep(min(intervals, default=1.0))
        for t in threads:
            hung = t.dog.check()
            if hung is not None:
                _stop(t, hung)


def _stop(hung_thread: _Thread, call) -> None:
    """Say why on stderr and to the scheduler, remove the extracted FMUs, kill the process."""
    import signal

    from fmukf.isolation.process import timeout_error
    from fmukf.isolation.tempdirs import remove_process_folder

    job = hung_thread.job
    reason = " ".join(str(timeout_error(call, hung_thread.dog.limit, HANG_HINT)).split())
    print(f"fmukf fleet worker {os.getpid()}: error: {reason}", file=sys.stderr, flush=True)
    worker = _worker[0] if _worker else None
    if worker is not None and job is not None and getattr(job, "run", ""):
        _report(worker, HANG_TOPIC, {"run": job.run, "dataset": job.name, "reason": reason,
                                     "tasks": _executing(worker)})
    # the extracted FMUs, as the message says; only now: the other threads go on while the
    # report waits, and one extracting an FMU meanwhile would fail its dataset
    remove_process_folder(os.getpid())
    os.kill(os.getpid(), signal.SIGKILL)


def _executing(worker) -> list[str]:
    """The keys of the tasks ``worker`` executes (the kill ends them all)."""
    try:
        return [str(ts.key) for ts in list(worker.state.executing)]
    except Exception:  # noqa: BLE001 - the set changed meanwhile: name none
        return []


def _report(worker, topic: str, msg: dict) -> None:
    """Log ``msg`` under ``topic`` on the scheduler and wait until it is stored."""
    import asyncio

    try:
        call = worker.scheduler.log_event(topic=topic, msg=msg)
        asyncio.run_coroutine_threadsafe(call, worker.loop.asyncio_loop).result(REPORT_TIMEOUT)
    except Exception:  # noqa: BLE001 - the stderr line stays; the row names the usual causes
        pass


def death_cause(client, exc: BaseException, run: str, dataset: str) -> str | None:
    """What ended the Dask worker that ran ``dataset`` of the run ``run`` (``exc``: the
    ``KilledWorker`` the client got): the hang watch's reason, the nanny's word on the
    last worker's process (signal or exit status), or None when neither is known."""
    try:
        events = [msg for _, msg in client.get_events(HANG_TOPIC)]
    except Exception:  # noqa: BLE001 - a scheduler that cannot answer: no reason
        events = []
    for msg in reversed(events):
        if run and msg.get("run") == run and msg.get("dataset") == dataset:
            return f"stopped by its hang watch: {msg.get('reason')}"
    task = str(getattr(exc, "task", ""))
    for msg in reversed(events):
        if task in msg.get("tasks", ()):
            return (f"stopped by the hang watch for dataset {msg.get('dataset')}, on another "
                    f"thread of the worker: {msg.get('reason')}")
    return _nanny_word(client, getattr(exc, "last_worker", None))


NANNY_WAIT = 5.0
"""Seconds the client asks a nanny again for its word on a worker's end (on a loaded
machine the nanny can log it seconds after the scheduler learnt of it)."""
_silent: set[str] = set()
"""Nannies that did not answer (not asked again)."""
_DEATH = re.compile(r"Worker process (\d+) (was killed by signal (\d+)|exited with status -?\d+"
                    r"|was killed by unknown signal)")


def _nanny_word(client, worker) -> str | None:
    """The nanny's log line on how ``worker``'s (a scheduler's WorkerState) process ended:
    asked again for up to :data:`NANNY_WAIT` seconds (the scheduler can learn of the death
    before the nanny does), at most :data:`REPORT_TIMEOUT` seconds for each answer."""
    import asyncio

    from distributed.core import rpc

    nanny, pid = getattr(worker, "nanny", None), getattr(worker, "pid", None)
    if not nanny or not pid or nanny in _silent:
        return None

    async def ask():
        r = rpc(nanny, connection_args=client.security.get_connection_args("client"))
        try:
            return await asyncio.wait_for(r.get_logs(), REPORT_TIMEOUT)
        finally:
            await r.close_rpc()

    deadline = time.monotonic() + NANNY_WAIT
    while True:
        try:
            logs = client.sync(ask)
        except Exception:  # noqa: BLE001 - the nanny is gone or does not answer: no word
            _silent.add(nanny)
            return None
        for _level, line in reversed(list(logs)):
            found = _DEATH.search(str(line))
            if found and int(found.group(1)) == pid:
                if found.group(3):
                    from fmukf.isolation.process import signal_name

                    n = int(found.group(3))
                    return f"worker process {pid} was killed by signal {n} ({signal_name(n)})"
                return f"worker process {pid} {found.group(2)}"
        if time.monotonic() > deadline:
            return None
        time.sleep(0.1)
