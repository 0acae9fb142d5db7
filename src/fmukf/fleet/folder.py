"""The output folder of a fleet run (``fmukf run FILTER.toml DATA... -o OUT_DIR``): made
or adopted with a marker file, refused without one.

A fleet run replaces ``summary.csv``, ``summary.parquet`` and ``estimates/<dataset>``
files in its folder, so it writes only into a folder that is provably its own: one
holding the marker file :data:`MARKER` (``.fmukf-fleet``, a regular file whose first line
is :data:`SIGNATURE`, then what made it), which the run writes when it makes the folder.

* ``OUT_DIR`` absent: made, the marker written first;
* an empty folder: adopted (it holds nothing to lose), the marker written first;
* a folder holding the marker: an earlier fleet run's folder, used (``--resume`` continues
  it);
* anything else (a file; a folder with other content and no marker, a fleet folder of an
  fmukf older than the marker included; a marker that is not a regular file or not
  fmukf's text) is refused with a one-line :class:`~fmukf.errors.DataError` before
  anything is written and before a cluster starts.
"""

from __future__ import annotations

import os
import stat
from pathlib import Path

from fmukf.errors import DataError

__all__ = ["MARKER", "SIGNATURE", "check_fleet_folder", "claim_fleet_folder", "marker_text"]

MARKER = ".fmukf-fleet"
"""The file that marks a folder as a fleet run's output folder."""
SIGNATURE = "fmukf fleet output folder"
"""The marker's first line."""


def marker_text() -> str:
    """What the marker file says."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        made_by = f"fmukf {version('fmukf')}"
    except PackageNotFoundError:   # run from a source tree
        made_by = "fmukf"
    return (f"{SIGNATURE}\n"
            f"Made by 'fmukf run FILTER.toml DATA... -o OUT_DIR' ({made_by}). Fleet "
            f"runs into this folder replace its summary.csv, summary.parquet and estimates/ "
            f"files; without this file fmukf refuses to write here.\n")


def _marked(folder: Path) -> bool:
    """Whether ``folder`` holds fmukf's marker (a regular file, not a link, of its text)."""
    path = folder / MARKER
    try:
        info = os.lstat(path)
    except FileNotFoundError:
        return False
    if not stat.S_ISREG(info.st_mode):
        raise DataError(f"-o {folder}: {path} is not a regular file, so the folder is not a "
                        f"fleet folder of fmukf; give a new or empty folder (nothing was "
                        f"written)")
    with open(path, "rb") as fh:
        first = fh.readline(len(SIGNATURE) + 2)
    if first.rstrip(b"\r\n") != SIGNATURE.encode():
        raise DataError(f"-o {folder}: {path} is not the marker fmukf writes (its first line "
                        f"is not {SIGNATURE!r}), so the folder is not a fleet folder of fmukf; "
                        f"give a new or empty folder (nothing was written)")
    return True


def check_fleet_folder(folder: str | os.PathLike, resume: bool = False) -> bool:
    """Refuse ``folder`` as a fleet's output unless it is absent, empty or marked
    (module docstring); return whether it is marked. Writes nothing."""
    folder = Path(folder)
    if not folder.exists():
        if not folder.parent.is_dir():
            raise DataError(f"cannot write {folder}: folder {folder.parent} does not exist")
        return False
    if not folder.is_dir():
        raise DataError(f"output {folder} is a file; a fleet writes into a folder")
    if _marked(folder):
        return True
    if any(folder.iterdir()):
        what = ("; --resume continues only a folder a fleet run of fmukf made" if resume
                else "")
        raise DataError(f"-o {folder}: the folder exists and is not a fleet folder of fmukf (it "
                        f"holds no {MARKER}); a fleet run replaces summary.csv and estimates/ "
                        f"in its folder, so give a new or empty folder{what} (nothing was "
                        f"written)")
    return False


def claim_fleet_folder(folder: str | os.PathLike, resume: bool = False) -> Path:
    """Make ``folder`` (or adopt an empty one) with its marker, or check its marker
    (:func:`check_fleet_folder`); return it."""
    from fmukf.io import atomic_write_text

    folder = Path(folder)
    if not check_fleet_folder(folder, resume):
        folder.mkdir(exist_ok=True)
        atomic_write_text(folder / MARKER, marker_text())
    return folder
