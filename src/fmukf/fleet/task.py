"""What a Dask worker does for one dataset of a fleet.

The task carries the spec's TOML text and the dataset (file bytes or columns); the
FMU's bytes reach every worker once, in a worker plugin (:class:`FmuShipment`), so
the workers need no disk shared with the client. Each worker thread keeps its
:class:`Estimator` (the loaded FMU and its integrator) across tasks, keyed by the hash
of the spec and the FMU, so a fleet of thousands of datasets loads the FMU once per worker. A
worker that sees the client's output folder (its marker file, :attr:`Job.marker`: the same
machine, or a shared disk) writes the dataset's estimates file itself, atomically
(:meth:`fmukf.estimator.Estimator.run_file`, a long log a chunk at a time, as ``fmukf
run`` does: a temporary file in the destination folder moved into place with
:func:`os.replace`), and returns only the summary figures; elsewhere the table goes
back to the client, which writes it. A dataset's
failure (bad data, FMU error, covariance breakdown, a failed write) becomes a failed
:class:`Outcome` with a one-line message; the worker goes on with the next task. An
FMI call over the run's call limit (:func:`call_limit`) is stopped by the worker's
hang watch (:func:`fmukf.fleet.deaths.watch`), which kills the process.
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import os
import socket
import tempfile
import threading
import time
import warnings
import zipfile
from collections.abc import Iterator
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from distributed import WorkerPlugin

from fmukf.errors import FmukfError
from fmukf.fleet.deaths import watch
from fmukf.isolation.breadcrumb import DEFAULT_CALL_TIMEOUT
from fmukf.messages import failure_line

__all__ = ["Job", "Outcome", "FmuShipment", "estimate", "fmu_bytes", "content_key", "call_limit"]

CACHE_SIZE = 2
"""Estimators (specs) each worker thread keeps alive; the oldest is dropped beyond that."""

def fmu_bytes(path: Path) -> bytes:
    """The FMU as the bytes of a ``.fmu`` archive (an extracted FMU folder is zipped)."""
    if path.is_file():
        return path.read_bytes()
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w", zipfile.ZIP_DEFLATED) as archive:
        for p in sorted(path.rglob("*")):
            if p.is_file():
                archive.write(p, p.relative_to(path).as_posix())
    return buffer.getvalue()


def content_key(*parts: str | bytes) -> str:
    """A short SHA-256 hex digest of ``parts``."""
    h = hashlib.sha256()
    for part in parts:
        h.update(part.encode() if isinstance(part, str) else part)
        h.update(b"\0")
    return h.hexdigest()[:16]


@dataclass(frozen=True)
class Job:
    """One dataset's task."""

    name: str
    source: str
    payload: bytes | dict
    """The data file's bytes, or its columns (one unit of a partitioned dataset)."""
    file_name: str
    spec_text: str
    spec_source: str
    spec_key: str
    """Hash of the spec text and the FMU bytes: the worker's cache key."""
    fmu_name: str
    settle_time: float | None = None
    allow_gaps: bool = False
    smooth: bool = False
    lag: int | None = None
    """Fixed-lag smoothing over this many samples (None: fixed interval)."""
    first: str = "update"
    """The first sample: ``"update"`` or ``"predict"`` (:meth:`fmukf.estimator.Estimator.run`)."""
    output: str | None = None
    """Where the estimates file goes (absolute, on the client's disk)."""
    marker: str | None = None
    """A file the client made for this run next to :attr:`output`'s folder: a worker that
    sees it writes :attr:`output` itself."""
    call_timeout: float = DEFAULT_CALL_TIMEOUT
    """Seconds one FMI call may run before the worker's hang watch stops the worker (0:
    no limit): :func:`call_limit` of the run."""
    run: str = ""
    """The run's random id, named in its hang watches' reports (scheduler events,
    :mod:`fmukf.fleet.deaths`)."""


@dataclass
class Outcome:
    """A dataset's result: the estimates table and summary figures, or the error."""

    name: str
    status: str
    """``"ok"`` or ``"failed"``"""
    error: str = ""
    figures: dict[str, Any] = field(default_factory=dict)
    table: dict[str, np.ndarray] | None = None
    """The estimates, for the client to write (None when the worker wrote them)."""
    written: str = ""
    """The estimates file the worker wrote, or empty."""
    run_time: float = float("nan")
    worker: str = ""
    warnings: list[str] = field(default_factory=list)


_local = threading.local()


def call_limit(call_timeout: float | None, spec) -> float:
    """The seconds one FMI call of a fleet's worker may run, with the precedence of a
    single run: ``call_timeout`` (the command line's ``--call-timeout``) when given, else
    the spec's ``[fmu] call_timeout``, else
    :data:`~fmukf.isolation.breadcrumb.DEFAULT_CALL_TIMEOUT`; a ``ValueError`` for a
    negative or non-finite value."""
    from fmukf.isolation.process import check_call_timeout

    if call_timeout is not None:
        return check_call_timeout(call_timeout)
    return DEFAULT_CALL_TIMEOUT if spec.call_timeout is None else float(spec.call_timeout)


def _fmu_path(key: str, name: str) -> Path:
    """Where this worker process keeps the FMU of spec key ``key``: inside its private
    extraction folder (:func:`fmukf.isolation.tempdirs.process_folder`: a new folder of
    random name, mode 0700, removed with the process), so no other local user can place
    or read a file there."""
    from fmukf.isolation.tempdirs import process_folder

    return process_folder() / f"fleet-{key}" / name


def _store_fmu(key: str, name: str, data: bytes) -> Path:
    """The FMU's bytes as a file in this worker's private folder (written once per key)."""
    path = _fmu_path(key, name)
    folder = path.parent
    if not path.is_file():
        folder.mkdir(mode=0o700, exist_ok=True)
        tmp = folder / f".{name}.{threading.get_ident()}.tmp"
        tmp.write_bytes(data)
        os.replace(tmp, path)
    return path


class FmuShipment(WorkerPlugin):
    """A Dask worker plugin carrying the FMU's bytes: the scheduler hands it to every
    worker that joins, a worker restarted after a crash included, and its ``setup``
    stores the FMU in the worker's temp folder before the worker takes tasks."""

    def __init__(self, key: str, name: str, data: bytes):
        self.key, self.name, self.data = key, name, data

    @property
    def plugin_name(self) -> str:
        return f"fmukf-fmu-{self.key}"

    def setup(self, worker) -> None:
        _store_fmu(self.key, self.name, self.data)

    def register(self, client) -> None:
        """Hand the plugin to ``client``'s scheduler, which keeps it for every worker that
        joins and sends it to those running: a worker that dies meanwhile (its connection
        closed) gets it again when its nanny restarts it."""
        from distributed.comm.core import CommClosedError

        try:
            client.register_plugin(self, name=self.plugin_name)
        except CommClosedError:   # stored on the scheduler before it was sent
            pass


def _estimator(job: Job):
    from fmukf.estimator import Estimator
    from fmukf.isolation.process import mark_supervised
    from fmukf.spec import FilterSpec

    cache: dict = _local.__dict__.setdefault("estimators", {})
    key = (job.spec_key, job.call_timeout)
    est = cache.get(key)
    if est is None:
        mark_supervised()  # this worker is the isolation: its nanny restarts it on a crash
        while len(cache) >= CACHE_SIZE:
            old = cache.pop(next(iter(cache)))
            close = getattr(old.model, "close", None)
            if close is not None:
                close()
        spec = FilterSpec.from_toml(job.spec_text, source=job.spec_source)
        fmu = _fmu_path(job.spec_key, job.fmu_name)
        if not fmu.is_file():
            raise FileNotFoundError(f"the FMU {job.fmu_name} did not reach this worker (its "
                                    f"plugin {FmuShipment.__name__} was not set up)")
        spec = replace(spec, fmu=str(fmu), call_timeout=job.call_timeout)  # as loading sets it
        est = cache[key] = Estimator.from_spec(spec)
    return est


@contextlib.contextmanager
def _data_file(job: Job) -> Iterator[Path]:
    """The dataset's bytes as a file of the client's name, in a private temporary folder;
    errors naming it name the client's file instead."""
    folder = Path(tempfile.mkdtemp(prefix="fmukf-fleet-data-"))
    path = folder / job.file_name
    try:
        path.write_bytes(job.payload)
        try:
            yield path
        except FmukfError as exc:  # name the client's file, not this worker's copy
            raise type(exc)(str(exc).replace(str(path), job.source)) from None
    finally:
        path.unlink(missing_ok=True)
        folder.rmdir()


def _read(job: Job) -> dict[str, np.ndarray]:
    """The dataset's columns, read from its bytes as ``fmukf run`` reads the file."""
    from fmukf.io import read_csv

    if isinstance(job.payload, dict):
        return job.payload
    with _data_file(job) as path:
        return read_csv(path)


def _run_into_file(est, job: Job):
    """The dataset's run, written by this worker as ``fmukf run`` writes it (a long log a
    chunk at a time, :meth:`~fmukf.estimator.Estimator.run_file`); its figures."""
    with _data_file(job) as path:
        return est.run_file(path, job.output, source=job.source, allow_gaps=job.allow_gaps,
                            smooth=job.smooth, lag=job.lag, first=job.first,
                            settle_time=job.settle_time)


def estimate(job: Job) -> Outcome:
    """Run the spec's filter over the job's dataset (the Dask task)."""
    worker = f"{socket.gethostname()}:{os.getpid()}"
    start = time.perf_counter()
    with warnings.catch_warnings(record=True) as caught, watch(job):
        warnings.simplefilter("always")
        try:
            est = _estimator(job)
            written, table = "", None
            if job.output is not None and job.marker is not None \
                    and os.path.exists(job.marker) and not isinstance(job.payload, dict):
                result = _run_into_file(est, job)   # this worker sees the output folder
                written = str(job.output)
            else:
                result = est.run(_read(job), source=job.source, allow_gaps=job.allow_gaps,
                                 smooth=job.smooth, lag=job.lag, first=job.first)
                table = result.to_table()
                if job.output is not None and job.marker is not None \
                        and os.path.exists(job.marker):
                    from fmukf.io import write_csv

                    written, table = str(write_csv(job.output, table)), None
            figures = result.summary(job.settle_time)
        except Exception as exc:  # noqa: BLE001 - one dataset's failure, recorded
            return Outcome(job.name, "failed", failure_line(exc),
                           run_time=time.perf_counter() - start, worker=worker,
                           warnings=[" ".join(str(w.message).split()) for w in caught])
    return Outcome(job.name, "ok", figures=figures, table=table, written=written,
                   run_time=time.perf_counter() - start, worker=worker,
                   warnings=[" ".join(str(w.message).split()) for w in caught])
