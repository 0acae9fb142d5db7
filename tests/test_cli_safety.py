"""Nothing lost, nothing hangs: hostile inputs to the command line, each in its own process.

Every case checks the exit status, the message's key words, that the inputs are
byte-identical afterwards, that no output or temporary file is left, and that the
command ended within a generous bound (so a hang fails instead of stalling CI).
"""

from __future__ import annotations

import hashlib
import os
import re
import shutil
import signal
import struct
import subprocess
import sys
import time
import zlib
from pathlib import Path

import numpy as np
import pytest

from conftest import crane_cli_folder

from fmukf.io import read_csv, write_csv

BOUND = 30.0
"""Seconds any refused command may take (a hang fails the test instead of stalling)."""


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    """crane.fmu, filter.toml (UKF, 0.05 s) and meas.csv (2 s of simulated data)."""
    return crane_cli_folder(tmp_path_factory.mktemp("cli_safety"), "ukf", 2.0)


@pytest.fixture
def work(folder, tmp_path):
    for p in folder.iterdir():
        shutil.copy(p, tmp_path / p.name)
    return tmp_path


def digest(folder: Path) -> dict[str, str]:
    """Name -> SHA-256 of every entry (links and special files by their kind)."""
    out = {}
    for p in sorted(folder.iterdir()):
        if p.is_symlink():
            out[p.name] = "link -> " + os.readlink(p)
        elif p.is_file():
            out[p.name] = hashlib.sha256(p.read_bytes()).hexdigest()
        else:
            out[p.name] = "other"
    return out


def fmukf(*args, cwd: Path):
    tic = time.monotonic()
    proc = subprocess.run([sys.executable, "-m", "fmukf", *map(str, args)], cwd=cwd,
                          capture_output=True, text=True, timeout=120)
    return proc, time.monotonic() - tic


def assert_refused(work: Path, args, fragments, status=1):
    """Run ``fmukf args`` in ``work``: refused with ``fragments`` on one stderr line, the
    folder byte-identical afterwards (inputs unchanged, nothing written)."""
    before = digest(work)
    proc, elapsed = fmukf(*args, cwd=work)
    assert proc.returncode == status, (proc.returncode, proc.stdout, proc.stderr)
    err = proc.stderr.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err, err
    for fragment in fragments:
        assert fragment in err, (fragment, err)
    assert digest(work) == before
    assert elapsed < BOUND
    return err


# ---- 1. an output that is an input ----------------------------------------------------------
@pytest.mark.parametrize("how", ["same", "hardlink", "symlink"])
def test_output_that_resolves_to_an_input_is_refused(work, how):
    target = "meas.csv"
    if how == "hardlink":
        os.link(work / "meas.csv", work / "alias.csv")
        target = "alias.csv"
    elif how == "symlink":
        os.symlink("meas.csv", work / "alias.csv")
        target = "alias.csv"
    assert_refused(work, ["run", "filter.toml", "meas.csv", "-o", target],
                   [f"-o {target}", "input meas.csv", "nothing was written"])
    assert_refused(work, ["run", "filter.toml", "meas.csv", "-o", "crane.fmu"],
                   ["-o crane.fmu", "crane.fmu"])


def test_simulate_output_that_is_its_input_signal_file_is_refused(work):
    assert_refused(work, ["simulate", "crane.fmu", "--stop", "1", "--sample-time", "0.05",
                          "--input", "u=csv(path='meas.csv', column='u')", "-o", "meas.csv"],
                   ["-o meas.csv is the input meas.csv"])
    os.mkfifo(work / "pipe.csv")
    assert_refused(work, ["simulate", "crane.fmu", "--stop", "1", "--sample-time", "0.05",
                          "--input", "u=csv(path='pipe.csv', column='u')", "-o", "x.csv"],
                   ["csv signal file pipe.csv is a FIFO"])


def test_report_folder_holding_an_input_is_refused(work):
    (work / "r").mkdir()
    (work / "r" / "index.html").write_text("old report")
    shutil.copy(work / "meas.csv", work / "r" / "est.csv")
    err = assert_refused(work, ["report", "r/est.csv", "-o", "r"], ["-o r holds the input"])
    assert (work / "r" / "est.csv").read_bytes() == (work / "meas.csv").read_bytes(), err


# ---- 2. FMU paths that are not FMU files, and zip bombs ---------------------------------------
def test_device_fifo_and_plain_folder_are_refused_without_reading(work):
    assert_refused(work, ["init", "/dev/zero", "-o", "x.toml"],
                   ["/dev/zero is a character device, not a regular file"])
    os.mkfifo(work / "pipe.fmu")
    assert_refused(work, ["init", "pipe.fmu", "-o", "x.toml"], ["pipe.fmu is a FIFO"])
    assert_refused(work, ["run", "filter.toml", "pipe.fmu", "-o", "x.csv"],
                   ["data file pipe.fmu is a FIFO"])
    (work / "empty").mkdir()
    assert_refused(work, ["init", "empty", "-o", "x.toml"],
                   ["empty is a folder without modelDescription.xml"])


def zip_bomb(path: Path, chunks: int = 128, chunk: int = 1 << 24) -> None:
    """A 2 MB ZIP whose member inflates to ``chunks * chunk`` = 2 GiB of zeros.

    The deflate stream is one fully flushed block of ``chunk`` zeros repeated (a full
    flush resets the compressor, so the blocks are identical), then an empty final
    block; the archive is written by hand (PKWARE APPNOTE 4.3) with the true CRC."""
    c = zlib.compressobj(9, zlib.DEFLATED, -15)
    block = c.compress(bytes(chunk)) + c.flush(zlib.Z_FULL_FLUSH)
    data = block * chunks + zlib.compressobj(9, zlib.DEFLATED, -15).flush()
    crc, zeros = 0, bytes(chunk)
    for _ in range(chunks):
        crc = zlib.crc32(zeros, crc)
    md = b"<fmiModelDescription fmiVersion='2.0' modelName='bomb'/>"
    members = [(b"modelDescription.xml", 0, md, zlib.crc32(md), len(md)),
               (b"binaries/linux64/bomb.so", 8, data, crc, chunks * chunk)]
    out, central = bytearray(), bytearray()
    for name, method, payload, c32, size in members:
        offset = len(out)
        out += struct.pack("<IHHHHHIIIHH", 0x04034B50, 20, 0, method, 0, 0, c32, len(payload),
                           size, len(name), 0) + name + payload
        central += struct.pack("<IHHHHHHIIIHHHHHII", 0x02014B50, 20, 20, 0, method, 0, 0, c32,
                               len(payload), size, len(name), 0, 0, 0, 0, 0, offset) + name
    out += central + struct.pack("<IHHHHIIH", 0x06054B50, 0, 0, len(members), len(members),
                                 len(central), len(out), 0)
    path.write_bytes(bytes(out))


def test_zip_bomb_is_refused_naming_the_member(work):
    zip_bomb(work / "bomb.fmu")
    assert (work / "bomb.fmu").stat().st_size < 3e6
    assert_refused(work, ["init", "bomb.fmu", "-o", "x.toml"],
                   ["bomb.fmu", "'binaries/linux64/bomb.so'", "2048 MiB", "refusing"])


def test_corrupt_member_crc_is_one_line_naming_the_fmu(work):
    import zipfile

    data = bytearray((work / "crane.fmu").read_bytes())
    with zipfile.ZipFile(work / "crane.fmu") as zf:
        info = next(i for i in zf.infolist() if i.filename.endswith(".so"))
    start = info.header_offset + 30 + len(info.filename.encode()) + len(info.extra)
    data[start + info.compress_size // 2] ^= 0xFF
    (work / "bad.fmu").write_bytes(bytes(data))
    spec = (work / "filter.toml").read_text().replace('path = "crane.fmu"', 'path = "bad.fmu"')
    (work / "bad.toml").write_text(spec)
    assert_refused(work, ["run", "bad.toml", "meas.csv", "-o", "est.csv"],
                   ["bad.fmu: the FMU archive is damaged", "rebuild or re-export"])


# ---- 3. runs that would hang ------------------------------------------------------------------
def test_time_gap_is_reported_before_integration_and_can_be_allowed(work):
    data = read_csv(work / "meas.csv")
    data["time"] = np.where(np.arange(data["time"].size) > 10, data["time"] + 1e6, data["time"])
    write_csv(work / "gap.csv", data)
    assert_refused(work, ["run", "filter.toml", "gap.csv", "-o", "est.csv"],
                   ["gap.csv: a time gap of 1e+06 s between data rows 11 and 12",
                    "2e+08 integrator steps", "--allow-gaps"])
    proc, elapsed = fmukf("run", "filter.toml", "gap.csv", "-o", "est.csv", "--allow-gaps",
                          cwd=work)
    assert proc.returncode == 0, proc.stderr
    est = read_csv(work / "est.csv")
    # restarted from the spec's initial estimate at row 12: its sd is P0's again
    assert est["prismatic.s:sd"][11] > 5 * est["prismatic.s:sd"][10]
    assert elapsed < BOUND


def test_absurd_integrator_step_is_refused_naming_the_key(work):
    spec = re.sub(r"^step = .*$", "step = 1e-8", (work / "filter.toml").read_text(), flags=re.M)
    (work / "tiny.toml").write_text(spec)
    assert_refused(work, ["run", "tiny.toml", "meas.csv", "-o", "est.csv"],
                   ["integrator.step", "step = 1e-08 s makes 5e+06 integrator steps per "
                                       "filter period"])


def test_sample_factor_beyond_the_data_is_an_error(work):
    spec = re.sub(r"^sample_factor = .*$", "sample_factor = 1000",
                  (work / "filter.toml").read_text(), flags=re.M)
    (work / "sf.toml").write_text(spec)
    assert_refused(work, ["run", "sf.toml", "meas.csv", "-o", "est.csv"],
                   ["sample_factor = 1000", "exceeds the data's 41 rows"])


def test_ctrl_c_stops_cleanly_with_nothing_written(work):
    data = read_csv(work / "meas.csv")
    n = 20000                                   # about 15 s of UKF work: far more than we wait
    long = {k: np.resize(v, n) for k, v in data.items()}
    long["time"] = np.arange(n) * 0.05
    write_csv(work / "long.csv", long)
    before = digest(work)
    # on the Python path (the compiled core would finish these rows within the wait;
    # it runs them in chunks between which the same KeyboardInterrupt is raised)
    env = dict(os.environ, FMUKF_ENGINE="off")
    proc = subprocess.Popen([sys.executable, "-m", "fmukf", "run", "filter.toml", "long.csv",
                             "-o", "est.csv"], cwd=work, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=env)
    time.sleep(4.0)                             # past start-up, inside the filter loop
    assert proc.poll() is None, proc.communicate()
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=BOUND)
    assert proc.returncode == 130, (out, err)
    assert err.strip() == "fmukf run: interrupted; nothing was written"
    assert digest(work) == before


# ---- 4. failures nobody anticipated ----------------------------------------------------------
def test_wrong_typed_option_names_the_key(work):
    spec = (work / "filter.toml").read_text().replace("[filter.options]",
                                                     '[filter.options]\nalpha = "wide"')
    (work / "opt.toml").write_text(spec)
    assert_refused(work, ["run", "opt.toml", "meas.csv", "-o", "est.csv"],
                   ["opt.toml", "filter.options.alpha: must be a number, got 'wide'"])


def test_long_offending_values_are_shortened(work):
    spec = re.sub(r"^sample_time = .*$", "sample_time = \"" + "x" * 5000 + "\"",
                  (work / "filter.toml").read_text(), flags=re.M)
    (work / "long.toml").write_text(spec)
    err = assert_refused(work, ["run", "long.toml", "meas.csv", "-o", "est.csv"],
                         ["filter.sample_time: must be a number", " ..."])
    assert len(err) < 400 and err.count("fmukf run") == 1


def test_a_filter_that_lost_track_is_warned_about(work):
    """init 5 m off with P0 = 1e-8: every s measurement is gated; the run says so."""
    text = (work / "filter.toml").read_text()
    start = text.index('[states."prismatic.s"]')
    block = text[start:text.index("[", start + 5)]
    new = re.sub(r"^init = .*$", "init = 5.0", block, flags=re.M)
    new = re.sub(r"^P0 = .*$", "P0 = 1e-8", new, flags=re.M)
    (work / "lost.toml").write_text(text.replace(block, new))
    proc, elapsed = fmukf("run", "lost.toml", "meas.csv", "-o", "est.csv", cwd=work)
    assert proc.returncode == 0, proc.stderr
    gated = re.search(r"innovation gate: skipped (\d+) implausible measurement\(s\), data rows "
                      r"1 \(s\), 2 \(s\)", proc.stdout)
    assert gated and int(gated[1]) >= 41, proc.stdout    # at least every one of the 41 s samples
    from fmukf.io import read_csv
    assert np.all(read_csv(work / "est.csv")["s:gated"] == 1)
    assert "the filter may have lost track" in proc.stderr
    assert elapsed < BOUND


def test_absurd_step_without_a_sample_time_is_caught_from_the_data(work):
    text = re.sub(r"^sample_time = .*\n", "", (work / "filter.toml").read_text(), flags=re.M)
    (work / "nodt.toml").write_text(re.sub(r"^step = .*$", "step = 1e-8", text, flags=re.M))
    assert_refused(work, ["run", "nodt.toml", "meas.csv", "-o", "est.csv"],
                   ["meas.csv: the data's filter period 0.05 s with integrator.step = 1e-08 s "
                    "makes 5e+06 integrator steps per sample"])


# ---- outputs that fmukf did not make: never replaced ---------------------------------------
def test_report_and_demo_never_replace_a_users_folder_that_holds_an_index_html(work):
    site = work / "site"
    site.mkdir()
    (site / "index.html").write_text("<p>my homepage</p>")
    (site / "notes.txt").write_text("keep me")
    (site / "photo.jpg").write_bytes(b"\xff\xd8\xff")
    proc, _ = fmukf("run", "filter.toml", "meas.csv", "-o", "est.csv", cwd=work)
    assert proc.returncode == 0, proc.stderr
    before = {p.name: p.read_bytes() for p in site.iterdir()}
    for args in (["report", "est.csv", "-o", "site"], ["demo", "-o", "site"]):
        proc, _ = fmukf(*args, cwd=work)
        assert proc.returncode == 1, (args, proc.stderr)
        assert "site exists and does not hold a previous" in proc.stderr, proc.stderr
        assert {p.name: p.read_bytes() for p in site.iterdir()} == before
    # a report fmukf made is replaced by the next one
    proc, _ = fmukf("report", "est.csv", "-o", "rep", cwd=work)
    assert proc.returncode == 0, proc.stderr
    (work / "rep" / "stale.txt").write_text("from the last report")
    proc, _ = fmukf("report", "est.csv", "-o", "rep", cwd=work)
    assert proc.returncode == 0, proc.stderr
    assert not (work / "rep" / "stale.txt").exists() and (work / "rep" / "index.html").is_file()


def test_report_and_demo_into_the_current_folder_are_refused_and_leave_nothing(work):
    proc, _ = fmukf("run", "filter.toml", "meas.csv", "-o", "est.csv", cwd=work)
    assert proc.returncode == 0, proc.stderr
    empty = work / "empty"
    empty.mkdir()
    for cwd, args in ((work, ["demo", "-o", "."]), (empty, ["demo", "-o", "."]),
                      (empty, ["report", "../est.csv", "-o", "."]),
                      (empty, ["demo", "-o", ".."])):
        before = digest(cwd)
        proc, _ = fmukf(*args, cwd=cwd)
        assert proc.returncode == 1, (args, proc.stderr)
        assert "is the current folder or holds it" in proc.stderr or (
            "does not hold a previous" in proc.stderr and cwd == work), proc.stderr
        assert digest(cwd) == before   # no ..old-* or .tmp-* folder left behind


def test_an_output_that_is_a_link_fifo_or_device_is_never_replaced(work, tmp_path_factory):
    elsewhere = tmp_path_factory.mktemp("elsewhere") / "target.csv"
    elsewhere.write_text("the link's target")
    os.symlink(elsewhere, work / "link.csv")
    os.mkfifo(work / "pipe.csv")
    outputs = {"link.csv": "is a symbolic link", "pipe.csv": "is a FIFO (named pipe)"}
    if os.getuid() == 0:   # a device node of our own (as /dev/null is), safe to test on
        os.mknod(work / "null.csv", 0o666 | __import__("stat").S_IFCHR, os.makedev(1, 3))
        outputs["null.csv"] = "is a character device"
    for name, fragment in outputs.items():
        assert_refused(work, ["run", "filter.toml", "meas.csv", "-o", name],
                       [f"-o {name} {fragment}", "nothing was written"])
        assert_refused(work, ["simulate", "crane.fmu", "--stop", "0.2", "--sample-time",
                              "0.05", "-o", name], [f"-o {name} {fragment}"])
    assert elsewhere.read_text() == "the link's target"


def test_export_and_tune_never_write_over_the_specs_own_fmu(work):
    assert_refused(work, ["export", "filter.toml", "-o", "crane.fmu"],
                   ["-o crane.fmu is the input ", "crane.fmu; writing there would destroy it",
                    "nothing was written"])
    assert_refused(work, ["tune", "filter.toml", "meas.csv", "-o", "crane.fmu"],
                   ["-o crane.fmu is the input ", "crane.fmu; writing there would destroy it"])
