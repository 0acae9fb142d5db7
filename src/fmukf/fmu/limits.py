"""Checks an FMU path passes before any byte of it is read.

* The path must be a regular file (a ``.fmu`` archive) or a folder holding
  ``modelDescription.xml`` (an extracted FMU); a device such as ``/dev/zero``, a
  FIFO or a socket is refused at once (reading it would block or never end).
* Every ZIP member is checked against size and compression-ratio limits from the
  archive's directory, before extraction: a "zip bomb" (a few MB that inflate to
  GiB) is refused naming the member. Python's :mod:`zipfile` never inflates a member
  beyond its declared size, so the directory's sizes bound the work.
* A corrupt archive (bad CRC, truncated data) becomes an :class:`FMUError` naming
  the FMU and the member.
"""

from __future__ import annotations

import zipfile
from pathlib import Path

from fmukf.errors import DataError, FMUError

MAX_MEMBER_BYTES = 1 << 30
"""Largest uncompressed size of one member (1 GiB)."""
MAX_TOTAL_BYTES = 2 << 30
"""Largest uncompressed size of the whole archive (2 GiB)."""
MAX_RATIO = 200.0
"""Largest compression ratio of a member bigger than :data:`RATIO_FLOOR_BYTES`
(binaries compress about 3x, XML 10-30x)."""
RATIO_FLOOR_BYTES = 16 << 20
"""Members below 16 MiB are not ratio-checked (small XML files compress very well)."""


def check_fmu_path(path: Path) -> Path:
    """``path`` if it is a regular file or an extracted FMU folder; :class:`FMUError` else."""
    from fmukf.io import check_input_file

    try:
        return check_input_file(path, "FMU", folder_marker="modelDescription.xml")
    except DataError as exc:
        raise FMUError(str(exc)) from None


def check_members(archive: Path, zf: zipfile.ZipFile) -> None:
    """Raise :class:`FMUError` naming the first member beyond the size or ratio limits."""
    total = 0
    for info in zf.infolist():
        size, packed = info.file_size, info.compress_size
        total += size
        if size > MAX_MEMBER_BYTES:
            raise FMUError(f"{archive}: archive member {info.filename!r} would inflate to "
                           f"{size / 2**20:.0f} MiB, more than the limit of "
                           f"{MAX_MEMBER_BYTES / 2**20:.0f} MiB per member; refusing to "
                           f"extract it")
        if size > RATIO_FLOOR_BYTES and size > MAX_RATIO * max(packed, 1):
            raise FMUError(f"{archive}: archive member {info.filename!r} would inflate "
                           f"{size / max(packed, 1):.0f}-fold ({packed} bytes to "
                           f"{size / 2**20:.0f} MiB), beyond the limit of {MAX_RATIO:g}x: "
                           f"a zip bomb or a damaged archive; refusing to extract it")
        if total > MAX_TOTAL_BYTES:
            raise FMUError(f"{archive}: the archive would inflate to more than "
                           f"{MAX_TOTAL_BYTES / 2**30:.0f} GiB (at member {info.filename!r}); "
                           f"refusing to extract it")


def corrupt(archive: Path, exc: Exception) -> FMUError:
    """An :class:`FMUError` for a damaged archive (bad CRC, truncated member)."""
    return FMUError(f"{archive}: the FMU archive is damaged ({' '.join(str(exc).split())}); "
                    f"rebuild or re-export the FMU")
