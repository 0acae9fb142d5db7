"""The temporary files of atomic writes: names that say whose they are, and the removal of
those that dead processes left.

:func:`fmukf.io.atomic_open` writes ``<folder>/<name>`` through a temporary file in
the same folder, ``.<name>.fmukf-<machine>-<pid>-<random>.tmp``, moved into place
at the end. A process killed mid-write (SIGKILL, a crash, its supervisor's death)
leaves that file behind; its name tells who made it: ``<pid>`` the writing process,
``<machine>`` 8 hex digits of a hash of the host name and the process-id namespace
(a pid names one process on one machine only: another host sharing the folder, or
a container, has pids of its own), ``<random>`` what :func:`tempfile.mkstemp` adds.

:func:`remove_stale` removes the temporary files of processes that no longer run:
a supervisor calls it at once for the worker it saw die mid-write, and every write
calls it once per process and folder before it begins (:func:`remove_stale_once`),
so a later run removes what an earlier one left. It touches only regular files (not
links) owned by this user, in that one folder, named exactly so, with this
machine's tag; and it does nothing on a system without POSIX pids (there is no
safe liveness test there).
"""

from __future__ import annotations

import functools
import os
import re
import stat
from pathlib import Path

__all__ = ["prefix", "remove_stale", "remove_stale_once"]

_NAME = re.compile(r"\.(?P<name>.+)\.fmukf-(?P<tag>[0-9a-f]{8})-(?P<pid>\d+)-[a-z0-9_]+\.tmp")


@functools.cache
def machine_tag() -> str:
    """8 hex digits of the host name and the process-id namespace."""
    import hashlib
    import socket

    try:
        namespace = os.readlink("/proc/self/ns/pid")
    except (OSError, AttributeError):
        namespace = ""
    return hashlib.sha256(f"{socket.gethostname()}\0{namespace}".encode()).hexdigest()[:8]


def prefix(name: str) -> str:
    """The start of the name of this process's temporary file for the output ``name``
    (:func:`tempfile.mkstemp` adds the random part and the suffix ``.tmp``)."""
    return f".{name}.fmukf-{machine_tag()}-{os.getpid()}-"


def _alive(pid: int) -> bool:
    """Whether process ``pid`` runs (a zombie, dead but not yet reaped, does not)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except OSError:   # another user's process, or no way to tell
        return True
    try:
        with open(f"/proc/{pid}/stat", "rb") as fh:
            state = fh.read().rpartition(b")")[2].split()[0]
    except (OSError, IndexError):   # no /proc (macOS): kill(pid, 0) is the answer
        return True
    return state not in (b"Z", b"X")


def remove_stale(folder: str | os.PathLike, pid: int | None = None) -> list[Path]:
    """Remove the temporary files of atomic writes that died in ``folder``: those of
    process ``pid`` (one known to have ended, e.g. a supervisor's worker), else those of
    every process that no longer runs; see the module docstring for what is touched.
    Returns the files removed; never raises."""
    if os.name != "posix":
        return []
    removed: list[Path] = []
    try:
        entries = list(os.scandir(folder))
    except OSError:
        return removed
    tag, me, uid = machine_tag(), os.getpid(), os.getuid()
    for entry in entries:
        m = _NAME.fullmatch(entry.name)
        if m is None or m["tag"] != tag:
            continue
        owner = int(m["pid"])
        if owner == me or (owner != pid if pid is not None else _alive(owner)):
            continue
        try:
            st = entry.stat(follow_symlinks=False)
            if stat.S_ISREG(st.st_mode) and st.st_uid == uid:
                os.unlink(entry.path)
                removed.append(Path(entry.path))
        except OSError:
            pass
    return removed


_swept: set[tuple[int, str]] = set()


def remove_stale_once(folder: str | os.PathLike) -> None:
    """:func:`remove_stale` in ``folder``, the first time this process writes there."""
    key = (os.getpid(), os.path.realpath(folder))
    if key not in _swept:
        _swept.add(key)
        remove_stale(folder)
