"""A child process ends with its parent: a worker nobody supervises does no more work.

A supervisor killed with SIGKILL runs no clean-up, so its worker would go on alone:
no watchdog any more, and an output written at the end that nobody asked for any
longer. :func:`die_with_parent`, called first thing in a ``multiprocessing`` child
(fmukf's ``spawn`` workers; a fleet's Dask worker processes, through the cluster's
preload), ends the child with SIGKILL as soon as its parent is gone:

- on Linux the kernel does it: ``prctl(PR_SET_PDEATHSIG, SIGKILL)`` (through
  :mod:`ctypes` on the C library), which needs nothing from the child (a thread
  stuck in C code holding the GIL is killed as well). The signal follows the death
  of the parent's *thread* that started the child, so it is used only where that
  thread outlives the child (the caller says so);
- elsewhere, or where that is not known, a daemon thread waits on the pipe
  ``multiprocessing`` keeps open from the parent to every child it starts
  (:attr:`multiprocessing.parent_process().sentinel <multiprocessing.Process.sentinel>`):
  its end of file is the parent's death, however it died.

The parent may have died before the child got this far (the interpreter's start
and imports take a while): right after setting the signal the child checks that
its parent is still the process that started it (:func:`os.getppid`; a dead
parent's children are adopted by another process) and otherwise ends at once.

A worker forked by the command line's own process (:class:`~fmukf.isolation.process.ForkedWorker`)
is no ``multiprocessing`` child: :func:`die_with` ties it to its parent the same way, by
the parent's pid and a pipe of the parent's.
"""

from __future__ import annotations

import os
import signal
import sys
import threading

#: ``PR_SET_PDEATHSIG`` of Linux's ``<sys/prctl.h>``
PR_SET_PDEATHSIG = 1


def die_with_parent(*, pdeathsig: bool = True, watch: bool = True) -> str | None:
    """End this process (SIGKILL) when the ``multiprocessing`` parent that started it dies;
    at once if it has died already.

    ``pdeathsig``: the thread of the parent that started this process lives as long as
    this process is wanted (the kernel's parent-death signal is then used where there is
    one). ``watch``: where the signal is not used, watch the parent's pipe from a daemon
    thread. Returns how the process is tied to its parent (``"pdeathsig"``, ``"watch"``)
    or None (not a ``multiprocessing`` child, or neither asked for)."""
    import multiprocessing

    parent = multiprocessing.parent_process()
    if parent is None:
        return None
    if pdeathsig and _set_pdeathsig():
        if os.getppid() != parent.pid:   # it died before the signal was set
            _die()
        return "pdeathsig"
    if not watch:
        return None
    threading.Thread(target=_watch, args=(parent,), name="fmukf parent watch",
                     daemon=True).start()
    return "watch"


def die_with(parent_pid: int, pipe_fd: int) -> str:
    """End this forked process (SIGKILL) when its parent ``parent_pid`` dies; at once if it
    has died already. The thread of the parent that forked it lives as long as it is
    wanted, so the kernel's parent-death signal is used where there is one; elsewhere a
    daemon thread waits for the end of file of ``pipe_fd``, the read end of a pipe whose
    write end only the parent holds. Returns ``"pdeathsig"`` or ``"watch"``."""
    if _set_pdeathsig():
        os.close(pipe_fd)
        if os.getppid() != parent_pid:   # it died before the signal was set
            _die()
        return "pdeathsig"
    threading.Thread(target=_watch_pipe, args=(pipe_fd,), name="fmukf parent watch",
                     daemon=True).start()
    return "watch"


def _watch_pipe(fd: int) -> None:
    while True:
        try:
            if not os.read(fd, 1):   # end of file: the parent is gone
                break
        except InterruptedError:
            continue
        except OSError:
            break
    _die()


def _set_pdeathsig() -> bool:
    """``prctl(PR_SET_PDEATHSIG, SIGKILL)``; False where there is no such call."""
    if not sys.platform.startswith("linux"):
        return False
    import ctypes

    try:
        libc = ctypes.CDLL(None, use_errno=True)
        prctl = libc.prctl
    except (OSError, AttributeError):
        return False
    prctl.restype = ctypes.c_int
    return prctl(ctypes.c_int(PR_SET_PDEATHSIG), ctypes.c_ulong(signal.SIGKILL),
                 ctypes.c_ulong(0), ctypes.c_ulong(0), ctypes.c_ulong(0)) == 0


def _watch(parent) -> None:
    parent.join()   # returns at the end of file of the parent's pipe: the parent is gone
    _die()


def _die() -> None:
    """End now: no clean-up, no output (what SIGKILL does, from the kernel or here)."""
    if hasattr(signal, "SIGKILL"):
        os.kill(os.getpid(), signal.SIGKILL)
    os._exit(1)
