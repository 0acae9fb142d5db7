"""Where an FMU's log messages go: each instance's own short log, read into fmukf's errors.

FMI 2 log messages are printf formats with variadic arguments, which ctypes
cannot receive; FMPy's native proxy (``fmpy.logging.addLoggerProxy``) formats
them but forwards to ONE process-wide Python callback, the last one given to it
(``fmpy.simulate_fmu(..., logger=)`` gives it the caller's). So fmukf keeps one
callback for the life of the process, points the proxy at it again before each
fmi2Instantiate (:func:`fmi2_logger`), and routes each message to its instance's log
by ``componentEnvironment``, the key :func:`register` gave that log; a per-instance
callback would leave the proxy pointing at freed memory once that instance is gone.
Messages of other FMPy users that reach it go on to FMPy's own printer. FMI 3 log
messages arrive formatted, through a callback per instance.
"""

from __future__ import annotations

import collections
import itertools
import weakref
from ctypes import byref

__all__ = ["STATUS_NAMES", "fmi2_logger", "log_line", "register"]

STATUS_NAMES = {0: "OK", 1: "Warning", 2: "Discard", 3: "Error", 4: "Fatal", 5: "Pending"}
"""FMI status codes by name (FMI 2 and FMI 3 share them)."""

_LOG_KEYS = itertools.count(1)
_LOG_TARGETS: "weakref.WeakValueDictionary[int, collections.deque]" = weakref.WeakValueDictionary()
_FMI2_LOGGER = None


def log_line(status: int, message: bytes | None) -> str:
    """One log entry: ``[<status>] <message>``."""
    return f"[{STATUS_NAMES.get(status, status)}] {(message or b'').decode('utf-8', 'replace')}"


def register(log: collections.deque) -> int:
    """The ``componentEnvironment`` key under which FMI 2 messages reach ``log``, for as
    long as ``log`` lives."""
    key = next(_LOG_KEYS)
    _LOG_TARGETS[key] = log
    return key


def _fmi2_dispatch(env, instance_name, status, category, message) -> None:
    log = _LOG_TARGETS.get(env or 0)
    if log is None:
        from fmpy.fmi1 import printLogMessage
        printLogMessage(env, instance_name, status, category, message)
        return
    log.append(log_line(status, message))


def fmi2_logger():
    """The FMI 2 logger for an instance about to be made: FMPy's formatting proxy, pointed
    (again: another FMPy user may have pointed it elsewhere) at the process's dispatcher."""
    global _FMI2_LOGGER
    from fmpy.fmi2 import fmi2CallbackFunctions, fmi2CallbackLoggerTYPE

    keep = _FMI2_LOGGER[1] if _FMI2_LOGGER else fmi2CallbackLoggerTYPE(_fmi2_dispatch)
    holder = fmi2CallbackFunctions()
    holder.logger = keep
    try:
        from fmpy.logging import addLoggerProxy
        addLoggerProxy(byref(holder))   # holder.logger becomes the proxy, forwarding to keep
    except (ImportError, OSError, AttributeError):  # no proxy: formats arrive unformatted
        pass
    _FMI2_LOGGER = (holder, keep)
    return holder.logger
