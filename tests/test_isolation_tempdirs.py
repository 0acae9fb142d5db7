"""Extraction folders are private and new: a folder that another local user made under a
name fmukf could choose is never written into, read from or removed."""

from __future__ import annotations

import os
import stat
import subprocess
import sys
import textwrap

import pytest

SCRIPT = textwrap.dedent("""
    import os, sys
    from pathlib import Path
    from fmukf.isolation import tempdirs

    tmp = Path(sys.argv[1])
    planted = [tmp / f"fmukf-{os.getpid()}", tmp / f"fmukf-{os.getpid()}-planted"]
    for folder in planted:
        folder.mkdir()
        (folder / "theirs.so").write_text("another user's library")
        os.chmod(folder, 0o777)
        if os.getuid() == 0:
            os.chown(folder, 65534, 65534)
    mine = tempdirs.process_folder()
    print(mine)
    tempdirs.remove_process_folder(os.getpid())
    print(mine.exists(), *[(f / "theirs.so").exists() for f in planted])
""")


def test_a_folder_planted_under_the_pid_is_never_used_nor_removed(tmp_path):
    if os.getuid() != 0:
        pytest.skip("needs root, to make folders owned by a second user (nobody)")
    proc = subprocess.run([sys.executable, "-c", SCRIPT, str(tmp_path)], capture_output=True,
                          text=True, timeout=60, env=dict(os.environ, TMPDIR=str(tmp_path)))
    assert proc.returncode == 0, proc.stderr
    folder, removal = proc.stdout.splitlines()
    name = os.path.basename(folder)
    pid = name.split("-")[1]
    assert name.startswith(f"fmukf-{pid}-") and name != f"fmukf-{pid}-planted"
    assert removal == "False True True"   # ours removed, theirs untouched


def test_the_folder_is_new_private_and_removed_at_exit(tmp_path):
    script = ("import os, stat\nfrom fmukf.isolation import tempdirs\n"
              "f = tempdirs.process_folder()\nst = f.stat()\n"
              "print(f, oct(stat.S_IMODE(st.st_mode)), st.st_uid == os.getuid(), "
              "f == tempdirs.process_folder())\n")
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                          timeout=60, env=dict(os.environ, TMPDIR=str(tmp_path)))
    assert proc.returncode == 0, proc.stderr
    folder, mode, owned, same = proc.stdout.split()
    assert (mode, owned, same) == ("0o700", "True", "True")
    assert os.path.dirname(folder) == str(tmp_path)
    assert not os.path.exists(folder)   # removed at exit


def test_stale_folders_of_dead_processes_are_removed_but_not_others(tmp_path):
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                          capture_output=True, text=True).stdout.strip()
    stale = tmp_path / f"fmukf-{dead}-abc123"
    stale.mkdir(mode=0o700)
    shared = tmp_path / f"fmukf-{dead}-open"
    shared.mkdir()
    os.chmod(shared, 0o755)            # not private: not fmukf's
    proc = subprocess.run([sys.executable, "-c", "from fmukf.isolation import tempdirs\n"
                           "print(len(tempdirs.remove_stale_folders()))"], capture_output=True,
                          text=True, timeout=60, env=dict(os.environ, TMPDIR=str(tmp_path)))
    assert proc.returncode == 0, proc.stderr
    assert not stale.exists() and shared.exists()
    assert stat.S_IMODE(shared.stat().st_mode) == 0o755
