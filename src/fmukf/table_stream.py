"""Tables read and written a chunk of rows at a time: long logs in bounded memory.

:class:`TableChunks` reads a CSV or Parquet file (the format by the name, as
:func:`fmukf.io.read_csv`) as consecutive chunks of rows, with the values, checks and
messages of :func:`~fmukf.io.read_csv` (data rows counted from the file's first):
Parquet through its row batches, a CSV file from :data:`~fmukf.io.ARROW_MIN_BYTES` on
through Arrow's block reader where :func:`fmukf.csv_readers.arrow_header` lets Arrow
parse it as it is (no comment or blank lines, only the bytes of numbers). Any other
CSV file is read whole by :func:`~fmukf.io.read_csv` and handed out in chunks; a file
that Arrow refuses mid-way is given to :func:`~fmukf.io.read_csv`, which names the
line and column of the mistake.

:class:`TableWriter` writes a table a chunk at a time into a file in the process's
private temporary folder and, when the table is complete, copies it into place as
:func:`fmukf.io.write_csv` writes (a temporary file in the destination's folder, moved
onto it): an exception, Ctrl-C or a killed process before that leaves the destination
and its folder as they were. Its CSV cells are formatted by Arrow's C++ writer in the
shortest form that reads back to the same float64 bit for bit (``0`` where
:func:`~fmukf.io.write_csv` writes ``0.0``, ``1e-7`` for ``1e-07``, ``0.00001`` for
``1e-05``; the same values), NaN as an empty cell; Parquet columns are float64 (NaN
stays NaN), one row group per chunk.
"""

from __future__ import annotations

import contextlib
import csv
import io as _io
import os
import shutil
from collections.abc import Iterable, Iterator, Mapping
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike

from fmukf import io
from fmukf.csv_readers import arrow_blocks, arrow_header, canonical_nan, float_column
from fmukf.errors import DataError

__all__ = ["TableChunks", "TableWriter"]

BLOCK_BYTES = 1 << 20
"""Bytes of a CSV file Arrow's block reader parses at a time (it reads a few blocks ahead,
so memory is a small multiple of it)."""


class TableChunks:
    """A table file read in chunks of rows (module docstring).

    :attr:`names`: the columns, in the file's order; :meth:`column` one whole column (the
    time column, checked before any chunk is filtered); :meth:`chunks` the rows.
    :attr:`streams` says whether the file is read piece by piece (else it was read whole).
    """

    def __init__(self, path: str | Path):
        self.path = path = Path(path)
        self._table: dict[str, np.ndarray] | None = None
        self._parquet = None
        self.streams = True
        if io.is_parquet(path):
            self._parquet, self.names = io.open_parquet(path, pre_buffer=False)
            return
        names = None
        if path.is_file() and path.stat().st_size >= io.ARROW_MIN_BYTES:
            names = arrow_header(path)
        if names is None:
            self._read_whole()
        else:
            self.names = names

    @property
    def table(self) -> dict[str, np.ndarray] | None:
        """The whole table where the file was read whole (not :attr:`streams`), else None."""
        return self._table

    def _read_whole(self) -> None:
        self._table = io.read_csv(self.path)
        self.names = list(self._table)
        self.streams = False

    def _refused(self, exc: BaseException) -> DataError:
        """The error of a file Arrow refused mid-way: :func:`fmukf.io.read_csv`'s."""
        io.read_csv(self.path)   # names the line and column of the mistake
        return DataError(f"{self.path}: cannot be read in chunks ({io._first_line(exc)})")

    def column(self, name: str) -> np.ndarray:
        """The whole column ``name`` as floats (NaN for empty cells and nulls)."""
        if self._table is not None:
            return self._table[name]
        if self._parquet is not None:
            table = self._parquet.read(columns=[name])
            return io.parquet_floats(self.path, name, table.column(0))
        import pyarrow as pa

        try:
            values = arrow_blocks(self.path, self.names, [name], whole=True).column(0)
        except (pa.ArrowInvalid, pa.ArrowNotImplementedError) as exc:
            raise self._refused(exc) from None
        if len(values) == 0:   # a header only: read_csv says what it says of that
            self._read_whole()
            return self._table[name]
        return canonical_nan(float_column(values))

    def chunks(self, rows: int) -> Iterator[tuple[int, dict[str, np.ndarray]]]:
        """``(row0, columns)`` for consecutive chunks of ``rows`` rows (the last one shorter),
        ``row0`` the index of the chunk's first data row."""
        if rows < 1:
            raise ValueError(f"chunks: rows must be at least 1, got {rows!r}")
        if self._table is not None:
            n = len(next(iter(self._table.values()))) if self._table else 0
            for a in range(0, n, rows):
                yield a, {k: v[a:a + rows] for k, v in self._table.items()}
            return
        yield from _rechunk(self._pieces(rows), self.names, rows)

    def _pieces(self, rows: int) -> Iterator[dict[str, np.ndarray]]:
        import pyarrow as pa

        if self._parquet is not None:
            row0 = 0
            for batch in self._parquet.iter_batches(batch_size=rows):
                yield {name: io.parquet_floats(self.path, name, batch.column(i), row0)
                       for i, name in enumerate(self.names)}
                row0 += batch.num_rows
            return
        reader = None
        while True:
            try:
                reader = reader or arrow_blocks(self.path, self.names, block_size=BLOCK_BYTES)
                batch = reader.read_next_batch()
            except StopIteration:
                return
            except (pa.ArrowInvalid, pa.ArrowNotImplementedError) as exc:
                raise self._refused(exc) from None
            yield {name: canonical_nan(float_column(batch.column(i)))
                   for i, name in enumerate(self.names)}


def _rechunk(pieces: Iterable[dict[str, np.ndarray]], names: list[str], rows: int
             ) -> Iterator[tuple[int, dict[str, np.ndarray]]]:
    """Pieces of any length as consecutive chunks of ``rows`` rows."""
    held: list[dict[str, np.ndarray]] = []
    have, row0 = 0, 0
    for piece in pieces:
        n = len(piece[names[0]])
        if n == 0:
            continue
        held.append(piece)
        have += n
        while have >= rows:
            joined = held[0] if len(held) == 1 else \
                {k: np.concatenate([h[k] for h in held]) for k in names}
            yield row0, {k: v[:rows] for k, v in joined.items()}
            row0, have = row0 + rows, have - rows
            held = [{k: v[rows:] for k, v in joined.items()}] if have else []
    if have:
        joined = held[0] if len(held) == 1 else \
            {k: np.concatenate([h[k] for h in held]) for k in names}
        yield row0, joined


class TableWriter:
    """A table written to ``path`` a chunk at a time, atomically (module docstring).

    Use as a context manager; :meth:`write` each chunk (the same column names every
    time). The chunks go to a file in this process's private temporary folder
    (:func:`fmukf.isolation.tempdirs.process_folder`, which a supervisor removes when its
    worker dies), so the destination's folder sees only the end of the write: when the
    ``with`` block ends without an exception, after at least one chunk, the file is
    copied into place through :func:`fmukf.io.atomic_file` (a temporary file in the
    destination's folder, moved onto ``path``), the write watch
    (:func:`fmukf.io.watch_writes`) told of that copy alone. Else the destination is
    left as it was.
    """

    def __init__(self, path: str | Path):
        self.path = Path(path)
        self.parquet = io.is_parquet(self.path)
        self.names: list[str] | None = None
        self.rows = 0
        self._spill: Path | None = None
        self._file = None
        self._writer = None

    def __enter__(self) -> TableWriter:
        import tempfile

        from fmukf.isolation import tempdirs

        io.output_folder(self.path)   # a bad destination fails before any chunk is made
        io.check_replaceable(self.path, "output")
        fd, spill = tempfile.mkstemp(prefix=".fmukf-stream-", suffix=".tmp",
                                     dir=tempdirs.process_folder())
        self._spill = Path(spill)
        self._file = os.fdopen(fd, "wb")
        return self

    def write(self, columns: Mapping[str, ArrayLike]) -> None:
        """Append the rows of ``columns`` (name -> 1-D values, as for
        :func:`~fmukf.io.write_csv`)."""
        import pyarrow as pa

        if self._file is None:
            raise RuntimeError("TableWriter.write outside its with block")
        arrays = io.checked_columns(self.path, columns)
        names = list(arrays)
        if self.names is None:
            self._start(names)
        elif names != self.names:
            raise DataError(f"cannot write {self.path}: a chunk has the columns {names}, "
                            f"the table {self.names}")
        if self.parquet:
            table = pa.table({n: pa.array(a, type=pa.float64()) for n, a in arrays.items()})
        else:
            table = pa.table({n: pa.array(a, type=pa.float64(), mask=np.isnan(a))
                              for n, a in arrays.items()})
        self._writer.write_table(table)
        self.rows += len(table)

    def _start(self, names: list[str]) -> None:
        import pyarrow as pa

        self.names = names
        schema = pa.schema([(n, pa.float64()) for n in names])
        if self.parquet:
            import pyarrow.parquet as pq

            self._writer = pq.ParquetWriter(self._file, schema)
            return
        import pyarrow.csv as pa_csv

        header = _io.StringIO()
        csv.writer(header, lineterminator="\n").writerow(names)
        self._file.write(header.getvalue().encode("utf-8"))
        self._writer = pa_csv.CSVWriter(self._file, schema,
                                        write_options=pa_csv.WriteOptions(include_header=False))

    def __exit__(self, kind, exc, tb) -> bool:
        writer, file, spill = self._writer, self._file, self._spill
        self._writer = self._file = None
        try:
            if writer is not None:
                if kind is None:
                    writer.close()
                else:
                    with contextlib.suppress(Exception):
                        writer.close()
            file.close()
            if kind is not None:
                return False
            if self.names is None:
                raise DataError(f"cannot write {self.path}: no columns given")
            with io.writing(self.path), open(spill, "rb") as src, \
                    io.atomic_file(self.path, "wb") as fh:
                shutil.copyfileobj(src, fh, 1 << 20)
            return False
        finally:
            spill.unlink(missing_ok=True)
