"""``fmukf run`` in a terminal on the compiled core: the progress bar with the time left
appears, and Ctrl-C (SIGINT to the terminal's process group) stops the run long before it
would end, with exit status 130 and no output file, temporary or final."""

from __future__ import annotations

import os
import re
import select
import shutil
import signal
import struct
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from fmukf import io
from fmukf.estimator import Estimator
from fmukf.examples import double_pendulum
from fmukf.io import write_csv
from fmukf.spec import FilterSpec

fcntl = pytest.importorskip("fcntl", reason="a pseudo-terminal needs POSIX")
termios = pytest.importorskip("termios", reason="a pseudo-terminal needs POSIX")

BAR = re.compile(rb"ukf filter:.*?(\d+)/(\d+) \[(\d\d):(\d\d)<(\d\d):(\d\d)")
"""tqdm's bar: samples done / all [elapsed<left]."""


def _read_until(fd: int, pattern: re.Pattern, seconds: float) -> tuple[bytes, re.Match | None]:
    seen, end = b"", time.monotonic() + seconds
    while time.monotonic() < end:
        ready, _, _ = select.select([fd], [], [], 0.1)
        if ready:
            try:
                seen += os.read(fd, 4096)
            except OSError:   # the other end closed
                break
            match = pattern.search(seen)
            if match:
                return seen, match
    return seen, None


@pytest.mark.parametrize("n", [30000, 60000], ids=["one-piece", "streamed"])
def test_the_bar_shows_and_ctrl_c_stops_the_core(tmp_path, n):
    """30000 rows (1.2 MB) are read whole, 60000 (2.4 MB) streamed in chunks."""
    shutil.copy(double_pendulum(2), tmp_path / "crane.fmu")
    # RK4 at 10 us in 1 ms samples: about 1 ms of core work a sample
    spec = FilterSpec.from_fmu(tmp_path / "crane.fmu", algorithm="ukf", sample_time=0.001,
                               integrator="rk4", step=1e-5)
    spec.save(tmp_path / "filter.toml")
    rng = np.random.default_rng(0)
    data = {"time": np.arange(n) * 1e-3, "u": np.zeros(n), "s": rng.normal(0, 0.01, n),
            "phi": rng.normal(0, 0.01, n)}
    est = Estimator(spec)
    try:
        assert est.run({k: v[:50] for k, v in data.items()}).path == "compiled core"
    finally:
        est.model.close()
    write_csv(tmp_path / "log.csv", data)
    assert ((tmp_path / "log.csv").stat().st_size >= io.ARROW_MIN_BYTES) == (n == 60000)
    before = sorted(p.name for p in tmp_path.iterdir())
    fmukf = Path(sys.executable).with_name("fmukf")
    master, slave = os.openpty()
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 24, 100, 0, 0))   # 100 columns
    proc = subprocess.Popen([str(fmukf), "run", "filter.toml", "log.csv", "-o", "est.csv"],
                            cwd=tmp_path, stdin=slave, stdout=slave, stderr=slave,
                            start_new_session=True)
    os.close(slave)
    try:
        seen, bar = _read_until(master, BAR, 60.0)
        assert bar is not None, seen.decode(errors="replace")
        left = int(bar[5]) * 60 + int(bar[6])
        assert int(bar[2]) == n and left >= 5   # the rest would take longer than the stop
        sent = time.monotonic()
        os.killpg(proc.pid, signal.SIGINT)      # what Ctrl-C in the terminal sends
        rc = proc.wait(timeout=60)
        stopped = time.monotonic() - sent
        rest, _ = _read_until(master, re.compile(rb"nothing was written"), 2.0)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        os.close(master)
    assert rc == 130, (seen + rest).decode(errors="replace")
    assert stopped < min(left / 2, 5.0), stopped
    assert b"interrupted; nothing was written" in seen + rest
    assert sorted(p.name for p in tmp_path.iterdir()) == before   # no est.csv, no .tmp
