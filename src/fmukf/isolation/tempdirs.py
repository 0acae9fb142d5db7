"""Temporary folders of one process: FMUs are extracted under ``$TMPDIR/fmukf-<pid>``.

A process that ends normally removes its folder (each extraction is removed when
its archive is closed or collected, the folder itself at exit). One that dies by a
signal cannot: its supervisor removes the folder (:func:`remove_process_folder`),
and the first extraction of any later fmukf process removes the folders of
processes that no longer run (:func:`remove_stale_folders`). Only folders owned
by the current user are touched.
"""

from __future__ import annotations

import atexit
import os
import re
import shutil
import tempfile
from pathlib import Path

PREFIX = "fmukf-"
_NAME = re.compile(re.escape(PREFIX) + r"(\d+)")

_made: dict[int, Path] = {}


def folder_of(pid: int) -> Path:
    """The extraction folder of process ``pid`` (which may not exist)."""
    return Path(tempfile.gettempdir()) / f"{PREFIX}{pid}"


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # someone else's process
        return True
    return True


def _owned(path: Path) -> bool:
    try:
        return path.stat().st_uid == os.getuid()
    except (OSError, AttributeError):  # gone, or no uid on this platform
        return False


def remove_process_folder(pid: int) -> None:
    """Remove the extraction folder of process ``pid`` (a process that has ended)."""
    shutil.rmtree(folder_of(pid), ignore_errors=True)


def remove_stale_folders() -> list[Path]:
    """Remove the extraction folders of this user's processes that no longer run."""
    removed = []
    try:
        entries = list(Path(tempfile.gettempdir()).iterdir())
    except OSError:
        return removed
    for path in entries:
        m = _NAME.fullmatch(path.name)
        if m is None or not path.is_dir() or not _owned(path):
            continue
        pid = int(m.group(1))
        if pid != os.getpid() and not _alive(pid):
            shutil.rmtree(path, ignore_errors=True)
            removed.append(path)
    return removed


def process_folder() -> Path:
    """This process's extraction folder, made (after removing stale ones) on first use."""
    pid = os.getpid()
    folder = _made.get(pid)
    if folder is None or not folder.is_dir():
        if not _made:
            remove_stale_folders()
        folder = folder_of(pid)
        folder.mkdir(mode=0o700, exist_ok=True)
        if pid not in _made:
            atexit.register(shutil.rmtree, str(folder), True)
        _made[pid] = folder
    return folder
