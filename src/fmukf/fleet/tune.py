"""``fmukf tune FILTER.toml DATA... -o TUNED``: noise tuning over a fleet on Dask.

Shared (default): one ``Q`` / ``R`` for every dataset, maximizing the summed innovation
log-likelihood ``sum_d log p(y^d | theta)`` (the datasets independent given the noise)
with :func:`fmukf.tuning.search`. Each round of the search is one Dask task per
dataset: a scoring step's score and Fisher information (:func:`derivatives_task`, the
free entries + 1 filter runs, reduced to ``n`` numbers and an ``n x n`` matrix on the
worker) or the log-likelihoods of trial points (:func:`log_likelihood_task`), all
datasets' tasks submitted at once; each worker keeps
its Estimator and the dataset's prepared arrays across tasks, and the datasets are
sent to the cluster once. The sum is taken on the client in the datasets' order, so it
equals the serial sum (:class:`fmukf.tuning.SerialEvaluator`) term for term.

Per unit (``per_unit``): each dataset tuned on its own by :func:`fmukf.tune`, one task
per dataset, into a table (CSV): dataset, each tuned entry, log-likelihood before and
after, status and error. A dataset that cannot be tuned (bad data, an unidentifiable
entry) is a failed row; the others complete.

With ``progress`` (the command line, on a terminal) a bar shows the filter runs of the
shared search (:class:`~fmukf.fleet.progress.RunProgress`) or, per unit, the datasets
done / failed / running (:class:`~fmukf.fleet.progress.DatasetProgress`, as for
``fmukf run`` over a fleet).
"""

from __future__ import annotations

import csv
import threading
import uuid
from collections import OrderedDict
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from fmukf.fleet.cluster import DEFAULT_RETRIES, fleet_client
from fmukf.fleet.datasets import expand_inputs
from fmukf.fleet.deaths import GENERIC_DEATH, death_cause, watch
from fmukf.fleet.progress import DatasetProgress, RunProgress
from fmukf.fleet.task import FmuShipment, Job, _estimator, _read, call_limit, content_key, \
    fmu_bytes
from fmukf.messages import failure_line
from fmukf.tuning import Evaluation, Spelling, TuneEntry, TuneResult, checked_entries, \
    derivatives, evaluate, prepare, search

__all__ = ["tune_fleet", "tune_per_unit", "DaskEvaluator", "PerUnitResult"]

PREPARED_CACHE = 64
"""Datasets whose prepared arrays each worker thread keeps between evaluations."""

_local = threading.local()


def _prepared(job: Job, est):
    cache: OrderedDict = _local.__dict__.setdefault("prepared", OrderedDict())
    key = (job.spec_key, job.name)
    if key not in cache:
        while len(cache) >= PREPARED_CACHE:
            cache.popitem(last=False)
        cache[key] = prepare(est, _read(job), job.source, job.settle_time)
    cache.move_to_end(key)
    return cache[key]


def log_likelihood_task(job: Job, entries: tuple[TuneEntry, ...], thetas: list[list[float]],
                        gate: bool) -> list[Evaluation]:
    """One filter run over the job's dataset per vector of ``thetas`` (the Dask task)."""
    with watch(job):
        est = _estimator(job)
        prepared = _prepared(job, est)
        return [evaluate(est, prepared, entries, np.asarray(theta, dtype=float), gate)
                for theta in thetas]


def derivatives_task(job: Job, entries: tuple[TuneEntry, ...], theta: list[float],
                     moves: list[tuple[int, float, float]]) -> Evaluation:
    """The run at ``theta`` over the job's dataset with its score and Fisher information
    for ``moves`` (:func:`fmukf.tuning.derivatives`; the Dask task)."""
    with watch(job):
        est = _estimator(job)
        prepared = _prepared(job, est)
        return derivatives(est, prepared, entries, np.asarray(theta, dtype=float), moves)


def tune_task(job: Job, entries: list[str], max_evaluations: int,
              spelling: str = "tune") -> dict[str, Any]:
    """:func:`fmukf.tune` on the job's dataset alone: a row of the per-unit table."""
    from fmukf.tuning import tune

    row: dict[str, Any] = {"dataset": job.name}
    try:
        with watch(job):
            est = _estimator(job)
            res = tune(est, _read(job), entries, source=job.source,
                       max_evaluations=max_evaluations, spelling=spelling,
                       settle_time=job.settle_time)
    except Exception as exc:  # noqa: BLE001 - one dataset's failure, recorded
        return {**row, "status": "failed", "error": failure_line(exc)}
    return {**row, **res.after, "log_likelihood_before": res.log_likelihood_before,
            "log_likelihood_after": res.log_likelihood_after,
            "mean_nis_after": res.mean_nis_after, "status": "ok", "error": ""}


class DaskEvaluator:
    """The summed :class:`~fmukf.tuning.Evaluation` over the ``jobs``' datasets, their
    filter runs in parallel on ``client`` (the jobs scattered to the cluster once);
    ``progress`` counts the runs as each dataset's task of a round ends."""

    parallel = True

    def __init__(self, client, jobs: Sequence[Job], entries: tuple[TuneEntry, ...],
                 progress: RunProgress | None = None):
        self.client, self.entries = client, entries
        self.jobs = list(jobs)
        self.datasets = len(self.jobs)
        self.remote = client.scatter(self.jobs)
        self.runs = 0
        self.progress = progress
        self.settle_time: float | None = None   # the datasets' mean NIS after it (None: default)

    def __call__(self, thetas: Sequence[np.ndarray], gate: bool) -> list[Evaluation]:
        vectors = [[float(x) for x in theta] for theta in thetas]
        per_dataset = self._round(log_likelihood_task, len(thetas), vectors, gate)
        self.runs += len(thetas) * len(self.jobs)
        out = []
        for i in range(len(thetas)):
            total = per_dataset[0][i]
            for runs in per_dataset[1:]:
                total = total + runs[i]
            out.append(total)
        if self.progress is not None:
            self.progress.round_done([e.log_likelihood for e in out])
        return out

    def derivatives(self, theta: np.ndarray, moves: Sequence[tuple[int, float, float]]
                    ) -> Evaluation:
        """The summed :func:`fmukf.tuning.derivatives` over the datasets, one task each."""
        runs = len(moves) + 1
        per_dataset = self._round(derivatives_task, runs, [float(x) for x in theta],
                                  [(int(j), float(t), float(h)) for j, t, h in moves])
        self.runs += runs * len(self.jobs)
        total = per_dataset[0]
        for e in per_dataset[1:]:
            total = total + e
        if self.progress is not None:
            self.progress.round_done([total.log_likelihood])
        return total

    def _round(self, task, runs: int, *args) -> list:
        """``task(job, entries, *args)`` for every dataset at once, results in order."""
        from distributed import as_completed

        futures = [self.client.submit(task, job, self.entries, *args, pure=False)
                   for job in self.remote]
        index = {f.key: i for i, f in enumerate(futures)}
        per_dataset: list = [None] * len(futures)
        job = None
        try:
            for future in as_completed(futures):
                job = self.jobs[index[future.key]]
                per_dataset[index[future.key]] = future.result()
                if self.progress is not None:
                    self.progress.update(runs)
        except Exception as exc:  # a dataset's gated run failed, or a worker kept dying
            from fmukf.errors import DataError

            self.client.cancel(futures)
            raise DataError(_failure(exc, self.client, job)) from None
        return per_dataset


def _failure(exc: BaseException, client=None, job: Job | None = None) -> str:
    from distributed import KilledWorker

    if isinstance(exc, KilledWorker):
        cause = None if client is None or job is None else \
            death_cause(client, exc, job.run, job.name)
        return (f"a Dask worker running a filter for the tuning died repeatedly ("
                f"{cause or GENERIC_DEATH})")
    return failure_line(exc)


@dataclass
class _Fleet:
    jobs: list[Job]
    shipment: FmuShipment


def _fleet(spec_path: Path, spec, data: Sequence[str | Path],
           call_timeout: float | None, settle_time: float | None = None) -> _Fleet:
    datasets = expand_inputs(data)
    fmu = fmu_bytes(spec.fmu_path)
    spec_text = spec_path.read_text(encoding="utf-8")
    spec_key = content_key(spec_text, fmu)
    fmu_name = spec.fmu_path.name if spec.fmu_path.is_file() else f"{spec.fmu_path.name}.fmu"
    limit, run = call_limit(call_timeout, spec), uuid.uuid4().hex
    jobs = [Job(d.name, d.source, d.payload(), d.path.name, spec_text, str(spec_path),
                spec_key, fmu_name, settle_time=settle_time, call_timeout=limit, run=run)
            for d in datasets]
    return _Fleet(jobs, FmuShipment(spec_key, fmu_name, fmu))


def _on_cluster(fleet: _Fleet, work: Callable, *, client, workers, scheduler, retries):
    import contextlib

    with contextlib.ExitStack() as stack:
        if client is None:
            client = stack.enter_context(
                fleet_client(workers=workers, scheduler=scheduler, retries=retries))
        fleet.shipment.register(client)
        try:
            return work(client)
        finally:
            try:
                client.unregister_worker_plugin(fleet.shipment.plugin_name)
            except Exception:  # noqa: BLE001 - a scheduler gone by now holds nothing
                pass


def tune_fleet(spec_path: str | Path, data: Sequence[str | Path],
               tune: str | Sequence[str] | None = None, *, workers: int | None = None,
               scheduler: str | None = None, client=None, retries: int = DEFAULT_RETRIES,
               max_evaluations: int = 400, progress: bool = False,
               call_timeout: float | None = None,
               spelling: Spelling | str = "tune", settle_time: float | None = None) -> TuneResult:
    """One ``Q`` / ``R`` for every dataset of ``data``: the maximum of the summed
    log-likelihood (module docstring). ``client``: an open ``distributed.Client`` (else
    one on ``scheduler`` or a local cluster of ``workers`` processes); ``progress``: a
    bar of the filter runs; ``call_timeout``: as for :func:`fmukf.fleet.run_fleet`;
    ``spelling``: how messages name the entries' argument (as for :func:`fmukf.tune`);
    ``settle_time``: the mean NIS is over each dataset's samples after it
    (:mod:`fmukf.settling`)."""
    from fmukf.spec import FilterSpec

    spec_path = Path(spec_path)
    spec = FilterSpec.load(spec_path)
    entries = checked_entries(spec, tune, spelling)
    fleet = _fleet(spec_path, spec, data, call_timeout, settle_time)
    where = f"the {len(fleet.jobs)} datasets"

    def work(c):
        bar = RunProgress(len(fleet.jobs), progress)
        try:
            evaluator = DaskEvaluator(c, fleet.jobs, entries, bar)
            evaluator.settle_time = settle_time
            return search(spec, entries, evaluator, where, max_evaluations, spelling)
        finally:
            bar.close()

    return _on_cluster(fleet, work, client=client, workers=workers, scheduler=scheduler,
                       retries=retries)


@dataclass
class PerUnitResult:
    """The per-unit table's rows (one per dataset, in order) and its tuned entries."""

    rows: list[dict[str, Any]]
    entries: tuple[TuneEntry, ...]

    @property
    def failed(self) -> int:
        return sum(r["status"] != "ok" for r in self.rows)

    def columns(self) -> list[str]:
        return ["dataset", *map(str, self.entries), "log_likelihood_before",
                "log_likelihood_after", "mean_nis_after", "status", "error"]

    def write_csv(self, path: str | Path) -> Path:
        """The table as CSV, atomically (a failed row leaves its figures empty)."""
        from fmukf.io import atomic_open

        with atomic_open(path, "w", newline="") as fh:
            writer = csv.DictWriter(fh, self.columns(), restval="")
            writer.writeheader()
            for row in self.rows:
                writer.writerow({k: repr(v) if isinstance(v, float) else v
                                 for k, v in row.items()})
        return Path(path)


def tune_per_unit(spec_path: str | Path, data: Sequence[str | Path],
                  tune: str | Sequence[str] | None = None, *, workers: int | None = None,
                  scheduler: str | None = None, client=None, retries: int = DEFAULT_RETRIES,
                  max_evaluations: int = 400, progress: bool = False,
                  call_timeout: float | None = None,
                  spelling: Spelling | str = "tune",
                  settle_time: float | None = None) -> PerUnitResult:
    """Each dataset of ``data`` tuned on its own, in parallel (module docstring);
    ``progress``: a bar of the datasets; ``call_timeout``: as for
    :func:`fmukf.fleet.run_fleet`; ``spelling``: as for :func:`fmukf.tune`;
    ``settle_time``: as for :func:`tune_fleet`."""
    from fmukf.spec import FilterSpec

    spec_path = Path(spec_path)
    spec = FilterSpec.load(spec_path)
    entries = checked_entries(spec, tune, spelling)
    fleet = _fleet(spec_path, spec, data, call_timeout, settle_time)
    names = [str(e) for e in entries]
    option = spelling.option if isinstance(spelling, Spelling) else spelling

    def work(c):
        from distributed import as_completed

        futures = [c.submit(tune_task, job, names, max_evaluations, option, pure=False)
                   for job in fleet.jobs]
        index = {f.key: i for i, f in enumerate(futures)}
        rows: list = [None] * len(futures)
        bar = DatasetProgress(len(futures), max(1, sum(c.nthreads().values())), progress)
        try:
            for future in as_completed(futures):
                i = index[future.key]
                try:
                    rows[i] = future.result()
                except Exception as exc:  # noqa: BLE001 - the worker died: this row failed
                    job = fleet.jobs[i]
                    rows[i] = {"dataset": job.name, "status": "failed",
                               "error": f"{job.source}: {_failure(exc, c, job)}"}
                bar.update(rows[i]["status"], sum(r is None for r in rows))
        finally:
            bar.close()
        return rows

    rows = _on_cluster(fleet, work, client=client, workers=workers, scheduler=scheduler,
                       retries=retries)
    return PerUnitResult(rows, entries)
