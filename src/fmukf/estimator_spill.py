"""A smoothed streamed pass's store: the forward pass on private temporary files, read back
in chunks.

The fixed-interval smoother needs the whole forward pass before its first estimate, and
the estimates' table holds the smoothed columns beside the filter's, so a streamed
``fmukf run --smooth`` (:func:`fmukf.estimator_stream.run_file`) keeps the forward pass
here and writes the table only after the backward pass:

1. forward, chunk by chunk: each sample's posterior ``m_k``, ``P_k`` and the core's link
   into it (``m-_k``, ``P-_k``, ``G_k-1``, :mod:`fmukf.filters.smoother_record`) go to
   the *record* file (:meth:`SmoothSpill.add_record`), each chunk's finished columns (and
   its true states, for the smoothed RMSE) to the *table* file (:meth:`SmoothSpill.add_table`);
2. backward, chunk by chunk from the end (:meth:`SmoothSpill.backward`): the core's RTS
   pass (``fe_rts_backward``) over the record read back, the smoothed estimate carried
   from one chunk to the one before it; a link with a NaN gain (a segment's first
   sample, after a gap) starts the pass afresh, as a run per segment does. The smoothed
   means and sds go to the *smoothed* file;
3. forward again (:meth:`SmoothSpill.tables`): each chunk's columns with its smoothed ones.

The files are anonymous temporary files (:func:`tempfile.TemporaryFile`: mode 0600,
unlinked at once where the system allows, else named and removed on close) in the
process's private temporary folder (:func:`fmukf.isolation.tempdirs.process_folder`),
closed (and so removed) by :meth:`SmoothSpill.close`; they are read with ``pread`` a
chunk at a time, never mapped, so the process's memory holds a chunk of each, not the
record (``(3 n + 3 n^2) 8`` bytes a sample, 1008 for the crane's 6 states, and the
table's columns, 8 bytes each).
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Callable, Iterator

import numpy as np

from fmukf.filters.smoother_record import link_width
from fmukf.isolation import tempdirs

__all__ = ["SmoothSpill"]

_F8 = np.dtype(np.float64).itemsize


def _file():
    return tempfile.TemporaryFile(prefix=".fmukf-smooth-", suffix=".tmp",
                                  dir=tempdirs.process_folder())


def _write(fd: int, a: np.ndarray, offset: int) -> None:
    view = memoryview(np.ascontiguousarray(a, dtype=np.float64)).cast("B")
    while view:
        done = os.pwrite(fd, view, offset)
        view, offset = view[done:], offset + done


def _read(fd: int, shape: tuple[int, ...], offset: int) -> np.ndarray:
    out = np.empty(shape)
    view = memoryview(out).cast("B")
    while view:
        done = os.preadv(fd, [view], offset)
        if done <= 0:
            raise OSError(f"the smoother's temporary file ended early at byte {offset}")
        view, offset = view[done:], offset + done
    return out


class SmoothSpill:
    """The three files of one smoothed pass of an ``n``-state filter (module docstring)."""

    def __init__(self, n: int) -> None:
        self.n = n
        self.width = n + n * n + link_width(n)   # m_k, P_k, the link into k
        self.rows = 0
        self._chunks: list[tuple[int, int, int]] = []   # (first row, rows, table offset)
        self._names: list[str] | None = None
        self._table_end = 0
        self._files = []
        self._record, self._table, self._smoothed = (self._open() for _ in range(3))

    def _open(self) -> int:
        f = _file()
        self._files.append(f)
        return f.fileno()

    def close(self) -> None:
        """Close the files (which removes them)."""
        for f in self._files:
            f.close()
        self._files = []

    def __enter__(self) -> SmoothSpill:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def add_record(self, means: np.ndarray, covs: np.ndarray, links: np.ndarray) -> None:
        """The next samples' posteriors and links (rows as the core's record)."""
        K, n = means.shape
        rows = np.empty((K, self.width))
        rows[:, :n] = means
        rows[:, n:n + n * n] = covs.reshape(K, n * n)
        rows[:, n + n * n:] = links
        _write(self._record, rows, self.rows * self.width * _F8)
        self.rows += K

    def add_table(self, table: dict[str, np.ndarray]) -> None:
        """The next chunk's columns (float, equal lengths; the first chunk's names and order
        for every chunk)."""
        names = list(table)
        if self._names is None:
            self._names = names
        elif names != self._names:
            raise ValueError(f"a chunk has the columns {names}, the first {self._names}")
        block = np.column_stack([np.asarray(table[k], dtype=float) for k in names])
        first = self._chunks[-1][0] + self._chunks[-1][1] if self._chunks else 0
        self._chunks.append((first, block.shape[0], self._table_end))
        _write(self._table, block, self._table_end)
        self._table_end += block.size * _F8

    def backward(self, rts_backward: Callable, chunk_rows: int) -> None:
        """The backward pass over the record, ``chunk_rows`` samples at a time from the end
        (``rts_backward``: the kernel's ``fe_rts_backward``)."""
        n, nn, w = self.n, self.n * self.n, self.width
        ms, Ps = np.empty(n), np.empty((n, n))
        next_link = None
        hi = self.rows
        while hi > 0:
            lo = max(0, hi - chunk_rows)
            rows = _read(self._record, (hi - lo, w), lo * w * _F8)
            means = np.ascontiguousarray(rows[:, :n])
            covs = np.ascontiguousarray(rows[:, n:n + nn])
            links = np.ascontiguousarray(rows[:, n + nn:])
            sm, ssd = np.empty((hi - lo, n)), np.empty((hi - lo, n))
            rts_backward(means, covs, links, next_link, ms, Ps, sm, ssd, None)
            _write(self._smoothed, np.hstack([sm, ssd]), lo * 2 * n * _F8)
            next_link = links[0].copy()
            hi = lo

    def tables(self) -> Iterator[tuple[dict[str, np.ndarray], np.ndarray, np.ndarray]]:
        """Each chunk's columns as added, with its smoothed means and sds ``(rows, n)``."""
        n = self.n
        for first, rows, offset in self._chunks:
            block = _read(self._table, (rows, len(self._names)), offset)
            both = _read(self._smoothed, (rows, 2 * n), first * 2 * n * _F8)
            yield ({k: block[:, i] for i, k in enumerate(self._names)},
                   np.ascontiguousarray(both[:, :n]), np.ascontiguousarray(both[:, n:]))
