"""Checks an FMU path passes before any byte of it is read.

* The path must be a regular file (a ``.fmu`` archive) or a folder holding
  ``modelDescription.xml`` (an extracted FMU); a device such as ``/dev/zero``, a
  FIFO or a socket is refused at once (reading it would block or never end).
* Every ZIP member is checked from the archive's directory, before anything is
  inflated: members zipfile cannot read (encrypted, or compressed with a method other
  than stored, deflate, bzip2 or LZMA, e.g. Deflate64) are refused naming the member,
  and so is an archive beyond one of the limits below (a "zip bomb": a few MB that
  inflate to GiB). Python's :mod:`zipfile` never inflates a member beyond its
  declared size, so the directory's sizes bound the work.
* A corrupt archive (bad CRC, truncated data) becomes an :class:`FMUError` naming
  the FMU and the member.

The limits, each raised (or lowered) by an environment variable read at every
check, so a process can change it between two loads:

================================  ==========  ==============================================
variable                          default     bounds
================================  ==========  ==============================================
``FMUKF_MAX_EXTRACT_BYTES``       1 GiB       the uncompressed size of all members together
``FMUKF_MAX_EXTRACT_RATIO``       100         that size over the archive file's size, for
                                              archives inflating to more than 8 MiB
``FMUKF_MAX_DESCRIPTION_BYTES``   8 MiB       ``modelDescription.xml`` (reading it costs about
                                              1 s and 50 MB of memory per MiB)
================================  ==========  ==============================================

Sizes are whole numbers of bytes, optionally with a binary suffix (``K``, ``M``, ``G``,
``T`` or ``KiB`` ... ``TiB``: ``4G`` is 4 GiB); the ratio is a number (``inf``: no ratio
check). Real FMUs inflate about 3-fold (binaries 3x, XML 10-30x).
"""

from __future__ import annotations

import contextlib
import lzma
import math
import os
import re
import struct
import zipfile
import zlib
from collections.abc import Iterator
from pathlib import Path

from fmukf.errors import DataError, FMUError

MAX_EXTRACT_BYTES = 1 << 30
"""Default of ``FMUKF_MAX_EXTRACT_BYTES``: the largest uncompressed size of all the
members of an archive together (1 GiB)."""
MAX_EXTRACT_RATIO = 100.0
"""Default of ``FMUKF_MAX_EXTRACT_RATIO``: the largest ratio of that size to the
archive file's size, for an archive inflating to more than :data:`RATIO_FLOOR_BYTES`."""
RATIO_FLOOR_BYTES = 8 << 20
"""Archives inflating to at most 8 MiB are not ratio-checked (small XML files compress
very well, and so little costs nothing)."""
MAX_DESCRIPTION_BYTES = 8 << 20
"""Default of ``FMUKF_MAX_DESCRIPTION_BYTES``: the largest ``modelDescription.xml``
(8 MiB; FMPy's reading of it takes about 1 s and 50 MB of memory per MiB)."""

DESCRIPTION = "modelDescription.xml"
#: compression methods :mod:`zipfile` reads, by number (APPNOTE 4.4.5)
READABLE_METHODS = {zipfile.ZIP_STORED: "stored", zipfile.ZIP_DEFLATED: "deflate",
                    zipfile.ZIP_BZIP2: "bzip2", zipfile.ZIP_LZMA: "LZMA"}
_METHOD_NAMES = {1: "Shrink", 6: "Implode", 9: "Deflate64", 10: "PKWARE DCL Implode",
                 93: "Zstandard", 95: "XZ", 96: "JPEG", 97: "WavPack", 98: "PPMd", 99: "AES"}
_SUFFIXES = {"": 1, "b": 1, "k": 1 << 10, "kib": 1 << 10, "m": 1 << 20, "mib": 1 << 20,
             "g": 1 << 30, "gib": 1 << 30, "t": 1 << 40, "tib": 1 << 40}
_SIZE = re.compile(r"\s*([0-9]+)\s*([a-z]*)\s*", re.IGNORECASE | re.ASCII)


def _mib(n: int) -> str:
    """``n`` bytes in MiB (whole where exact, else to a tenth), below 1 MiB in bytes."""
    if n < 2**20:
        return f"{n} bytes"
    return f"{n >> 20} MiB" if n % 2**20 == 0 else f"{n / 2**20:.1f} MiB"


def size_limit(variable: str, default: int) -> int:
    """The byte limit in environment ``variable`` (``default`` where unset or empty)."""
    raw = os.environ.get(variable, "")
    if not raw.strip():
        return default
    m = _SIZE.fullmatch(raw)
    if m is None or m.group(2).lower() not in _SUFFIXES or int(m.group(1)) == 0:
        raise FMUError(f"{variable}={raw!r} is not a size (valid: a positive whole number of "
                       f"bytes, optionally with K, M, G or T for KiB, MiB, GiB, TiB, e.g. 4G)")
    return int(m.group(1)) * _SUFFIXES[m.group(2).lower()]


def ratio_limit(variable: str = "FMUKF_MAX_EXTRACT_RATIO",
                default: float = MAX_EXTRACT_RATIO) -> float:
    """The ratio limit in environment ``variable`` (``default`` where unset or empty)."""
    raw = os.environ.get(variable, "")
    if not raw.strip():
        return default
    try:
        value = float(raw)
    except ValueError:
        value = math.nan
    if not value >= 1 or "_" in raw or not raw.strip().isascii():
        raise FMUError(f"{variable}={raw!r} is not a ratio (valid: a number of at least 1, "
                       f"e.g. 500, or inf for no ratio check)")
    return value


def check_fmu_path(path: Path) -> Path:
    """``path`` if it is a regular file or an extracted FMU folder; :class:`FMUError` else."""
    from fmukf.io import check_input_file

    try:
        return check_input_file(path, "FMU", folder_marker=DESCRIPTION)
    except DataError as exc:
        raise FMUError(str(exc)) from None


def check_description_size(fmu: Path, size: int) -> None:
    """Raise :class:`FMUError` if a ``modelDescription.xml`` of ``size`` bytes is too big."""
    limit = size_limit("FMUKF_MAX_DESCRIPTION_BYTES", MAX_DESCRIPTION_BYTES)
    if size > limit:
        raise FMUError(f"{fmu}: {DESCRIPTION} is {_mib(size)} ({size} bytes), more than the "
                       f"limit of {_mib(limit)} ({limit} bytes); refusing to read it; set "
                       f"FMUKF_MAX_DESCRIPTION_BYTES to raise the limit")


def _readable(archive: Path, info: zipfile.ZipInfo) -> None:
    if info.flag_bits & 0x41:  # bit 0: encrypted, bit 6: strong encryption
        raise FMUError(f"{archive}: archive member {info.filename!r} is encrypted, which "
                       f"fmukf cannot read (valid: unencrypted members); re-zip the FMU "
                       f"without a password")
    if info.compress_type not in READABLE_METHODS:
        method = info.compress_type
        name = _METHOD_NAMES.get(method, "an unknown method")
        valid = ", ".join(READABLE_METHODS.values())
        raise FMUError(f"{archive}: archive member {info.filename!r} is compressed with "
                       f"{name} (method {method}), which fmukf cannot read (valid: {valid}; "
                       f"the FMI standard asks for deflate or stored); re-zip the FMU")


def check_members(archive: Path, zf: zipfile.ZipFile) -> None:
    """Raise :class:`FMUError` naming the first member zipfile cannot read or that takes the
    archive beyond a limit (see the module's notes), before anything is inflated."""
    cap = size_limit("FMUKF_MAX_EXTRACT_BYTES", MAX_EXTRACT_BYTES)
    ratio = ratio_limit()
    infos = zf.infolist()
    for info in infos:
        _readable(archive, info)
        if info.filename == DESCRIPTION:
            check_description_size(archive, info.file_size)
    total = sum(info.file_size for info in infos)
    if total > RATIO_FLOOR_BYTES:
        try:
            packed = max(archive.stat().st_size, 1)
        except OSError:
            packed = max(sum(i.compress_size for i in infos), 1)
        if total > ratio * packed:
            largest = max(infos, key=lambda i: i.file_size)
            raise FMUError(f"{archive}: the archive's {packed} bytes would inflate "
                           f"{total / packed:.0f}-fold to {_mib(total)}, beyond the limit of "
                           f"{ratio:g}x (largest member {largest.filename!r}: "
                           f"{_mib(largest.file_size)} from {largest.compress_size} bytes): a "
                           f"zip bomb or a damaged archive; refusing to extract it; set "
                           f"FMUKF_MAX_EXTRACT_RATIO to raise the limit")
    running = 0
    for info in infos:
        running += info.file_size
        if running > cap:
            raise FMUError(f"{archive}: archive member {info.filename!r} "
                           f"({_mib(info.file_size)}) takes what the archive inflates to "
                           f"({_mib(running)} with the members before it) beyond the limit "
                           f"of {_mib(cap)}: a zip bomb or a damaged archive; refusing to "
                           f"extract it; set FMUKF_MAX_EXTRACT_BYTES to raise the limit")


#: what :mod:`zipfile` raises for a damaged archive or member (a bad CRC, truncated data,
#: a directory entry whose offsets, sizes or UTF-8 name make no sense: a seek before the
#: file's start is an OSError)
ZIP_ERRORS = (zipfile.BadZipFile, EOFError, zlib.error, ValueError, OverflowError,
              struct.error, NotImplementedError, lzma.LZMAError, OSError)


@contextlib.contextmanager
def open_checked(archive: Path) -> Iterator[zipfile.ZipFile]:
    """``with open_checked(path) as zf``: the archive's :class:`zipfile.ZipFile` after
    :func:`check_members`; :class:`FMUError` for an archive zipfile cannot open or one
    beyond a limit (an ``OSError`` opening the file itself, e.g. no permission, passes as
    it is)."""
    with open(archive, "rb") as fh:
        try:
            zf = zipfile.ZipFile(fh)
        except ZIP_ERRORS as exc:
            raise corrupt(archive, exc) from exc
        with zf:
            check_members(archive, zf)
            yield zf


def corrupt(archive: Path, exc: Exception) -> FMUError:
    """An :class:`FMUError` for a damaged archive (bad CRC, truncated member)."""
    return FMUError(f"{archive}: the FMU archive is damaged ({' '.join(str(exc).split())}); "
                    f"rebuild or re-export the FMU")
