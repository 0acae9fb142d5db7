"""Notice, from the supervising process, one FMI call that does not return.

A worker marks every FMI call in its breadcrumb (:mod:`fmukf.isolation.breadcrumb`):
the call's code before it, the simulation time as it changes. While the worker
makes progress, that pair changes many times a second (every integrator stage
sets the time, every batch member alternates set-states and get-derivatives). A
:class:`Watchdog` polls the pair; when it has stayed the same, with the code
positive (in a call, not :meth:`~fmukf.isolation.breadcrumb.Breadcrumb.leave`-marked
as returned), for longer than the breadcrumb's limit, the call has hung (an endless
loop, a deadlock in the FMU's code) and the supervisor stops the worker. The
worker pays nothing for it: the supervisor only reads.
"""

from __future__ import annotations

import time

from fmukf.isolation.breadcrumb import Breadcrumb, LastCall


class Watchdog:
    """Polls ``crumb`` (the supervisor's view of a worker's breadcrumb).

    :meth:`check` returns the hung call once the same call (code and time) has
    been seen in progress for at least ``crumb.limit[0]`` seconds (0: never), else
    None. It never fires early: the time counts from the first poll that saw the
    call, so a call is stopped between ``limit`` and ``limit + interval`` after
    it began.
    """

    def __init__(self, crumb: Breadcrumb, clock=time.monotonic):
        self._crumb = crumb
        self._clock = clock
        self._seen: bytes | None = None
        self._since = 0.0

    @property
    def limit(self) -> float:
        """The current limit in seconds (0: none); the worker may change it."""
        return self._crumb.limit[0]

    def interval(self) -> float | None:
        """Seconds between polls for the current limit (None: no limit, no polling)."""
        limit = self.limit
        if not limit > 0:
            return None
        return min(1.0, max(0.02, limit / 20))

    def check(self) -> LastCall | None:
        """The hung call, or None (no call in progress, progress since the last poll, or
        not yet over the limit)."""
        crumb = self._crumb
        if not crumb.in_call():
            self._seen = None
            return None
        seen = crumb.snapshot()
        now = self._clock()
        if seen != self._seen:
            self._seen, self._since = seen, now
            return None
        limit = self.limit
        if limit > 0 and now - self._since >= limit:
            return crumb.read()
        return None
