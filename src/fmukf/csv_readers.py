"""The two CSV readers of :func:`fmukf.io.read_csv`, and the one grammar of numbers they share.

:func:`read_lines` reads any file line by line (Python's :mod:`csv` and :class:`float`)
and names the file, line and column of the first mistake; :func:`read_arrow` parses a
file with Apache Arrow's multi-threaded reader, or returns ``None`` where the
line-by-line reader must read it (:func:`fmukf.io.read_csv` gives it files from 2 MiB on).

A cell is a number if :data:`NUMBER` matches it whole: ASCII decimal digits with an
optional sign, decimal point and exponent (``1``, ``-2.5``, ``.5``, ``1.``, ``6.02e23``,
``1E-05``), ``inf`` or ``infinity`` with an optional sign, or a NaN word (``nan``,
``+nan``, ``-nan``) or nothing, which read as NaN ("not measured"); any case, with spaces
or tabs around it, and at most :data:`MAX_CELL_CHARS` characters. Its value is Python's
:class:`float` of it (every NaN the one ``float('nan')`` is). Nothing else: no
underscores (``1_000``), no other digits (Arabic-Indic, full-width), no ``nan(123)``, no
other white space (no-break space, form feed), though :class:`float` takes all of those.

The line-by-line reader checks every cell against :data:`NUMBER`. Arrow's float parser,
which reads files from 2 MiB on, takes more than :data:`NUMBER` (``nan(123)``); it is
given a file only where :func:`numbers_only` finds nothing in its data lines but the
bytes of numbers (digits, ``+-.eE``, the letters of ``nan``, ``inf`` and ``infinity``,
space, tab), separators and line ends, and no cell over :data:`MAX_CELL_CHARS`: over
those bytes it takes exactly :data:`NUMBER`, and any other file goes to the line-by-line
reader, so both give the same values and the same errors.
"""

from __future__ import annotations

import csv
import io
import itertools
import re
from collections.abc import Iterable, Iterator
from pathlib import Path

import numpy as np

from fmukf.errors import DataError

#: What a CSV cell may hold (:func:`re.fullmatch`): a decimal number in ASCII digits,
#: ``inf`` / ``infinity`` or a NaN word (any case, optional sign), or nothing (NaN),
#: with spaces or tabs around it.
NUMBER = re.compile(r"[ \t]*(?:[+-]?(?:(?:[0-9]+(?:\.[0-9]*)?|\.[0-9]+)(?:[eE][+-]?[0-9]+)?"
                    r"|inf|infinity|nan))?[ \t]*", re.IGNORECASE | re.ASCII)
#: The cells that read as NaN (after spaces and tabs are stripped, any case).
NAN_WORDS = frozenset({"", "nan", "+nan", "-nan"})
#: The longest CSV cell, in characters (Python's :mod:`csv` default field limit).
MAX_CELL_CHARS = 131072
#: What a valid cell is, as the error messages say it.
VALID = ("a decimal number in ASCII digits such as 1.5, -2e-3 or 1E+05, or inf / -inf; an "
         "empty cell or 'nan' for 'not measured'")


def bad_cell(path: Path, line: int, column: str, text: str) -> DataError:
    """The :class:`DataError` for a cell :data:`NUMBER` does not match."""
    if len(text) > MAX_CELL_CHARS:
        return DataError(f"{path}, line {line}, column {column!r}: a cell of {len(text)} "
                         f"characters ({text[:20]!r}...), more than the {MAX_CELL_CHARS} a "
                         f"cell may have (valid: {VALID})")
    shown = repr(text) if len(text) <= 80 else f"{text[:60]!r}... ({len(text)} characters)"
    return DataError(f"{path}, line {line}, column {column!r}: {shown} is not a number "
                     f"(valid: {VALID})")


def parse_cell(text: str) -> float:
    """The value of a cell :data:`NUMBER` matched."""
    word = text.strip(" \t")
    return float("nan") if word.lower() in NAN_WORDS else float(word)


_CELL_BYTES = bytes(ord("x") if chr(b) in "0123456789+-.eEnNaAiIfFtTyY \t" else
                    ord(",") if chr(b) in ",\r\n" else ord("!") for b in range(256))
"""A byte table: ``x`` for a byte of a number, ``,`` for a separator or line end, ``!``
for any other byte."""
_LONG_CELL = b"x" * (MAX_CELL_CHARS + 1)


def numbers_only(data: bytes, run: int = 0) -> int | None:
    """``None`` unless ``data`` (data lines, or a piece of them after ``run`` bytes of a
    cell) holds only bytes of numbers, separators and line ends, and no cell longer than
    :data:`MAX_CELL_CHARS`; else the length of the cell ``data`` ends in, so far (the
    ``run`` of the next piece)."""
    mapped = data.translate(_CELL_BYTES)
    if b"!" in mapped:
        return None
    first = mapped.find(b",")
    if first < 0:
        return run + len(mapped) if run + len(mapped) <= MAX_CELL_CHARS else None
    if run + first > MAX_CELL_CHARS or _LONG_CELL in mapped:
        return None
    return len(mapped) - 1 - mapped.rfind(b",")


def _data_lines(fh: Iterable[str]) -> Iterator[tuple[int, str]]:
    for lineno, line in enumerate(fh, start=1):
        stripped = line.strip()
        if stripped and not stripped.startswith("#"):
            yield lineno, line


def read_lines(path: Path, data: bytes) -> dict[str, np.ndarray]:
    """The line-by-line reader: Python's :mod:`csv` and :class:`float`, with messages."""
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise DataError(f"{path} is not a UTF-8 text file ({exc})") from None
    lines = list(_data_lines(io.StringIO(text, newline=None)))
    if not lines:
        raise DataError(f"CSV file {path} is empty (expected a header row of column names)")
    linenos = [n for n, _ in lines]
    reader = csv.reader(line for _, line in lines)
    rows = []
    try:
        for row in reader:
            rows.append(row)
    except csv.Error as exc:  # a field beyond csv's limit (MAX_CELL_CHARS unless changed)
        what = (f"a cell longer than {csv.field_size_limit()} characters" if "field limit" in
                str(exc) else f"not CSV ({exc})")
        raise DataError(f"{path}, line {linenos[reader.line_num - 1]}: {what} (valid: "
                        f"{VALID})") from None
    header = [h.strip() for h in rows[0]]
    header_line = linenos[0]
    for i, name in enumerate(header):
        if not name:
            raise DataError(f"{path}, line {header_line}: header cell {i + 1} is empty "
                            f"(every column needs a name)")
    seen: set[str] = set()
    for name in header:
        if name in seen:
            raise DataError(f"{path}, line {header_line}: column {name!r} appears more than "
                            f"once in the header")
        seen.add(name)
    body = rows[1:]
    for row, lineno in zip(body, linenos[1:]):
        if len(row) != len(header):
            raise DataError(f"{path}, line {lineno}: {len(row)} cells, but the header has "
                            f"{len(header)} columns")
    match = NUMBER.fullmatch
    if not all(len(cell) <= MAX_CELL_CHARS and match(cell)
               for cell in itertools.chain.from_iterable(body)):
        for row, lineno in zip(body, linenos[1:]):
            for c, cell in enumerate(row):
                if len(cell) > MAX_CELL_CHARS or not match(cell):
                    raise bad_cell(path, lineno, header[c], cell)
    try:  # fast path: every cell a number numpy reads as float() does
        data = np.array(body, dtype=float).reshape(len(body), len(header))
    except ValueError:  # empty cells
        data = np.array([[parse_cell(cell) for cell in row] for row in body],
                        dtype=float).reshape(len(body), len(header))
    return {name: canonical_nan(data[:, c].copy()) for c, name in enumerate(header)}


def canonical_nan(values: np.ndarray) -> np.ndarray:
    """``values`` with every NaN the one ``float('nan')`` is (``-nan`` has its sign bit)."""
    np.copyto(values, np.nan, where=np.isnan(values))
    return values


_BOM = b"\xef\xbb\xbf"
_BLANK_LINE = re.compile(rb"\n[ \t\f\v]+\r?\n")
"""A line of white space only, which the fast reader removes before parsing."""
_NAN_CELLS = sorted({"".join(w) for word in NAN_WORDS
                     for w in itertools.product(*({c, c.upper()} for c in word))})
"""Every spelling of :data:`NAN_WORDS` in any case: Arrow's null values."""
_CHUNK = 1 << 22


def _scan(path: Path) -> bool | None:
    """One pass over the file in chunks: ``None`` where it may hold a comment, a leading
    empty line or a blank line with white space (Arrow skips only empty lines, and not
    before the header); else whether its data lines are :func:`numbers_only`."""
    numbers, run, in_header = True, 0, True
    with open(path, "rb") as fh:
        head = fh.read(len(_BOM))
        pending = head if head != _BOM else b""
        tail = b"\n" + pending
        while True:
            chunk = fh.read(_CHUNK)
            buf = tail + chunk
            if b"#" in buf or _BLANK_LINE.search(buf) or buf.startswith((b"\n\n", b"\n\r\n")):
                return None
            body, pending = pending + chunk, b""
            if in_header and b"\n" in body:
                in_header, body = False, body[body.index(b"\n") + 1:]
            if numbers and not in_header:
                run = numbers_only(body, run)
                numbers = run is not None
            if not chunk:
                last = buf.rsplit(b"\n", 1)[-1]
                return None if last and not last.strip() else numbers
            tail = buf[buf.rfind(b"\n"):] if b"\n" in buf else buf
            tail = tail if tail.startswith(b"\n") else b"\n" + tail


def arrow_header(path: Path) -> list[str] | None:
    """The column names of a CSV file that Arrow's block reader may parse as it is (no
    comment or blank lines, only the bytes of numbers in its data lines, a header of
    distinct names: :func:`arrow_blocks`), else ``None``: the file is for
    :func:`fmukf.io.read_csv`, which reads it or names what is wrong."""
    if _scan(path) is not True:
        return None
    with open(path, "rb") as fh:
        header_line = fh.readline().removeprefix(_BOM)
    try:
        header = next(csv.reader([header_line.decode("utf-8")]))
    except (UnicodeDecodeError, StopIteration, csv.Error):
        return None
    names = [h.strip() for h in header]
    if not names or not all(names) or len(set(names)) != len(names):
        return None
    return names


def arrow_blocks(path: Path, names: list[str], include: list[str] | None = None,
                 block_size: int = _CHUNK, whole: bool = False):
    """Arrow's streaming reader (record batches of about ``block_size`` bytes of the file)
    over a file :func:`arrow_header` accepted with the header ``names``; its columns are
    the positions of ``include`` (default all) in ``names``, as strings. ``whole``: the
    table read at once by Arrow's threads instead (for a few columns of a big file)."""
    import pyarrow as pa
    import pyarrow.csv as pa_csv

    keys = [str(i) for i in range(len(names))]
    wanted = keys if include is None else [str(names.index(n)) for n in include]
    return (pa_csv.read_csv if whole else pa_csv.open_csv)(
        str(path),
        read_options=pa_csv.ReadOptions(column_names=keys, skip_rows=1, block_size=block_size),
        parse_options=pa_csv.ParseOptions(newlines_in_values=False),
        convert_options=pa_csv.ConvertOptions(
            column_types={k: pa.float64() for k in keys}, null_values=_NAN_CELLS,
            quoted_strings_can_be_null=True, include_columns=wanted))


def read_arrow(path: Path) -> dict[str, np.ndarray] | None:
    """The table parsed by Arrow, or ``None`` where it needs the line-by-line reader.

    The file streams through Arrow's block reader; one with comment or blank lines is
    first read whole and filtered.
    """
    import pyarrow as pa
    import pyarrow.csv as pa_csv

    numbers = _scan(path)
    if numbers is None:
        data = path.read_bytes().removeprefix(_BOM)
        if data.count(b"\r") != data.count(b"\r\n"):
            return None  # a lone CR ends a line there too: not one to filter by b"\n"
        data = b"\n".join(line for line in data.split(b"\n")
                          if line.strip() and not line.lstrip().startswith(b"#"))
        header_line, _, body = data.partition(b"\n")
        if numbers_only(body) is None:
            return None
        source = pa.py_buffer(data)
    elif not numbers:
        return None  # the line-by-line reader takes or names what Arrow must not parse
    else:
        with open(path, "rb") as fh:
            header_line = fh.readline().removeprefix(_BOM)
        source = str(path)
    try:
        header = next(csv.reader([header_line.decode("utf-8")]))
    except (UnicodeDecodeError, StopIteration, csv.Error):
        return None
    names = [h.strip() for h in header]
    if not names or not all(names) or len(set(names)) != len(names):
        return None  # the line-by-line reader says what is wrong
    keys = [str(i) for i in range(len(names))]
    try:
        table = pa_csv.read_csv(
            source,
            read_options=pa_csv.ReadOptions(column_names=keys, skip_rows=1),
            parse_options=pa_csv.ParseOptions(newlines_in_values=False),
            convert_options=pa_csv.ConvertOptions(
                column_types={k: pa.float64() for k in keys}, null_values=_NAN_CELLS,
                quoted_strings_can_be_null=True))
    except (pa.ArrowInvalid, pa.ArrowNotImplementedError):
        return None
    if table.num_rows == 0:
        return None  # a header-only file: the line-by-line reader, as before
    columns = table.columns
    del table
    out: dict[str, np.ndarray] = {}
    for i, name in enumerate(names):  # release each Arrow column once converted
        out[name], columns[i] = canonical_nan(float_column(columns[i])), None
    return out


def float_column(column) -> np.ndarray:
    """A float64 Arrow column (or array, a record batch's) as a writable numpy array, nulls
    as NaN."""
    values = column.to_numpy(zero_copy_only=False)  # Arrow writes NaN for the nulls
    return values if values.flags.writeable else values.copy()
