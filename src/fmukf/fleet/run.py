"""``fmukf run FILTER.toml DATA... -o OUT_DIR``: one spec over a fleet of datasets on Dask.

One Dask task per dataset (:func:`fmukf.fleet.task.estimate`). The client keeps at
most a few tasks per worker thread in flight (thousands of datasets are read one at
a time). Each dataset's estimates go into ``OUT_DIR/estimates/`` atomically: written
by the worker where it sees ``OUT_DIR`` (a marker file the client makes for the run:
a local cluster, a shared disk), so only the summary figures travel back; else by the
client as the result arrives. An interrupted run removes the estimates of datasets
whose result it did not record, and leftover temporary files of killed workers, once
the cluster is down. The client rewrites ``OUT_DIR/summary.csv`` / ``summary.parquet``
(:mod:`fmukf.fleet.summary`) at most every :data:`SUMMARY_INTERVAL` seconds and at
the end, so an interrupted run keeps what it finished. A task whose worker died
``retries + 1`` times (a native crash of the FMU, a hang, a kill, memory) is recorded
as failed with what ended it where that is known (the hang watch's reason, or the
signal or exit status the worker's nanny logged: :mod:`fmukf.fleet.deaths`); other
failures are the dataset's own one-line error.
With ``resume``, datasets whose estimates file exists and whose summary row is
``ok`` with the same run key and the same content digest of the dataset (its
``input_sha256``: :meth:`fmukf.fleet.datasets.Dataset.digest`) are skipped; a dataset
changed since is run again.

``OUT_DIR`` is made, or adopted where it is empty, with the marker file ``.fmukf-fleet``;
an existing folder without it is refused before anything is written
(:mod:`fmukf.fleet.folder`).
"""

from __future__ import annotations

import contextlib
import signal
import threading
import time
import uuid
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from fmukf.fleet import summary as fleet_summary
from fmukf.fleet.cluster import DEFAULT_RETRIES, dashboard_link, fleet_client
from fmukf.fleet.datasets import Dataset, expand_inputs
from fmukf.fleet.deaths import GENERIC_DEATH, death_cause
from fmukf.fleet.folder import check_fleet_folder, claim_fleet_folder
from fmukf.fleet.progress import DatasetProgress
from fmukf.fleet.task import FmuShipment, Job, Outcome, call_limit, content_key, estimate, \
    fmu_bytes
from fmukf.messages import failure_line, gated_warning

__all__ = ["run_fleet", "FleetResult", "fleet_status", "FAILED_STATUS_BASE", "ESTIMATES_FOLDER"]

ESTIMATES_FOLDER = "estimates"
SUMMARY_INTERVAL = 2.0
"""Seconds between rewrites of the summary while the fleet runs."""
IN_FLIGHT_PER_THREAD = 2
"""Tasks submitted ahead per worker thread (the rest wait, unread, on the client)."""
FAILED_STATUS_BASE = 10
"""Exit status of a fleet run with failed datasets: this plus their number (at most 100)."""
MAX_FAILED_STATUS = 100
MARKER_PREFIX = ".fmukf-run-"
"""Name of the file in OUT_DIR that tells workers they see the client's disk (one per run)."""


@dataclass
class FleetResult:
    """The rows of the summary and what happened to the datasets."""

    rows: list[dict[str, Any]]
    ran: int
    skipped: int
    failed: int
    interrupted: bool = False

    @property
    def outliers(self) -> list[str]:
        return [r["dataset"] for r in self.rows if r.get("nis_outlier")]


def fleet_status(result: FleetResult) -> int:
    """The command's exit status: 0, or :data:`FAILED_STATUS_BASE` + failed (capped)."""
    if result.failed == 0:
        return 0
    return FAILED_STATUS_BASE + min(result.failed, MAX_FAILED_STATUS)


def _row(dataset: Dataset, outcome: Outcome, estimates: Path | None, run_key: str,
         digest: str) -> dict:
    row: dict[str, Any] = {"dataset": dataset.name, "status": outcome.status,
                           "error": outcome.error,
                           "input": dataset.source if dataset.unit is not None
                           else str(dataset.path.resolve()),
                           "estimates": "" if estimates is None else str(estimates)}
    for key, value in outcome.figures.items():
        if key not in fleet_summary.DROPPED_FIGURES:
            row[key] = value
    warning = gated_warning(row.get("gated") or 0, row.get("samples") or 0)
    if warning is not None:
        outcome.warnings.append(warning)
    row.update(run_time_s=outcome.run_time, worker=outcome.worker,
               warnings=" | ".join(dict.fromkeys(outcome.warnings)), run_key=run_key,
               **{fleet_summary.DIGEST_COLUMN: digest})
    return row


def _killed(dataset: Dataset, exc: BaseException, retries: int | None, client,
            run: str) -> Outcome:
    from distributed import KilledWorker

    if isinstance(exc, KilledWorker):
        tries = "" if retries is None else f" {retries + 1} times"
        cause = death_cause(client, exc, run, dataset.name) or \
            f"{GENERIC_DEATH}; the workers' stderr says which"
        message = f"the Dask worker estimating it died{tries} ({cause}); the dataset was given up"
    else:
        message = failure_line(exc)
    return Outcome(dataset.name, "failed", f"{dataset.source}: {message}")


def run_fleet(spec_path: str | Path, data: Sequence[str | Path], out_dir: str | Path, *,
              workers: int | None = None, scheduler: str | None = None, client=None,
              retries: int = DEFAULT_RETRIES, resume: bool = False,
              settle_time: float | None = None, allow_gaps: bool = False,
              smooth: bool = False, lag: int | None = None, first: str = "update",
              progress: bool = False,
              call_timeout: float | None = None,
              echo: Callable[[str], None] = print) -> FleetResult:
    """Estimate every dataset of ``data`` with the spec's filter, in parallel on Dask.

    ``client``: an open ``distributed.Client`` to use (else one on ``scheduler`` or on a
    local cluster of ``workers`` processes, closed at the end). ``call_timeout``: seconds
    one FMI call may run before its worker is stopped (0: no limit; default: the spec's
    ``[fmu] call_timeout``, else 60; :func:`fmukf.fleet.task.call_limit`). ``allow_gaps``,
    ``smooth``, ``lag`` and ``first`` are those of :meth:`fmukf.estimator.Estimator.run`.
    Returns the summary rows; failures of single datasets are in them, not raised.
    """
    from fmukf.io import check_output_not_input
    from fmukf.spec import FilterSpec

    spec_path = Path(spec_path)
    spec = FilterSpec.load(spec_path)
    limit = call_limit(call_timeout, spec)
    datasets = expand_inputs(data)
    out = Path(out_dir)
    check_output_not_input(out, [spec_path, spec.fmu_path, *(d.path for d in datasets)])
    check_fleet_folder(out, resume)   # fmukf's own folder, or one with nothing to lose
    fmu = fmu_bytes(spec.fmu_path)
    spec_text = spec_path.read_text(encoding="utf-8")
    spec_key = content_key(spec_text, fmu)
    run_key = content_key(spec_key, repr(settle_time), repr(allow_gaps), repr(smooth),
                          *((repr(lag), first) if lag is not None or first != "update" else ()))
    estimates_dir = out / ESTIMATES_FOLDER
    fmu_name = spec.fmu_path.name if spec.fmu_path.is_file() else f"{spec.fmu_path.name}.fmu"

    kept: dict[str, dict] = {}
    if resume:
        by_name = {d.name: d for d in datasets}
        for row in fleet_summary.read_summary(out):
            d = by_name.get(row.get("dataset"))
            if d is not None and row.get("status") == "ok" and row.get("run_key") == run_key \
                    and (estimates_dir / d.output_name).is_file() \
                    and row.get(fleet_summary.DIGEST_COLUMN) == d.digest():
                kept[d.name] = row
    todo = [d for d in datasets if d.name not in kept]
    claim_fleet_folder(out, resume)
    estimates_dir.mkdir(exist_ok=True)
    rows: dict[str, dict] = dict(kept)
    run = uuid.uuid4().hex
    marker = out.resolve() / f"{MARKER_PREFIX}{run}"
    in_flight: dict[str, Dataset] = {}
    destination = estimates_dir.resolve()

    digests: dict[str, str] = {}

    def jobs():
        for d in todo:
            if d.unit is None:
                payload = d.payload()
                digests[d.name] = d.digest(payload)   # of the very bytes the worker gets
            else:
                digests[d.name] = d.digest()   # before the read: a change meanwhile reruns
                payload = d.payload()
            yield d, Job(d.name, d.source, payload, d.path.name, spec_text,
                         str(spec_path), spec_key, fmu_name, settle_time, allow_gaps, smooth,
                         lag=lag, first=first,
                         output=str(destination / d.output_name), marker=str(marker),
                         call_timeout=limit, run=run)

    def summary_rows() -> list[dict]:
        ordered = [rows[d.name] for d in datasets if d.name in rows]
        fleet_summary.mark_outliers(ordered)
        return ordered

    failed, interrupted = 0, False
    try:
        if todo:
            with contextlib.ExitStack() as stack:
                stack.callback(_remove_unrecorded, destination, todo, in_flight)
                own_cluster = client is None   # else its own allowed-failures hold
                if own_cluster:
                    client = stack.enter_context(
                        fleet_client(workers=workers, scheduler=scheduler, retries=retries))
                marker.touch()
                stack.callback(marker.unlink, missing_ok=True)  # first: no worker writes after
                failed, interrupted = _estimate_all(
                    client, jobs(), len(todo), rows, estimates_dir,
                    FmuShipment(spec_key, fmu_name, fmu), run_key, digests, summary_rows, out,
                    retries=retries if scheduler is None and own_cluster else None,
                    progress=progress,
                    echo=echo, skipped=len(kept), where=scheduler or "a local cluster",
                    in_flight=in_flight, run=run)
    finally:
        fleet_summary.write_summary(out, summary_rows())
    return FleetResult(summary_rows(), ran=len(todo), skipped=len(kept), failed=failed,
                       interrupted=interrupted)


def _estimate_all(client, jobs, total: int, rows: dict, estimates_dir: Path,
                  shipment: FmuShipment, run_key: str, digests: dict[str, str],
                  summary_rows, out: Path, *,
                  retries: int | None, progress: bool, echo, skipped: int,
                  where: str, in_flight: dict, run: str) -> tuple[int, bool]:
    """Submit the ``jobs`` a window at a time, record (and where the worker did not, write)
    each result as it arrives; return ``(failed, interrupted)``. ``in_flight`` holds the
    datasets submitted and not recorded, by task key; ``run``: the run's id (named in
    its hang reports); ``digests``: each dataset's :meth:`Dataset.digest`, by name, set
    as its job is made."""
    from distributed import as_completed

    from fmukf.io import write_csv

    threads = max(1, sum(client.nthreads().values()))
    skipped_note = f", {skipped} complete ones skipped" if skipped else ""
    echo(f"fleet: {total} dataset(s) to estimate{skipped_note}, on {where} with "
         f"{len(client.nthreads())} worker(s), {threads} thread(s)")
    link = dashboard_link(client, local=retries is not None)
    if link:
        echo(f"Dask dashboard: {link}")
    shipment.register(client)
    pending = iter(jobs)
    futures = as_completed()
    datasets = in_flight

    def submit() -> bool:
        item = next(pending, None)
        if item is None:
            return False
        dataset, job = item
        future = client.submit(estimate, job, key=f"fmukf-{dataset.name}-{uuid.uuid4().hex[:12]}",
                               pure=False)
        datasets[future.key] = dataset
        futures.add(future)
        return True

    for _ in range(threads * IN_FLIGHT_PER_THREAD):
        if not submit():
            break
    bar = DatasetProgress(total, threads, progress)
    failed = 0
    last_write = time.monotonic()
    try:
        for future in futures:
            dataset = datasets[future.key]
            try:
                outcome = future.result()
            except Exception as exc:  # noqa: BLE001 - the worker died, or the task broke
                outcome = _killed(dataset, exc, retries, client, run)
            future.release()
            with _sigint_deferred():   # a finished dataset: its file and its row, or neither
                path = None
                if outcome.status == "ok":
                    path = estimates_dir / dataset.output_name   # as the client names it
                    if not outcome.written:   # a worker that does not see this disk
                        write_csv(path, outcome.table)
                else:
                    failed += 1
                rows[dataset.name] = _row(dataset, outcome, path, run_key,
                                          digests[dataset.name])
                del datasets[future.key]
            submit()
            bar.update(outcome.status, futures.count())
            if time.monotonic() - last_write > SUMMARY_INTERVAL:
                fleet_summary.write_summary(out, summary_rows())
                last_write = time.monotonic()
    except KeyboardInterrupt:
        return failed, True
    finally:
        bar.close()
        try:
            client.unregister_worker_plugin(shipment.plugin_name)
        except Exception:  # noqa: BLE001 - a scheduler gone by now holds nothing
            pass
    return failed, False


def _remove_unrecorded(destination: Path, todo: Sequence[Dataset], in_flight: dict) -> None:
    """After the run (the cluster down): remove the estimates of the datasets still
    ``in_flight`` (submitted, no summary row: a worker may have written them before the
    client was interrupted) and the temporary files a killed worker left mid-write
    (``.<file name>.<random>.tmp``, :func:`fmukf.io.atomic_open`) for datasets of ``todo``."""
    names = {d.output_name for d in todo}
    for d in in_flight.values():
        (destination / d.output_name).unlink(missing_ok=True)
    try:
        entries = list(destination.iterdir())
    except OSError:
        return
    for path in entries:
        n = path.name
        if n.startswith(".") and n.endswith(".tmp") and n[1:-4].rsplit(".", 1)[0] in names:
            path.unlink(missing_ok=True)


@contextlib.contextmanager
def _sigint_deferred():
    """Hold a Ctrl-C (SIGINT) that arrives inside the block until its end (main thread
    only; elsewhere the block runs as it is)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    caught = []
    previous = signal.signal(signal.SIGINT, lambda signum, frame: caught.append(signum))
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)
    if caught and callable(previous):    # Python's default handler raises KeyboardInterrupt
        previous(signal.SIGINT, None)
    elif caught and previous == signal.SIG_DFL:
        raise KeyboardInterrupt
