"""A Dask client for a fleet: a local cluster of worker processes, or a running scheduler.

Local (no address): a ``LocalCluster`` of ``workers`` processes with one thread each
(an FMU instance is used by one thread at a time), its scheduler, workers and dashboard
listening on the loopback interface only (:data:`LOCAL_HOST`). A native crash of the FMU
ends one worker process, whose nanny starts a new one; the scheduler gives the task to
another worker and, after ``retries`` such deaths, gives up on it (Dask's
``distributed.scheduler.allowed-failures``). With a scheduler address (``dask
scheduler`` / ``dask worker ADDRESS``, as Dask documents), the scheduler's own
configuration sets that bound, and the workers need fmukf installed but no shared
disk: the FMU and the data travel with the tasks.
"""

from __future__ import annotations

import contextlib
import logging
import os
import signal
import threading
from collections.abc import Iterator

from fmukf.errors import FmukfError

__all__ = ["fleet_client", "dashboard_link", "DEFAULT_RETRIES", "CONNECT_TIMEOUT"]

DEFAULT_RETRIES = 2
"""Deaths of a worker running a dataset after which the dataset is recorded as failed."""

CONNECT_TIMEOUT = 10.0
"""Seconds to reach a scheduler given by address."""

LOCAL_HOST = "127.0.0.1"
"""The interface a local cluster's scheduler, workers and dashboard listen on: this machine
only (task names, logs and call stacks are not served to other hosts)."""


class ClusterError(FmukfError):
    """The Dask scheduler cannot be reached or the local cluster cannot start."""


@contextlib.contextmanager
def fleet_client(workers: int | None = None, scheduler: str | None = None,
                 retries: int = DEFAULT_RETRIES) -> Iterator:
    """A ``distributed.Client``: on ``scheduler`` when given, else on a new local cluster
    of ``workers`` processes (default: the machine's cores); closed on exit."""
    import dask
    from distributed import Client, LocalCluster

    if scheduler is not None:
        try:
            client = Client(scheduler, timeout=CONNECT_TIMEOUT)
        except (OSError, TimeoutError) as exc:
            raise ClusterError(f"cannot reach the Dask scheduler at {scheduler} within "
                               f"{CONNECT_TIMEOUT:g} s ({' '.join(str(exc).split())}); start "
                               f"one with 'dask scheduler' and workers with 'dask worker "
                               f"ADDRESS'") from None
        with client:
            try:
                client.wait_for_workers(1, timeout=CONNECT_TIMEOUT)
            except TimeoutError:
                raise ClusterError(f"the Dask scheduler at {scheduler} has no workers after "
                                   f"{CONNECT_TIMEOUT:g} s; start them with 'dask worker "
                                   f"{scheduler}'") from None
            yield client
        return
    n = workers or os.cpu_count() or 1
    with dask.config.set({"distributed.scheduler.allowed-failures": retries}), \
            _sigint_ignored():
        cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                               host=LOCAL_HOST, dashboard_address=f"{LOCAL_HOST}:0",
                               silence_logs=logging.ERROR)
    try:
        with Client(cluster) as client:
            yield client
    finally:
        cluster.close()


@contextlib.contextmanager
def _sigint_ignored() -> Iterator[None]:
    """Ignore SIGINT while the local workers start: they inherit it (an ignored signal stays
    ignored across exec, and Python then installs no handler), so a terminal's Ctrl-C, sent
    to the whole process group, stops the client alone, which then closes the cluster."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


def dashboard_link(client, local: bool) -> str | None:
    """The scheduler's dashboard address when it serves one, else None (a ``local``
    scheduler, in this Python, draws it only with bokeh installed)."""
    import importlib.util

    if local and importlib.util.find_spec("bokeh") is None:
        return None
    try:
        if "dashboard" not in client.scheduler_info().get("services", {}):
            return None
        return client.dashboard_link
    except Exception:  # noqa: BLE001 - a dashboard is a courtesy, never a failure
        return None
