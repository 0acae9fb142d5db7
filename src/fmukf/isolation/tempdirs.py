"""Temporary folders of one process: FMUs are extracted under ``$TMPDIR/fmukf-<pid>-<random>``.

The folder is made new with a random name and mode 0700 (:func:`tempfile.mkdtemp`),
never reused: a folder another user made beforehand under a name fmukf could choose
is never written into, so nobody else can place a library where fmukf loads one.
A process that ends normally removes its folder (each extraction is removed when
its archive is closed or collected, the folder itself at exit). One that dies by a
signal cannot: its supervisor removes the folder (:func:`remove_process_folder`),
and the first extraction of any later fmukf process removes the folders of
processes that no longer run (:func:`remove_stale_folders`). Only folders owned
by the current user, mode 0700, are touched.
"""

from __future__ import annotations

import atexit
import os
import re
import shutil
import stat
import tempfile
from pathlib import Path

PREFIX = "fmukf-"
_NAME = re.compile(re.escape(PREFIX) + r"(\d+)-[A-Za-z0-9_]+")

_made: dict[int, Path] = {}
_swept = False   # the stale folders were removed for this process (by the parent it forked from)


def _candidates() -> list[tuple[Path, int]]:
    """``(folder, pid)`` of the entries of the temp directory named like extraction folders
    (a temp directory holds many other entries: names are matched before paths are made)."""
    root = tempfile.gettempdir()
    try:
        names = os.listdir(root)
    except OSError:
        return []
    return [(Path(root, name), int(m.group(1))) for name in names
            if name.startswith(PREFIX) and (m := _NAME.fullmatch(name))]


def folders_of(pid: int) -> list[Path]:
    """The extraction folders of process ``pid`` that this user owns (usually one)."""
    return [p for p, owner in _candidates() if owner == pid and _private(p)]


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # someone else's process
        return True
    return True


def _private(path: Path) -> bool:
    """A real folder (not a link) of this user that only this user can enter."""
    try:
        st = path.lstat()
    except OSError:   # gone
        return False
    uid = getattr(os, "getuid", None)
    return (stat.S_ISDIR(st.st_mode) and (uid is None or st.st_uid == uid())
            and stat.S_IMODE(st.st_mode) & 0o077 == 0)


def remove_process_folder(pid: int) -> None:
    """Remove the extraction folders of process ``pid`` (a process that has ended)."""
    for folder in folders_of(pid):
        shutil.rmtree(folder, ignore_errors=True)


def remove_stale_folders() -> list[Path]:
    """Remove the extraction folders of this user's processes that no longer run."""
    removed = []
    for path, pid in _candidates():
        if pid != os.getpid() and _private(path) and not _alive(pid):
            shutil.rmtree(path, ignore_errors=True)
            removed.append(path)
    return removed


def swept_before_fork() -> None:
    """This process was forked right after its parent removed the stale folders: its first
    extraction need not look again (:func:`process_folder`)."""
    global _swept
    _swept = True


def process_folder() -> Path:
    """This process's extraction folder, made new (after removing stale ones) on first use."""
    pid = os.getpid()
    folder = _made.get(pid)
    if folder is None or not folder.is_dir():
        if not _made and not _swept:
            remove_stale_folders()
        folder = Path(tempfile.mkdtemp(prefix=f"{PREFIX}{pid}-"))
        atexit.register(shutil.rmtree, str(folder), True)
        _made[pid] = folder
    return folder
