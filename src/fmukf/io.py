"""Tables in and out (CSV and Parquet), and atomic file writes.

A table is an ordered ``dict`` from column name to a 1-D float array, all of the
same length. :func:`read_csv` and :func:`write_csv` choose the format by the file
name: ``.parquet`` / ``.pq`` is Apache Parquet (float64 columns; nulls read as NaN),
anything else CSV.

On disk a CSV table is a comma-separated file with one header row; cells are
numbers, and an empty cell or ``nan`` / ``+nan`` / ``-nan`` (any case) reads as NaN,
which the filters take as "not measured at this sample". Lines starting with ``#``
are comments. Numbers are written with 17 significant digits (the shortest repr that
round-trips), so a write followed by a read returns the same floats bit for bit. (Tables
written a chunk at a time, :mod:`fmukf.table_stream`, spell the same shortest digits as
Arrow does, ``0`` for ``0.0`` and ``1e-7`` for ``1e-07``: the same floats again.)

A number is what :data:`fmukf.csv_readers.NUMBER` matches, the same in both readers
(ASCII decimal numbers, ``inf``, the NaN words; no ``1_000``, no ``nan(123)``, no other
digits); a cell that is not one is a :class:`DataError` naming the file, line, column
and value.

CSV files from 2 MiB on (:data:`ARROW_MIN_BYTES`) are parsed by Apache Arrow's
multi-threaded C++ reader (``pyarrow.csv``): one dependency that also reads and
writes Parquet (it is the reference Parquet implementation), binary wheels for
Linux, macOS and Windows with no further dependencies, and numbers parsed straight
into float64 buffers (a 1e6-row, 4-column file of 70 MB in 0.84 s with 1.8x its
size in extra memory, against 7 s and 12x line by line; ``benchmarks/bench_io.py``),
where pandas needs pyarrow for Parquet anyway and polars would add a second
columnar runtime. Smaller files, and any file Arrow refuses or is not given (a bad
cell, a ragged row, a byte no number has), are read by the line-by-line reader, which
names the file, line and column of the first mistake. Arrow parses a file itself only
where :func:`fmukf.csv_readers.numbers_only` says its data lines hold nothing its float
parser would read otherwise than :data:`~fmukf.csv_readers.NUMBER`, so the two readers
give the same values and the same errors.

Every write goes to a temporary file in the destination's folder and is moved into
place with :func:`os.replace`, so a reader never sees a half-written file and a
failed write leaves the destination as it was (absent, or the previous version).
Folders of results (a report, the demo) are built the same way with
:func:`atomic_folder`.

A process killed mid-write cannot remove its temporary file: the file's name says
whose it is, and the next write into the folder removes those of processes that no
longer run (:mod:`fmukf.tempfiles`). A watch (:func:`watch_writes`, a supervised
worker's breadcrumb) is told which output is being written.
"""

from __future__ import annotations

import contextlib
import csv
import errno
import os
import shutil
import tempfile
import threading
from collections.abc import Iterable, Iterator, Mapping
from pathlib import Path
from typing import IO

import numpy as np
from numpy.typing import ArrayLike

from fmukf import tempfiles
from fmukf.csv_readers import float_column as _float_column
from fmukf.csv_readers import read_arrow as _read_csv_arrow
from fmukf.csv_readers import read_lines as _read_csv_lines
from fmukf.errors import DataError

__all__ = [
    "atomic_file",
    "atomic_folder",
    "atomic_open",
    "atomic_write_text",
    "check_input_file",
    "check_time",
    "check_output_not_input",
    "is_parquet",
    "output_folder",
    "read_csv",
    "require_columns",
    "watch_writes",
    "write_csv",
    "writing",
]

#: File name endings read and written as Parquet.
PARQUET_SUFFIXES = (".parquet", ".pq")


def is_parquet(path: str | os.PathLike) -> bool:
    """Whether ``path`` names a Parquet file (by its ending, any case)."""
    return Path(path).suffix.lower() in PARQUET_SUFFIXES


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


#: Permissions of files written here: what ``open(path, "w")`` would give.
FILE_MODE = 0o666 & ~_umask()
#: Permissions of folders written here: what ``os.mkdir`` would give.
FOLDER_MODE = 0o777 & ~_umask()


def output_folder(path: str | os.PathLike) -> Path:
    """The folder a file ``path`` goes into; :class:`DataError` unless it exists."""
    path = Path(path)
    folder = path.parent if str(path.parent) else Path(".")
    if not folder.is_dir():
        raise DataError(f"cannot write {path}: folder {folder} does not exist")
    return folder


def check_input_file(path: str | os.PathLike, what: str = "input file",
                     folder_marker: str | None = None) -> Path:
    """``path`` if it is a regular file (or, with ``folder_marker``, a folder holding that
    file); :class:`DataError` otherwise, decided from ``stat`` alone, before any read.

    A device (``/dev/zero``), a FIFO or a socket would make a reader block or read
    forever; they are refused at once.
    """
    import stat

    path = Path(path)
    try:
        mode = path.stat().st_mode
    except FileNotFoundError:
        raise DataError(f"{what} {path} does not exist") from None
    except OSError as exc:
        raise DataError(f"{what} {path} cannot be read: {exc.strerror or exc}") from None
    if stat.S_ISREG(mode):
        return path
    if stat.S_ISDIR(mode):
        if folder_marker is not None:
            if (path / folder_marker).is_file():
                return path
            raise DataError(f"{what} {path} is a folder without {folder_marker}, so not an "
                            f"extracted FMU; give the .fmu file or its extracted folder")
        raise DataError(f"{what} {path} is a folder; give a file")
    kind = ("a FIFO (named pipe)" if stat.S_ISFIFO(mode) else
            "a character device" if stat.S_ISCHR(mode) else
            "a block device" if stat.S_ISBLK(mode) else
            "a socket" if stat.S_ISSOCK(mode) else "not a regular file")
    raise DataError(f"{what} {path} is {kind}, not a regular file; refusing to read it")


def check_replaceable(path: str | os.PathLike, option: str = "-o", folder: bool = False) -> None:
    """Refuse an output ``path`` that exists and is not a regular file (``folder``: not a
    real folder): a symbolic link, a device, a FIFO or a socket is never replaced nor
    followed. :class:`DataError` before any write."""
    import stat

    path = Path(path)
    try:
        mode = os.lstat(path).st_mode
    except FileNotFoundError:
        return
    except OSError as exc:
        raise DataError(f"cannot write {option} {path}: {exc.strerror or exc}") from None
    if stat.S_ISDIR(mode) if folder else stat.S_ISREG(mode):
        return
    kind = ("a symbolic link" if stat.S_ISLNK(mode) else
            "a folder" if stat.S_ISDIR(mode) else
            "a character device" if stat.S_ISCHR(mode) else
            "a block device" if stat.S_ISBLK(mode) else
            "a FIFO (named pipe)" if stat.S_ISFIFO(mode) else
            "a socket" if stat.S_ISSOCK(mode) else "a regular file" if stat.S_ISREG(mode)
            else "not a regular file")
    wanted = "a new or fmukf's own folder" if folder else "a new file or a regular file"
    raise DataError(f"{option} {path} is {kind}; fmukf writes only {wanted}, never replacing "
                    f"or following anything else: give another name (nothing was written)")


def check_output_not_input(output: str | os.PathLike, inputs: Iterable[str | os.PathLike],
                           option: str = "-o") -> None:
    """Refuse an output that is one of the inputs (same path, hard link or symlink) or, for
    an output folder, one that holds an input; raise :class:`DataError` before any write."""
    out = Path(output)
    out_resolved = out.resolve()
    for item in inputs:
        if item is None:
            continue
        src = Path(item)
        if not src.exists():
            continue
        same = out.exists() and os.path.samefile(out, src)
        inside = out.is_dir() and out_resolved in src.resolve().parents
        if same or out_resolved == src.resolve() or inside:
            how = ("holds the input" if inside else
                   "is a symbolic link to the input" if out.is_symlink() else
                   "is the input" if out_resolved == src.resolve() else
                   "is a hard link to the input")
            raise DataError(f"{option} {out} {how} {src}; writing there would destroy it. "
                            f"Choose another output name (nothing was written)")


@contextlib.contextmanager
def atomic_open(path: str | os.PathLike, mode: str = "w", **kwargs) -> Iterator[IO]:
    """Open a temporary file next to ``path``; move it onto ``path`` on success.

    If the ``with`` body raises, the temporary file is removed and ``path`` is left
    untouched. ``mode`` is ``"w"`` (text, UTF-8 unless ``encoding`` is given) or
    ``"wb"``.
    """
    with writing(Path(path)):
        yield from _atomic_open(path, mode, **kwargs)


def atomic_file(path: str | os.PathLike, mode: str = "w", **kwargs):
    """:func:`atomic_open` for a file written in pieces between other work: the write watch
    (:func:`watch_writes`) is told of it only around each piece, by :func:`writing`."""
    return contextlib.contextmanager(_atomic_open)(path, mode, **kwargs)


def _atomic_open(path: str | os.PathLike, mode: str, **kwargs) -> Iterator[IO]:
    if mode not in ("w", "wb"):
        raise ValueError(f"atomic_open mode must be 'w' or 'wb', got {mode!r}")
    path = Path(path)
    folder = output_folder(path)
    check_replaceable(path, "output")
    if mode == "w":
        kwargs.setdefault("encoding", "utf-8")
        kwargs.setdefault("newline", "")
    tempfiles.remove_stale_once(folder)
    fd, tmp = tempfile.mkstemp(prefix=tempfiles.prefix(path.name), suffix=".tmp", dir=folder)
    try:
        os.chmod(tmp, FILE_MODE)
        with os.fdopen(fd, mode, **kwargs) as fh:
            yield fh
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
        if _write_watch is not None:
            _write_watch.written()
    except BaseException as exc:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        if isinstance(exc, OSError) and exc.errno in _FULL:
            raise DataError(f"cannot write {path}: {exc.strerror} (nothing was written; "
                            f"{path.name} is as it was)") from None
        raise


_FULL = {errno.ENOSPC, errno.EFBIG, getattr(errno, "EDQUOT", errno.ENOSPC)}
"""Errors of a write that ran out of room: disk full, file-size limit, quota."""

_write_watch = None
_writes = threading.local()


def watch_writes(watch) -> None:
    """Tell ``watch`` (None: nobody) which output this process writes:
    ``watch.writing(path)``, a context manager, encloses each write of a file from its
    first formatted byte until it is in place (or given up), and ``watch.written()``
    follows the :func:`os.replace` that put it in place. A supervised worker's breadcrumb
    watches (:mod:`fmukf.isolation.breadcrumb`): a death mid-write is named as such."""
    global _write_watch
    _write_watch = watch


@contextlib.contextmanager
def writing(path: Path) -> Iterator[None]:
    """The write of ``path`` (once, where writes of the same file are nested), for the watch
    of :func:`watch_writes`."""
    watch, previous = _write_watch, getattr(_writes, "path", None)
    if watch is None or previous == path:
        yield
        return
    _writes.path = path
    try:
        with watch.writing(path):
            yield
    finally:
        _writes.path = previous


FOLDER_MARKER = ".fmukf-folder"
"""The file that proves a folder is a result fmukf wrote (a report, a demo): only such a
folder, or an empty one, is replaced."""


def _is_fmukf_folder(path: Path) -> bool:
    marker = path / FOLDER_MARKER
    try:
        import stat

        if not stat.S_ISREG(os.lstat(marker).st_mode):
            return False
        with open(marker, encoding="utf-8", errors="replace") as fh:
            return fh.readline().startswith("fmukf ")
    except OSError:
        return False


@contextlib.contextmanager
def atomic_folder(path: str | os.PathLike, what: str = "result folder") -> Iterator[Path]:
    """Build a folder under a temporary name beside ``path``; move it onto ``path`` on success.

    ``path`` may be absent, empty, or a previous result of fmukf, recognized by its file
    :data:`FOLDER_MARKER` (written into every folder made here); anything else (a
    user's folder, a link, the current folder or one holding it) raises
    :class:`DataError` before anything is written, so no unrelated folder is replaced.
    If the ``with`` body raises, the temporary folder is removed and ``path`` is left as
    it was.
    """
    path = Path(path)
    kind = what.removesuffix(" folder")
    check_replaceable(path, what, folder=True)
    if path.exists():
        here = Path.cwd().resolve()
        if path.resolve() == here or path.resolve() in here.parents:
            raise DataError(f"{what} {path} is the current folder or holds it; give a new "
                            f"folder name (nothing was written)")
        if any(path.iterdir()) and not _is_fmukf_folder(path):
            raise DataError(f"{what} {path} exists and does not hold a previous {kind} (no "
                            f"{FOLDER_MARKER} of fmukf); choose a new or empty folder")
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}.tmp-", dir=path.parent))
    try:
        os.chmod(tmp, FOLDER_MODE)
        (tmp / FOLDER_MARKER).write_text(f"fmukf {kind}: a folder fmukf wrote and may "
                                         f"replace as a whole\n", encoding="utf-8")
        yield tmp
        _replace_folder(tmp, path)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def _replace_folder(tmp: Path, path: Path) -> None:
    if not path.exists():
        os.replace(tmp, path)
        return
    old = Path(tempfile.mkdtemp(prefix=f".{path.name}.old-", dir=path.parent))
    os.replace(path, old / "previous")
    try:
        os.replace(tmp, path)
    except BaseException:
        os.replace(old / "previous", path)
        raise
    finally:
        shutil.rmtree(old, ignore_errors=True)


def atomic_write_text(path: str | os.PathLike, text: str) -> Path:
    """Write ``text`` (UTF-8) to ``path`` atomically; return the path."""
    with atomic_open(path, "w") as fh:
        fh.write(text)
    return Path(path)


def _format_column(values: np.ndarray) -> list[str]:
    cells = list(map(repr, values.tolist()))  # shortest round-trip repr of each float
    for i in np.flatnonzero(np.isnan(values)).tolist():
        cells[i] = ""
    return cells


def checked_columns(path: Path, columns: Mapping[str, ArrayLike]) -> dict[str, np.ndarray]:
    """``columns`` as 1-D float arrays of one length, for writing to ``path``; else the
    :class:`DataError` :func:`write_csv` raises."""
    if not columns:
        raise DataError(f"cannot write {path}: no columns given")
    arrays: dict[str, np.ndarray] = {}
    for name, values in columns.items():
        if not isinstance(name, str) or not name:
            raise DataError(f"cannot write {path}: column names must be non-empty strings, "
                            f"got {name!r}")
        try:
            arr = np.asarray(values, dtype=float)
        except (TypeError, ValueError) as exc:
            raise DataError(f"cannot write {path}: column {name!r} is not numeric "
                            f"({exc})") from None
        if arr.ndim != 1:
            raise DataError(f"cannot write {path}: column {name!r} must be 1-D, "
                            f"got shape {arr.shape}")
        arrays[name] = arr
    lengths = {name: a.shape[0] for name, a in arrays.items()}
    if len(set(lengths.values())) > 1:
        listing = ", ".join(f"{n!r}: {k}" for n, k in lengths.items())
        raise DataError(f"cannot write {path}: columns have different lengths ({listing})")
    return arrays


def write_csv(path: str | os.PathLike, columns: Mapping[str, ArrayLike]) -> Path:
    """Write named columns of equal length to ``path`` as CSV (Parquet for
    ``.parquet`` / ``.pq``), atomically.

    Raises :class:`DataError` for an empty mapping, a column that is not 1-D
    numeric, or columns of different lengths (naming them). NaN is written as an
    empty cell (CSV) or stays NaN (Parquet).
    """
    path = Path(path)
    arrays = checked_columns(path, columns)
    with writing(path):   # formatting the cells is part of the write
        if is_parquet(path):
            _write_parquet(path, arrays)
            return path
        cells = [_format_column(a) for a in arrays.values()]
        with atomic_open(path, "w") as fh:
            writer = csv.writer(fh, lineterminator="\n")
            writer.writerow(list(arrays))
            writer.writerows(zip(*cells))
    return path


def read_csv(path: str | os.PathLike) -> dict[str, np.ndarray]:
    """Read a CSV file with one header row (a Parquet file for ``.parquet`` / ``.pq``)
    into ordered float columns.

    Raises :class:`DataError` naming the file (and line and column where there is
    one) for a missing or empty file, an empty or duplicate header name, a row
    with the wrong number of cells, or a cell that is not a number.
    """
    path = Path(path)
    if is_parquet(path):
        return _read_parquet(path)
    if not path.is_file():
        raise DataError(f"CSV file {path} does not exist")
    if path.stat().st_size >= ARROW_MIN_BYTES:
        table = _read_csv_arrow(path)
        if table is not None:
            return table
    return _read_csv_lines(path, path.read_bytes())


#: CSV files from this size on go through Arrow; smaller ones are read line by line
#: sooner than pyarrow is imported (about 0.2 s).
ARROW_MIN_BYTES = 1 << 21


def _write_parquet(path: Path, arrays: Mapping[str, np.ndarray]) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq

    table = pa.table({name: pa.array(a, type=pa.float64()) for name, a in arrays.items()})
    with atomic_open(path, "wb") as fh:
        pq.write_table(table, fh)


def _read_parquet(path: Path) -> dict[str, np.ndarray]:
    """Read a Parquet file's columns as floats (nulls as NaN), with CSV-like checks."""
    import pyarrow as pa

    file, names = open_parquet(path)
    try:
        table = file.read()
    except (pa.ArrowException, OSError, UnicodeDecodeError) as exc:  # names not UTF-8
        raise DataError(f"{path} is not a readable Parquet file ({_first_line(exc)})") from None
    return {name: parquet_floats(path, name, column) for name, column in
            zip(names, table.columns)}


def open_parquet(path: Path, pre_buffer: bool = True):
    """``(pyarrow.parquet.ParquetFile, column names)`` of a Parquet file whose columns all
    have names, each once; else :class:`DataError`. ``pre_buffer=False`` for a file read
    in batches: Arrow's pre-buffering keeps what it read until the file is closed."""
    if not path.is_file():
        raise DataError(f"Parquet file {path} does not exist")
    import pyarrow as pa
    import pyarrow.parquet as pq

    try:
        file = pq.ParquetFile(path, pre_buffer=pre_buffer)
        names = file.schema_arrow.names
    except (pa.ArrowException, OSError, UnicodeDecodeError) as exc:  # names not UTF-8
        raise DataError(f"{path} is not a readable Parquet file ({_first_line(exc)})") from None
    if not names:
        raise DataError(f"Parquet file {path} is empty (expected named numeric columns)")
    seen: set[str] = set()
    for i, name in enumerate(names):
        if not name.strip():
            raise DataError(f"{path}: column {i + 1} has an empty name (every column needs "
                            f"a name)")
        if name in seen:
            raise DataError(f"{path}: column {name!r} appears more than once")
        seen.add(name)
    return file, names


def parquet_floats(path: Path, name: str, column, row0: int = 0) -> np.ndarray:
    """A Parquet column (or a piece of one whose first row is data row ``row0 + 1``) as a
    float array, nulls as NaN; :class:`DataError` for a column that is not numeric or an
    integer float64 does not hold."""
    import pyarrow as pa

    kind = column.type
    if not (pa.types.is_floating(kind) or pa.types.is_integer(kind) or pa.types.is_null(kind)):
        raise DataError(f"{path}, column {name!r}: type {kind} is not a number (use "
                        f"float or integer columns; a null or NaN reads as 'not "
                        f"measured')")
    if pa.types.is_integer(kind):  # float64 holds every integer up to 2^53 only
        _check_exact(path, name, column, row0)
    try:
        return _float_column(column.cast(pa.float64()))
    except pa.ArrowException as exc:
        raise DataError(f"{path}, column {name!r}: cannot read {kind} as float64 "
                        f"({_first_line(exc)})") from None


def _check_exact(path: Path, name: str, column, row0: int = 0) -> None:
    """Raise :class:`DataError` naming the first integer float64 may not hold (beyond 2^53)."""
    import pyarrow as pa
    import pyarrow.compute as pc

    kind, limit = column.type, 1 << 53
    if kind.bit_width <= 53:
        return
    beyond = pc.greater(column, pa.scalar(limit, kind))
    if pa.types.is_signed_integer(kind):
        beyond = pc.or_(beyond, pc.less(column, pa.scalar(-limit, kind)))
    row = pc.index(beyond, True).as_py()
    if row >= 0:
        raise DataError(f"{path}, column {name!r}: integer {column[row].as_py()} in data row "
                        f"{row + 1} is beyond +-2^53 = {limit}, where float64 (what fmukf "
                        f"computes in) no longer holds every integer; store the column as "
                        f"float64, or in coarser units (seconds, not nanoseconds)")


def _first_line(exc: BaseException) -> str:
    return (str(exc).strip().splitlines() or [type(exc).__name__])[0]


def require_columns(data: Mapping[str, np.ndarray], names: Iterable[str],
                    source: str = "data") -> None:
    """Raise :class:`DataError` listing the ``names`` missing from ``data``."""
    missing = [n for n in names if n not in data]
    if missing:
        have = ", ".join(repr(n) for n in data) or "none"
        raise DataError(f"{source} lacks column(s) {', '.join(repr(n) for n in missing)} "
                        f"(columns present: {have})")


def check_time(time: ArrayLike, source: str = "data", column: str = "time") -> np.ndarray:
    """Return ``time`` as a float array; raise :class:`DataError` unless finite and increasing.

    The message names the first offending row (1-based, counting data rows).
    """
    t = np.asarray(time, dtype=float)
    if t.ndim != 1 or t.shape[0] == 0:
        raise DataError(f"{source}: column {column!r} must be a non-empty 1-D sequence")
    bad = np.flatnonzero(~np.isfinite(t))
    if bad.size:
        raise DataError(f"{source}: column {column!r} has a non-finite value {float(t[bad[0]])} "
                        f"in data row {bad[0] + 1}")
    steps = np.diff(t)
    bad = np.flatnonzero(steps <= 0)
    if bad.size:
        k = bad[0]
        raise DataError(f"{source}: column {column!r} must be strictly increasing, but data "
                        f"row {k + 2} has {float(t[k + 1])!r} after {float(t[k])!r} in row {k + 1}")
    return t
