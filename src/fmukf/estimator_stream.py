"""The offline pass from a file into a file a chunk at a time: long logs in bounded memory.

:func:`run_file` (``Estimator.run_file``, what ``fmukf run`` does) checks the whole time
column first (its order, the gaps, the sample factor, as :meth:`Estimator.run
<fmukf.estimator.Estimator.run>` does before any integration), then reads the log
``chunk_rows`` rows at a time (:class:`fmukf.table_stream.TableChunks`), runs the filter
over each chunk with its state carried across (:class:`fmukf.filters.run.FilterPass`:
the same numbers as one run, bit for bit), computes each chunk's columns
(:meth:`EstimatorRun.to_table <fmukf.estimator_run.EstimatorRun.to_table>`) and writes
them at once (:class:`fmukf.table_stream.TableWriter`, atomically: an interrupted or
failed run leaves no output). What it keeps per sample is what the summary needs: the
time, NIS and its degrees of freedom, the log-likelihood increment and NEES (about 40
bytes a sample); the RMSE after settling is summed chunk by chunk. Reading runs a chunk
ahead of the filter and the estimates' columns and their writing a chunk behind it, each
on a thread of its own (Arrow parses and formats without holding the GIL), so on two cores
the filter's core runs while the files are read and written.

It streams a Parquet file and a CSV file Arrow reads in blocks (from
:data:`fmukf.io.ARROW_MIN_BYTES` on; ``stream`` forces either way). A ``smooth`` run
streams too where the compiled core records the forward pass (no estimated parameters):
the forward pass and its record go to private temporary files, the core's backward pass
runs over them a chunk at a time from the end and the table is written after it
(:mod:`fmukf.estimator_spill`); its numbers equal the one-piece run's bit for bit. A
fixed-lag run (``lag``), a smoothed run the core does not record and an isolated model
(which runs the pass in its worker) run in one piece (:meth:`Estimator.run
<fmukf.estimator.Estimator.run>`) and are written through the same writer.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from fmukf.columns import SD, SMOOTHED, SMOOTHED_SD, estimate_columns
from fmukf.errors import DataError
from fmukf.estimator_data import check_sample_time, table_arrays, true_states
from fmukf.estimator_gaps import filter_period, segments
from fmukf.estimator_run import EstimatorRun, figures, gated_names, path_line
from fmukf.filters.output_stds import output_stds
from fmukf.filters.run import FIRST_STEPS, FilterPass, FilterRun
from fmukf.filters.smoother import check_lag
from fmukf.io import check_time
from fmukf.isolation import breadcrumb
from fmukf.settling import settle_time as _settle_time
from fmukf.table_stream import TableChunks, TableWriter

__all__ = ["DEFAULT_CHUNK_ROWS", "StreamedRun", "run_file"]

DEFAULT_CHUNK_ROWS = 1 << 15
"""Data rows read, filtered and written at a time (about 5 MB of the estimates of a
6-state plant)."""


@dataclass(frozen=True, eq=False)
class StreamedRun:
    """The figures of a pass :func:`run_file` streamed (the estimates are in
    :attr:`output`): :meth:`summary` gives what :meth:`EstimatorRun.summary
    <fmukf.estimator_run.EstimatorRun.summary>` gives for the same run, with the RMSE
    summed chunk by chunk (equal to the one-piece figure to rounding) after the settling
    time the run was given."""

    output: Path
    algorithm: str
    path: str
    path_reason: str | None
    times: np.ndarray
    nis: np.ndarray
    nis_dof: np.ndarray
    log_likelihoods: np.ndarray
    gated: int
    gated_rows: str
    parameters: dict[str, tuple[float, float]]
    nees: np.ndarray | None
    nees_dof: int
    rmse: dict[str, float]
    settle_time: float
    settle_given: float | None = None
    rmse_smoothed: dict[str, float] = field(default_factory=dict)

    @property
    def log_likelihood(self) -> float:
        """Total log-likelihood of the measured data."""
        return float(np.sum(self.log_likelihoods))

    def path_line(self) -> str:
        """One line naming the path taken, and why where it is the Python path."""
        return path_line(self.path, self.path_reason)

    def summary(self, settle_time: float | None = None) -> dict[str, Any]:
        """The run's figures after settling (the settling time the run was given; another
        one raises ``ValueError``: the RMSE was summed after that one)."""
        if settle_time is not None and settle_time != self.settle_given:
            raise ValueError(f"this streamed run summed its RMSE after settle_time = "
                             f"{self.settle_given!r}; pass that (or nothing), or run again")
        return figures(self.algorithm, self.path, self.path_reason, self.times, self.nis,
                       self.nis_dof, self.log_likelihood, self.gated, self.gated_rows,
                       self.parameters, self.nees, self.nees_dof, self.rmse,
                       self.rmse_smoothed, self.settle_time)


def run_file(estimator, data: str | os.PathLike, output: str | os.PathLike, *,
             progress: bool = False, source: str | None = None, allow_gaps: bool = False,
             smooth: bool = False, lag: int | None = None, first: str = "update",
             settle_time: float | None = None, chunk_rows: int | None = None,
             stream: bool | None = None):
    """``estimator``'s offline pass from ``data`` into ``output`` (module docstring); the
    arguments as for :meth:`Estimator.run <fmukf.estimator.Estimator.run>`, ``settle_time``
    the one the summary is for. Returns a :class:`StreamedRun`, or the
    :class:`~fmukf.estimator_run.EstimatorRun` of a pass run in one piece."""
    from fmukf.models.isolated import IsolatedModel

    if first not in FIRST_STEPS:
        raise ValueError(f"first must be 'update' or 'predict', got {first!r}")
    check_lag(lag)
    chunk_rows = DEFAULT_CHUNK_ROWS if chunk_rows is None else int(chunk_rows)
    if chunk_rows < 1:
        raise ValueError(f"chunk_rows must be at least 1, got {chunk_rows!r}")
    source = str(data) if source is None else source
    reader = TableChunks(data)
    isolated = isinstance(getattr(estimator.model, "base", estimator.model), IsolatedModel)
    streams = reader.streams if stream is None else stream
    one_piece = not streams or lag is not None or isolated \
        or bool(smooth and estimator.parameter_names)
    if not one_piece:
        try:
            return _Pass(estimator, reader, source, allow_gaps, first, settle_time,
                         smooth).run(output, chunk_rows, progress)
        except _NoCoreRecord:   # the core does not record this filter: run in one piece
            pass
        finally:   # FMU work done, or failed: what follows is not timed
            breadcrumb.leave()
    from fmukf.io import read_csv, write_csv

    table = reader.table if reader.table is not None else read_csv(data)
    result = estimator.run(table, progress=progress, source=source, allow_gaps=allow_gaps,
                           smooth=smooth, lag=lag, first=first)
    if streams:
        with TableWriter(output) as writer:
            writer.write(result.to_table())
    else:
        write_csv(output, result.to_table())
    return result


class _NoCoreRecord(Exception):
    """A smoothed pass whose filter the compiled core does not record (raised before any
    row is filtered)."""


class _Pass:
    """One streamed pass: the checks of the whole time column, then the chunks."""

    def __init__(self, est, reader: TableChunks, source: str, allow_gaps: bool, first: str,
                 settle: float | None, smooth: bool = False):
        self.est, self.reader, self.source, self.first = est, reader, source, first
        self.smooth, self.spill, self._backward = smooth, None, None
        spec = self.spec = est.spec
        missing = [c for c in _columns(spec) if c not in reader.names]
        if missing:   # the message of a table without them
            table_arrays(spec, est.input_names, est.output_names,
                         {n: np.zeros(0) for n in reader.names}, source)
        time = check_time(reader.column(spec.time_column), source, spec.time_column)
        check_sample_time(spec, time, source)
        factor = spec.sample_factor
        if factor > time.shape[0]:
            raise DataError(f"{source}: sample_factor = {factor} (the spec's [filter] "
                            f"sample_factor) exceeds the data's {time.shape[0]} rows; the "
                            f"filter would use only the first row")
        t = self.t = time if factor == 1 else time[::factor].copy()   # the used rows' times
        del time
        self.starts = segments(spec, t, source, allow_gaps) + [t.shape[0]]
        self.period = filter_period(spec, t) if t.shape[0] > 1 else spec.filter_period
        self.before = 0.0
        if first == "predict":
            self.before = self.period
            if not self.before:
                raise DataError(f"{source}: first = 'predict' starts one filter period before "
                                f"the first row, but one row gives no period; set [filter] "
                                f"sample_time in {spec.source or 'the spec'}")
        self.settle_given = settle
        self.settle = _settle_time(t, settle)
        self.settled_from = float(t[0]) + self.settle
        self.plant = est.state_names[:len(est.state_names) - len(est.parameter_names)]

    def run(self, output, chunk_rows: int, progress: bool) -> StreamedRun:
        bar = None
        if progress:
            from tqdm.auto import tqdm

            bar = tqdm(total=self.t.shape[0], desc=f"{self.spec.algorithm} filter",
                       unit="sample", disable=None, leave=False)
        self._figures = _Figures(self.est.output_names, self.est.state_names)
        if self.smooth:
            from fmukf.estimator_spill import SmoothSpill

            self.spill = SmoothSpill(len(self.est.state_names))
        try:
            with TableWriter(output) as writer:
                with _Behind() as behind:
                    self._behind = behind
                    self._chunks(writer, chunk_rows, None if bar is None else bar.update)
                if self.spill is not None:
                    if bar is not None:
                        bar.close()
                        bar = None
                    self._smoothed(writer, chunk_rows)
        finally:
            if bar is not None:
                bar.close()
            if self.spill is not None:
                self.spill.close()
        f = self._figures
        return StreamedRun(Path(output), self.spec.algorithm, *f.path(), self.t,
                           *f.joined(), f.gated, f.gated_text(), f.parameters,
                           f.nees(), len(f.known), f.rmse(), self.settle, self.settle_given,
                           f.rmse(f.smooth_squares) if self.spill is not None else {})

    def _smoothed(self, writer: TableWriter, chunk_rows: int) -> None:
        """The backward pass over the spilled forward pass, then the table with the
        smoothed columns after the states' sds (as :meth:`FilterRun.to_table
        <fmukf.filters.run.FilterRun.to_table>` orders them)."""
        est, f = self.est, self._figures
        self.spill.backward(self._backward, chunk_rows)
        states, _ = estimate_columns(est.state_names, est.output_names, est.parameter_names)
        after_key = states[-1] + SD
        for table, sm, ssd in self.spill.tables():
            truth = {k[len(_TRUTH):]: table.pop(k) for k in list(table) if k.startswith(_TRUTH)}
            if truth:
                after = table["time"] >= self.settled_from
                for name, values in truth.items():
                    err = sm[after, est.state_names.index(name)] - values[after]
                    f.smooth_squares[name] = f.smooth_squares.get(name, 0.0) + float(
                        np.sum(err ** 2))
            ordered: dict[str, np.ndarray] = {}
            for key, values in table.items():
                ordered[key] = values
                if key == after_key:
                    for i, name in enumerate(states):
                        ordered[name + SMOOTHED] = sm[:, i]
                    for i, name in enumerate(states):
                        ordered[name + SMOOTHED_SD] = ssd[:, i]
            n = len(ordered["time"])
            piece = n if writer.parquet else WRITE_ROWS
            for a in range(0, n, piece):
                writer.write({k: v[a:a + piece] for k, v in ordered.items()})

    def _chunks(self, writer: TableWriter, chunk_rows: int,
                progress: Callable[[int], object] | None) -> None:
        est, f, factor = self.est, self._figures, self.spec.sample_factor
        segment, flow, last = -1, None, None
        for row0, columns in _ahead(self.reader.chunks(chunk_rows)):
            n = len(columns[self.spec.time_column])
            time, U, Y, R = table_arrays(self.spec, est.input_names, est.output_names, columns,
                                         self.source, row0=row0)
            lo, hi = -(-row0 // factor), -(-(row0 + n) // factor)   # used rows in the chunk
            while lo < hi:
                if lo == self.starts[segment + 1]:   # a filter starts here
                    if flow is not None:
                        f.segment_done(flow)
                    segment += 1
                    t0 = float(self.t[lo]) - self.before
                    flow = FilterPass(est.segment_filter(t0, last, self.period),
                                      first=self.first, progress=progress,
                                      keep_for_smoothing=self.smooth,
                                      fixed_interval=self.smooth)
                    if self.smooth and not flow.core_record:
                        flow.close()
                        raise _NoCoreRecord()
                    if self.smooth:
                        self._backward = flow.rts_backward
                stop = min(hi, self.starts[segment + 1])
                rows = np.arange(lo, stop) * factor   # the data rows used
                local = rows - row0
                last = flow.run(time[local], U[local], Y[local], None if R is None else R[local])
                if self.spill is not None:
                    self.spill.add_record(last.means, last.covs, flow.take_links())
                self._write(writer, last, columns, U[local], rows, local)
                lo = stop
        f.segment_done(flow)

    def _write(self, writer: TableWriter, part: FilterRun, columns, U, rows, local) -> None:
        est = self.est
        stds = output_stds(est.model, part, U)
        if est.parameter_names:
            from fmukf.models.parameters import physical_run

            part = physical_run(est.model, part)
        truth, known = true_states(columns, self.plant, est.parameter_names, local, self.source)
        run = EstimatorRun(part, est.state_names, est.output_names, rows, truth,
                           self.spec.algorithm, stds, known, est.parameter_names)

        def finish():   # NEES, the columns, the write: while the next chunk is filtered
            table = run.to_table()
            n = len(table["time"])
            piece = n if writer.parquet else WRITE_ROWS   # a Parquet row group per chunk
            if self.spill is not None:   # written after the backward pass (_smoothed)
                if run.truth is not None:
                    for i, name in enumerate(run.known):
                        table[_TRUTH + name] = run.truth[:, i]
                self.spill.add_table(table)
                n = 0
            for a in range(0, n, piece):   # a stop waits for one piece at most
                if self._behind.stopping.is_set():
                    return
                writer.write({k: v[a:a + piece] for k, v in table.items()})
            self._figures.add(run, self.settled_from)

        self._behind.submit(finish)


def _ahead(chunks: Iterator, depth: int = 2) -> Iterator:
    """``chunks`` read by a thread up to ``depth`` chunks ahead of their use (Arrow's parser
    runs without the GIL while the filter runs); the reader's failure is raised here."""
    import queue
    import threading

    items: queue.Queue = queue.Queue(maxsize=depth)
    stop = threading.Event()
    end = object()

    def read():
        try:
            for item in chunks:
                while not stop.is_set():
                    try:
                        items.put((item, None), timeout=0.1)
                        break
                    except queue.Full:
                        continue
                if stop.is_set():
                    return
            items.put((end, None))
        except BaseException as exc:   # noqa: BLE001 - handed to the consumer
            items.put((end, exc))

    thread = threading.Thread(target=read, name="fmukf-reader", daemon=True)
    thread.start()
    try:
        while True:
            item, exc = items.get()
            if exc is not None:
                raise exc
            if item is end:
                return
            yield item
    finally:
        stop.set()
        while thread.is_alive():   # let it see the stop (a full queue, or one block read)
            try:
                items.get_nowait()
            except queue.Empty:
                thread.join(0.05)


class _Behind:
    """Work on each filtered chunk (no FMU calls) done by one thread behind the filter, in
    order, at most :attr:`AHEAD` chunks behind; its first failure is raised at the next
    :meth:`submit` or at the end. On the way out after a failure (or Ctrl-C) the pending
    chunks are dropped and the running one is waited for."""

    AHEAD = 2

    def __enter__(self) -> _Behind:
        import threading
        from concurrent.futures import ThreadPoolExecutor

        self.stopping = threading.Event()
        self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="fmukf-writer")
        self._pending: list = []
        return self

    def submit(self, work: Callable[[], object]) -> None:
        while self._pending and (self._pending[0].done() or len(self._pending) >= self.AHEAD):
            self._pending.pop(0).result()   # raises the work's failure
        self._pending.append(self._pool.submit(work))

    def __exit__(self, kind, exc, tb) -> bool:
        if kind is None:
            try:
                for future in self._pending:
                    future.result()
            finally:
                self._pool.shutdown(wait=True)
            return False
        self.stopping.set()
        for future in self._pending:
            future.cancel()
        self._pool.shutdown(wait=True)
        return False


def _columns(spec) -> list[str]:
    """The data columns the spec names."""
    names = [spec.time_column] + [i.column for i in spec.inputs if i.column is not None]
    for o in spec.outputs:
        names += [c for c in (o.column, o.R_column) if c is not None]
    return names


_TRUTH = "\0truth:"
"""The prefix of a chunk's true-state columns in a smoothed pass's spilled table (for the
smoothed RMSE; not written)."""

WRITE_ROWS = 4096
"""Rows of CSV estimates written at a time by the thread behind the filter."""


class _Figures:
    """What a streamed pass keeps of each chunk for its summary."""

    def __init__(self, output_names, state_names):
        self.output_names, self.state_names = output_names, state_names
        self.pieces: list[tuple] = []
        self.nees_pieces: list[np.ndarray] = []
        self.known: tuple[str, ...] = ()
        self.gated, self.first_gated, self.more_gated = 0, [], False
        self.parameters: dict[str, tuple[float, float]] = {}
        self.squares: dict[str, float] = {}
        self.settled = 0
        self.paths: list[tuple[str, str | None]] = []
        self.smooth_squares: dict[str, float] = {}   # a smoothed pass's, state by state

    def add(self, run: EstimatorRun, settled_from: float) -> None:
        r = run.result
        self.pieces.append((r.nis, r.nis_dof.astype(np.int16), r.log_likelihoods))
        gated = r.gated
        self.gated += int(gated.sum())
        for k in r.gated_rows:
            if len(self.first_gated) == 5:
                self.more_gated = True
                break
            self.first_gated.append(f"{int(run.rows[k]) + 1} "
                                    f"({gated_names(self.output_names, gated[k])})")
        for name in run.parameter_names:
            j = self.state_names.index(name)
            self.parameters[name] = (float(r.means[-1, j]), float(r.stds[-1, j]))
        if run.truth is None:
            return
        self.known = run.known
        self.nees_pieces.append(run.nees)
        after = r.times >= settled_from
        self.settled += int(after.sum())
        for i, name in enumerate(run.known):
            j = self.state_names.index(name)
            err = r.means[after, j] - run.truth[after, i]
            self.squares[name] = self.squares.get(name, 0.0) + float(np.sum(err ** 2))

    def segment_done(self, flow: FilterPass) -> None:
        self.paths.append((flow.path, flow.path_reason))

    def path(self) -> tuple[str, str | None]:
        """As :func:`fmukf.estimator_gaps.concatenate` joins its segments' paths."""
        slow = [p for p in self.paths if p[0] == "python"] or [p for p in self.paths if p[1]]
        return slow[0] if slow else self.paths[0]

    def joined(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """NIS, dof and log-likelihood increments of every sample (the pieces let go)."""
        out = []
        for i in range(3):
            out.append(np.concatenate([p[i] for p in self.pieces]))
            self.pieces = [p[:i] + (None,) + p[i + 1:] for p in self.pieces]
        self.pieces = []
        return tuple(out)

    def gated_text(self) -> str:
        return ", ".join(self.first_gated) + (" ..." if self.more_gated else "")

    def nees(self) -> np.ndarray | None:
        out = np.concatenate(self.nees_pieces) if self.nees_pieces else None
        self.nees_pieces = []
        return out

    def rmse(self, squares: dict[str, float] | None = None) -> dict[str, float]:
        """The RMSE after settling from the sums of squares (the filter's by default)."""
        squares = self.squares if squares is None else squares
        if not self.settled:
            return {name: math.nan for name in self.known}
        return {name: math.sqrt(squares.get(name, 0.0) / self.settled) for name in self.known}
