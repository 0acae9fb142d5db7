"""What a CSV cell may hold: one grammar of numbers for both of :mod:`fmukf.io`'s readers.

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

import re
from pathlib import Path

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
