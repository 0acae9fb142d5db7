"""A fleet worker keeps the shipped FMU in its private extraction folder: a file another
local user placed at a path computed from the spec and the FMU is never loaded, the FMU
is readable by this user only, and the folder goes with the worker process."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap

SCRIPT = textwrap.dedent("""
    import os, stat, sys
    from pathlib import Path
    from fmukf.fleet.task import _store_fmu, content_key

    tmp = Path(sys.argv[1])
    key = content_key("spec text", b"fmu bytes")
    planted = tmp / f"fmukf-fleet-{os.getuid()}-{key}"
    planted.mkdir()
    (planted / "crane.fmu").write_bytes(b"their library")
    path = _store_fmu(key, "crane.fmu", b"fmu bytes")
    again = _store_fmu(key, "crane.fmu", b"fmu bytes")
    modes = [oct(stat.S_IMODE(p.stat().st_mode)) for p in (path.parent, path.parent.parent)]
    print(path == again, path.read_bytes().decode(), *modes, planted in path.parents)
""")


def test_the_worker_store_is_private_and_ignores_a_planted_fmu(tmp_path):
    proc = subprocess.run([sys.executable, "-c", SCRIPT, str(tmp_path)], capture_output=True,
                          text=True, timeout=60, env=dict(os.environ, TMPDIR=str(tmp_path)))
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.split() == ["True", "fmu", "bytes", "0o700", "0o700", "False"]
    # the planted folder is untouched, the worker's own store is gone with its process
    from fmukf.fleet.task import content_key

    planted = f"fmukf-fleet-{os.getuid()}-{content_key('spec text', b'fmu bytes')}"
    assert [p.name for p in tmp_path.iterdir()] == [planted]
    assert (tmp_path / planted / "crane.fmu").read_bytes() == b"their library"
