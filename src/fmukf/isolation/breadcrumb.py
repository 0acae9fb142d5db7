"""Which FMI function of which FMU runs, at what simulation time: a breadcrumb another
process can read after this one died.

:class:`~fmukf.fmu.instance.FmuInstance` writes, before every FMI call, a small
integer code of ``(FMU file name, FMI function)`` and, whenever its simulation time
changes, that time, into one shared buffer. A write costs one memoryview item
assignment (tens of nanoseconds), so the hot loops keep it. The code's text goes
into a table in the same buffer once, when the code is first used. A supervising
process that sees the worker die by a signal reads the last entry back with
:meth:`Breadcrumb.read`.

The code stays in place after the call returns (a second write per call would
double the cost); where the process leaves FMU work for a while (an instance
freed, a filter pass over the data or an estimator run finished, an isolated
model's request answered) :meth:`Breadcrumb.leave` negates it: a negative code names the last
call, which has returned. A supervisor's watchdog
(:class:`~fmukf.isolation.watchdog.Watchdog`) thus knows that a positive code
and time left unchanged for longer than :attr:`Breadcrumb.limit` seconds is one
FMI call that does not return.

While the process writes an output file (:func:`fmukf.io.watch_writes`; from its
first formatted cell until the file is in place), the breadcrumb names that file
(:meth:`Breadcrumb.writing`, read back with :meth:`Breadcrumb.output`): a death
then is the write's, not the last FMI call's, and the supervisor removes the
partial temporary file (:func:`fmukf.tempfiles.remove_stale`).

Layout of the :data:`SIZE` bytes: int32 current code at offset 0, float64 time at
offset 8, int32 number of table entries at 16, float64 call limit in seconds at
24 (0: none), int32 output state at 32 (0: none, 1: writing, 2: in place), int32
length of the output's text at 36, then :data:`SLOTS` slots of :data:`SLOT_BYTES`
bytes from offset 64, each ``b"<fmu>\\0<function>"``, and in the last
:data:`OUTPUT_BYTES` the output's text ``b"<path as given>\\0<absolute path>"``.
Code 0 is "no FMI call yet".

In a process that nobody supervises the buffer is private (nobody reads it). A
process whose threads each run their own FMUs under one watchdog (a fleet's Dask
worker with several threads) gives each thread a breadcrumb of its own
(:func:`use_in_thread`), so that one thread's progress cannot hide another's hung call.
"""

from __future__ import annotations

import contextlib
import math
import os
import threading
from collections.abc import Iterator
from dataclasses import dataclass

SIZE = 1 << 20  # 8127 (FMU, function) names: a long session loading many FMUs keeps its names
SLOT_BYTES = 128
OUTPUT_BYTES = 8192
_TABLE = 64
SLOTS = (SIZE - _TABLE - OUTPUT_BYTES) // SLOT_BYTES
_WRITING, _WRITTEN = 1, 2
#: seconds one FMI call may run in a supervised worker before the watchdog stops it
DEFAULT_CALL_TIMEOUT = 60.0


@dataclass(frozen=True)
class LastCall:
    """The FMI call a process was in (or last entered) and the simulation time then."""

    fmu: str
    function: str
    time: float


@dataclass(frozen=True)
class Output:
    """The output file a process was writing: its path as given and as an absolute path
    (empty where it did not fit), and whether it was already in place."""

    path: str
    absolute: str
    in_place: bool


class Breadcrumb:
    """The current FMI call of this process, in ``buffer`` (writable, :data:`SIZE` bytes).

    ``function[0] = code`` and ``time[0] = t`` are the two writes of the hot path;
    :meth:`code` gives the code of ``(fmu, function)``. ``limit[0]`` is the call
    limit the supervisor's watchdog applies (left as it is here: the supervisor
    sets it before the worker starts, the worker may change it, :meth:`set_limit`).
    """

    def __init__(self, buffer=None):
        raw = memoryview(buffer if buffer is not None else bytearray(SIZE)).cast("B")
        if raw.nbytes < SIZE:
            raise ValueError(f"a breadcrumb needs {SIZE} bytes, got {raw.nbytes}")
        self._raw = raw
        self.function = raw[0:4].cast("i")
        self.time = raw[8:16].cast("d")
        self._count = raw[16:20].cast("i")
        self.limit = raw[24:32].cast("d")
        self._output = raw[32:40].cast("i")
        self.limit_fixed = False
        self._codes: dict[tuple[str, str], int] = {}
        self.function[0] = 0
        self.time[0] = math.nan
        self._count[0] = 0
        self._output[0] = self._output[1] = 0

    def code(self, fmu: str, function: str) -> int:
        """The code of ``function`` of ``fmu`` (added to the table on first use)."""
        key = (fmu, function)
        code = self._codes.get(key)
        if code is None:
            n = self._count[0]
            if n >= SLOTS - 1:  # table full: the last slot stands for any further call
                code = SLOTS
                text = b"?\0(an FMI function)"
            else:
                code = n + 1
                text = fmu.encode("utf-8", "replace")[:SLOT_BYTES // 2] + b"\0" + \
                    function.encode("ascii", "replace")[:SLOT_BYTES // 2 - 2]
            start = _TABLE + (code - 1) * SLOT_BYTES
            self._raw[start:start + SLOT_BYTES] = text.ljust(SLOT_BYTES, b"\0")
            if code <= SLOTS - 1:
                self._count[0] = code
            self._codes[key] = code
        return code

    def enter(self, fmu: str, function: str) -> None:
        """Mark ``function`` of ``fmu`` as running (the slower, looked-up form of the mark)."""
        self.function[0] = self.code(fmu, function)

    def leave(self) -> None:
        """Mark the last FMI call as returned: this process leaves FMU work for a while
        (the watchdog then does not time it; a crash report still names it)."""
        self.function[0] = -abs(self.function[0])

    def in_call(self) -> bool:
        """Whether an FMI call was entered and no :meth:`leave` followed."""
        return self.function[0] > 0

    def snapshot(self) -> bytes:
        """The current code and time as raw bytes (equal exactly when nothing changed, NaN
        times included)."""
        return bytes(self._raw[0:16])

    def set_limit(self, seconds: float, *, fixed: bool = False) -> None:
        """Let one FMI call run ``seconds`` (0: no limit) before the supervisor stops this
        process. ``fixed`` (the command line's ``--call-timeout``) wins over later
        requests without it (a spec's ``call_timeout``)."""
        if self.limit_fixed and not fixed:
            return
        self.limit[0] = float(seconds)
        self.limit_fixed = self.limit_fixed or fixed

    @contextlib.contextmanager
    def writing(self, path) -> Iterator[None]:
        """Name the output file ``path`` as being written while the block runs (this
        process's FMI calls have returned: :meth:`leave`)."""
        shown, absolute = os.fsencode(path), os.fsencode(os.path.abspath(path))
        if len(absolute) >= OUTPUT_BYTES:
            absolute = b""
        text = shown[:OUTPUT_BYTES - 1 - len(absolute)] + b"\0" + absolute
        previous = self._output[0], bytes(self._raw[SIZE - OUTPUT_BYTES:
                                                    SIZE - OUTPUT_BYTES + self._output[1]])
        self.leave()
        self._set_output(_WRITING, text)
        try:
            yield
        finally:
            self._set_output(*previous)

    def written(self) -> None:
        """The output named by :meth:`writing` is in place."""
        if self._output[0] == _WRITING:
            self._output[0] = _WRITTEN

    def _set_output(self, state: int, text: bytes) -> None:
        self._output[0] = 0   # the text changes while no state claims it
        self._raw[SIZE - OUTPUT_BYTES:SIZE - OUTPUT_BYTES + len(text)] = text
        self._output[1] = len(text)
        self._output[0] = state

    def output(self) -> Output | None:
        """The output file being written, or None."""
        state, n = self._output[0], self._output[1]
        if state not in (_WRITING, _WRITTEN) or not 0 < n <= OUTPUT_BYTES:
            return None
        shown, _, absolute = bytes(self._raw[SIZE - OUTPUT_BYTES:
                                             SIZE - OUTPUT_BYTES + n]).partition(b"\0")
        return Output(os.fsdecode(shown), os.fsdecode(absolute), state == _WRITTEN)

    def read(self) -> LastCall | None:
        """The last FMI call entered, or None before the first."""
        code = abs(self.function[0])
        if not 0 < code <= SLOTS:
            return None
        start = _TABLE + (code - 1) * SLOT_BYTES
        fmu, _, function = bytes(self._raw[start:start + SLOT_BYTES]).rstrip(b"\0").partition(b"\0")
        return LastCall(fmu.decode("utf-8", "replace"), function.decode("ascii", "replace"),
                        self.time[0])


_current = Breadcrumb()
_thread = threading.local()


def current() -> Breadcrumb:
    """The breadcrumb FMU instances created in this thread write to: the thread's own
    (:func:`use_in_thread`), else the process's."""
    crumb = getattr(_thread, "crumb", None)
    return _current if crumb is None else crumb


def use_in_thread(crumb: Breadcrumb | None) -> None:
    """Make ``crumb`` this thread's breadcrumb (None: the process's again). Call it
    before the thread loads its first FMU: instances keep the breadcrumb they were
    created with."""
    _thread.crumb = crumb


def leave() -> None:
    """:meth:`Breadcrumb.leave` on this thread's breadcrumb (:func:`current`)."""
    current().leave()


class _OutputWatch:
    """The watch of :func:`fmukf.io.watch_writes`: this thread's breadcrumb names the output."""

    def writing(self, path):
        return current().writing(path)

    def written(self) -> None:
        current().written()


def install(buffer) -> Breadcrumb:
    """Make ``buffer`` (shared with a supervisor) this process's breadcrumb, naming also
    the outputs this process writes.

    Call it before the first FMU is loaded: instances keep the breadcrumb they
    were created with.
    """
    from fmukf import io

    global _current
    _current = Breadcrumb(buffer)
    io.watch_writes(_OutputWatch())
    return _current
