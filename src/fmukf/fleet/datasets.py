"""The DATA operands of a fleet run as named datasets.

An operand is a data file (CSV, or Parquet for ``.parquet`` / ``.pq``), a glob
pattern (``logs/*.csv``), a folder (its data files, not recursive) or a Parquet
dataset partitioned by a ``unit`` column (a folder of ``unit=<value>`` folders,
Hive style): one dataset per unit. A dataset is named by its file's stem or its
unit value, the text after ``unit=`` as it is on disk (percent escapes kept, so a name
is always a file name): unit values are names, never numbers, so ``unit=1`` and
``unit=01`` are two units, each folder read on its own (the Parquet files under it are
its rows). Two datasets of the same name are refused, and so are two whose names
differ only in case or Unicode normalization (``A`` and ``a``): the estimates files are
named after the datasets, and a case-insensitive file system (macOS, Windows) would
make them one file.
"""

from __future__ import annotations

import glob
import hashlib
import os
import unicodedata
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from fmukf.errors import DataError
from fmukf.io import PARQUET_SUFFIXES, check_input_file, is_parquet

__all__ = ["Dataset", "expand_inputs", "UNIT_COLUMN"]

UNIT_COLUMN = "unit"
"""The partition column of a Parquet fleet dataset (folders ``unit=<value>``)."""

DATA_SUFFIXES = (".csv", *PARQUET_SUFFIXES)


@dataclass(frozen=True)
class Dataset:
    """One dataset of a fleet: a file, or one unit of a partitioned Parquet dataset."""

    name: str
    source: str
    """How messages name it: the file's path, or ``<folder>[unit=<value>]``."""
    path: Path
    """The file, or the partitioned dataset's folder."""
    unit: str | None = None

    @property
    def parquet(self) -> bool:
        return self.unit is not None or is_parquet(self.path)

    @property
    def output_name(self) -> str:
        """The estimates file's name: the dataset name with the input's format."""
        return f"{self.name}{'.parquet' if self.parquet else '.csv'}"

    @property
    def unit_folder(self) -> Path | None:
        """The unit's ``unit=<value>`` folder, or None for a file."""
        return None if self.unit is None else self.path / f"{UNIT_COLUMN}={self.unit}"

    @property
    def where(self) -> str:
        """The file or the unit's folder, as messages name it."""
        return str(self.path if self.unit is None else self.unit_folder)

    def payload(self) -> bytes | dict[str, np.ndarray]:
        """What the worker gets: the file's bytes, or the unit's columns as floats."""
        if self.unit is None:
            return self.path.read_bytes()
        return _unit_columns(self.unit_folder, self.source)

    def digest(self, data: bytes | None = None) -> str:
        """The SHA-256 (hex) of the dataset's content: of the file's bytes (``data``: those
        bytes already read), as ``sha256sum`` prints it; for a unit, of every file under
        its folder, in sorted order, each as its path relative to the folder, its size and
        its bytes. What ``--resume`` compares to tell a changed dataset."""
        if self.unit is None:
            return hashlib.sha256(self.path.read_bytes() if data is None else data).hexdigest()
        return _folder_digest(self.unit_folder, self.source)


def _folder_digest(folder: Path, source: str) -> str:
    h = hashlib.sha256()
    try:
        for root, dirs, files in os.walk(folder, onerror=_raise):
            dirs.sort()
            for name in sorted(files):
                path = Path(root, name)
                with open(path, "rb") as fh:
                    size = os.fstat(fh.fileno()).st_size
                    h.update(path.relative_to(folder).as_posix().encode("utf-8",
                                                                        "surrogateescape"))
                    h.update(b"\0%d\0" % size)
                    while chunk := fh.read(1 << 20):
                        h.update(chunk)
    except OSError as exc:
        raise DataError(f"{source}: cannot read {exc.filename or folder} "
                        f"({exc.strerror or exc})") from None
    return h.hexdigest()


def _raise(exc: OSError) -> None:
    raise exc


def _has_magic(text: str) -> bool:
    return any(c in text for c in "*?[")


def _partition_units(folder: Path) -> list[str] | None:
    """The unit values of ``folder``'s ``unit=<value>`` folders, as text (None: none)."""
    prefix = f"{UNIT_COLUMN}="
    units = sorted(p.name[len(prefix):] for p in folder.iterdir()
                   if p.is_dir() and p.name.startswith(prefix))
    if "" in units:
        raise DataError(f"{folder / prefix}: a partition folder without a unit value; name "
                        f"it {prefix}<value>")
    return units or None


def _file_key(name: str) -> str:
    """``name`` as a case- and normalization-insensitive file system compares it (the
    canonical caseless form of Unicode, sec. 3.13)."""
    return unicodedata.normalize("NFD", unicodedata.normalize("NFD", name).casefold())


def _files_in(folder: Path) -> list[Path]:
    files = sorted(p for p in folder.iterdir()
                   if p.is_file() and p.suffix.lower() in DATA_SUFFIXES)
    if not files:
        raise DataError(f"data folder {folder} holds no data files ({', '.join(DATA_SUFFIXES)}) "
                        f"and no {UNIT_COLUMN}=<value> partitions")
    return files


def expand_inputs(operands: Iterable[str | os.PathLike]) -> list[Dataset]:
    """The datasets of ``operands``, in the order given (each folder or glob sorted)."""
    out: list[Dataset] = []
    for operand in operands:
        text = str(operand)
        path = Path(text)
        if path.is_dir():
            units = _partition_units(path)
            if units is not None:
                out += [Dataset(u, f"{path}[{UNIT_COLUMN}={u}]", path, u) for u in units]
            else:
                out += [Dataset(p.stem, str(p), p) for p in _files_in(path)]
        elif not path.exists() and _has_magic(text):
            matches = sorted(Path(m) for m in glob.glob(text))
            files = [m for m in matches if m.is_file()]
            if not files:
                raise DataError(f"no data file matches {text!r}")
            out += [Dataset(p.stem, str(p), p) for p in files]
        else:
            p = check_input_file(path, "data file")
            out.append(Dataset(p.stem, str(p), p))
    if not out:
        raise DataError("no datasets given")
    seen: dict[str, Dataset] = {}
    for d in out:
        other = seen.get(_file_key(d.name))
        if other is not None and other.name == d.name:
            raise DataError(f"two datasets are named {d.name!r}: {other.where} and "
                            f"{d.where}; the estimates file is named after the dataset, so "
                            f"rename one")
        if other is not None:
            raise DataError(f"two datasets are named {other.name!r} and {d.name!r}, "
                            f"different only in case or Unicode normalization: {other.where} "
                            f"and {d.where}; their estimates files would be one file on a "
                            f"case-insensitive file system (macOS, Windows), so rename one")
        seen[_file_key(d.name)] = d
    return out


def _unit_columns(folder: Path, source: str) -> dict[str, np.ndarray]:
    """The rows of one unit of a partitioned Parquet dataset: the Parquet files under its
    ``unit=<value>`` folder ``folder``, read on their own (no partitioning inferred, so no
    other unit's rows), a ``unit`` column dropped."""
    import pyarrow as pa
    import pyarrow.dataset as ds

    try:
        table = ds.dataset(folder, format="parquet").to_table()
    except (pa.ArrowException, OSError) as exc:
        raise DataError(f"{source}: not a readable Parquet dataset "
                        f"({' '.join(str(exc).split())})") from None
    out: dict[str, np.ndarray] = {}
    for name, column in zip(table.column_names, table.columns):
        if name == UNIT_COLUMN:
            continue
        kind = column.type
        if not (pa.types.is_floating(kind) or pa.types.is_integer(kind)
                or pa.types.is_null(kind)):
            raise DataError(f"{source}, column {name!r}: type {kind} is not a number")
        out[name] = column.cast(pa.float64()).to_numpy(zero_copy_only=False)
    return out
