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

A local cluster does not outlive its client: each worker process runs this module as
its Dask preload (:func:`dask_setup`), which ties it to the client's process
(:func:`fmukf.isolation.lifeline.die_with_parent`: on Linux the kernel kills it with
SIGKILL when the client dies, however it dies, even while a task holds the GIL;
elsewhere Dask's own watch of a pipe from the client ends it).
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
        scheduler, security = _checked_address(scheduler)
        try:
            client = Client(scheduler, timeout=CONNECT_TIMEOUT, security=security)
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
        preload, preload_argv = _worker_preloads()
        cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                               host=LOCAL_HOST, dashboard_address=f"{LOCAL_HOST}:0",
                               silence_logs=logging.ERROR, preload=preload,
                               preload_argv=preload_argv)
    try:
        with Client(cluster) as client:
            yield client
    finally:
        cluster.close()


def _checked_address(scheduler: str):
    """``(address, security)`` for a scheduler given as ``tcp://HOST:PORT`` or
    ``tls://HOST:PORT`` (a bare ``HOST:PORT`` is tcp), ``security`` from Dask's
    configuration (``distributed.comm.tls.*``); else a :class:`ClusterError` saying what
    would be valid."""
    from distributed.comm import parse_address
    from distributed.comm.addressing import parse_host_port
    from distributed.security import Security

    address = scheduler.strip()
    example = "e.g. tcp://10.0.0.5:8786, or tls://HOST:PORT with Dask's TLS configuration"
    if not address:
        raise ClusterError(f"the scheduler address is empty; give the address the scheduler "
                           f"prints ({example})")
    scheme, location = parse_address(address)
    if scheme not in ("tcp", "tls"):
        raise ClusterError(f"scheduler address {address!r}: {scheme}:// is not supported; "
                           f"use tcp:// or tls:// ({example})")
    try:
        parse_host_port(location)
    except ValueError:
        raise ClusterError(f"scheduler address {address!r} is not [tcp:// or tls://]HOST:PORT "
                           f"({example})") from None
    security = Security()
    if scheme == "tls" and security.get_connection_args("client").get("ssl_context") is None:
        raise ClusterError(
            f"scheduler address {address!r} asks for TLS, but Dask's configuration has no "
            f"client certificate: set distributed.comm.tls.ca-file, "
            f"distributed.comm.tls.client.cert and distributed.comm.tls.client.key (for "
            f"example DASK_DISTRIBUTED__COMM__TLS__CA_FILE=ca.pem, "
            f"DASK_DISTRIBUTED__COMM__TLS__CLIENT__CERT=client.pem, "
            f"DASK_DISTRIBUTED__COMM__TLS__CLIENT__KEY=client-key.pem)")
    return address, security


def _worker_preloads() -> tuple[list, list]:
    """The local workers' preloads: the configured ones (``distributed.worker.preload``) and
    this module (:func:`dask_setup`), with their argument lists."""
    import dask

    preload = dask.config.get("distributed.worker.preload", None) or []
    argv = dask.config.get("distributed.worker.preload-argv", None) or []
    preload = [preload] if isinstance(preload, str) else list(preload)
    argv = [list(argv)] * len(preload) if argv and isinstance(argv[0], str) else \
        (list(argv) or [[]] * len(preload))
    return [*preload, __name__], [*argv, []]


def dask_setup(worker) -> None:
    """Dask's preload hook, run in each worker process of a local cluster as it starts:
    the process ends with the client's process that started it. Its parent is the client
    (a nanny of a ``LocalCluster`` lives in the client), and the client's thread that
    started it lasts until the process has ended, so the kernel's parent-death signal
    is used; where there is none, Dask's own pipe watch does the same."""
    from fmukf.isolation.lifeline import die_with_parent

    die_with_parent(watch=False)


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
