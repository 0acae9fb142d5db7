"""The limits on what an FMU archive may inflate to, and archives zipfile cannot read.

The malicious archives are built here from the crane FMU's own members plus padding
members of zeros (which deflate about 1000-fold), so each fact checked (sizes, ratios,
member names) is the test's own, not the code's. The extraction folder lives in
``$TMPDIR``; every test points ``TMPDIR`` at its own folder and checks what is left.
"""

from __future__ import annotations

import os
import struct
import subprocess
import sys
import tempfile
import time
import zipfile
import zlib
from pathlib import Path

import pytest

from fmukf.errors import FMUError
from fmukf.fmu.archive import FmuArchive
from fmukf.fmu.description import read_description

MIB = 1 << 20


@pytest.fixture
def tmpdir_env(tmp_path, monkeypatch):
    """``$TMPDIR`` (where FMUs are extracted) in a folder of this test, checked empty after."""
    folder = tmp_path / "tmp"
    folder.mkdir()
    monkeypatch.setenv("TMPDIR", str(folder))
    monkeypatch.setattr(tempfile, "tempdir", None)
    for name in ("FMUKF_MAX_EXTRACT_BYTES", "FMUKF_MAX_EXTRACT_RATIO",
                 "FMUKF_MAX_DESCRIPTION_BYTES"):
        monkeypatch.delenv(name, raising=False)
    yield folder
    monkeypatch.setattr(tempfile, "tempdir", None)


def extracted_bytes(folder: Path) -> int:
    return sum(p.stat().st_size for p in folder.rglob("*") if p.is_file())


def deflate(data: bytes) -> bytes:
    c = zlib.compressobj(9, zlib.DEFLATED, -15)
    return c.compress(data) + c.flush()


def write_zip(path: Path, members) -> None:
    """A ZIP of ``members`` = [(name, method, payload, crc, size, flags)] written by hand
    (PKWARE APPNOTE 4.3), so a payload is deflated once however often it is used and the
    method and flag fields say what the test wants."""
    out, central = bytearray(), bytearray()
    for name, method, payload, crc, size, flags in members:
        name = name.encode()
        offset = len(out)
        out += struct.pack("<IHHHHHIIIHH", 0x04034B50, 20, flags, method, 0, 0, crc,
                           len(payload), size, len(name), 0) + name + payload
        central += struct.pack("<IHHHHHHIIIHHHHHII", 0x02014B50, 20, 20, flags, method, 0, 0,
                               crc, len(payload), size, len(name), 0, 0, 0, 0, 0,
                               offset) + name
    out += central + struct.pack("<IHHHHIIH", 0x06054B50, 0, 0, len(members), len(members),
                                 len(central), len(out), 0)
    path.write_bytes(bytes(out))


def crane_members(fmu: Path, replace: dict[str, bytes] | None = None):
    """The crane FMU's members, deflated, with the contents in ``replace`` swapped in."""
    replace = replace or {}
    with zipfile.ZipFile(fmu) as zf:
        items = [(i.filename, replace.get(i.filename, zf.read(i))) for i in zf.infolist()]
    return [(n, 8, deflate(b), zlib.crc32(b), len(b), 0) for n, b in items]


def padded(fmu: Path, path: Path, count: int, size: int) -> Path:
    """The crane FMU plus ``count`` members of ``size`` zeros under resources/."""
    zeros = bytes(size)
    payload, crc = deflate(zeros), zlib.crc32(zeros)
    pads = [(f"resources/pad{i:03d}.bin", 8, payload, crc, size, 0) for i in range(count)]
    write_zip(path, crane_members(fmu) + pads)
    return path


def big_description(fmu: Path, path: Path, size: int) -> Path:
    """The crane FMU with ``size`` bytes of <Tool/> elements added to its description."""
    with zipfile.ZipFile(fmu) as zf:
        md = zf.read("modelDescription.xml").decode()
    unit = '<Tool name="x"/>\n'
    pad = "<VendorAnnotations>" + unit * (size // len(unit)) + "</VendorAnnotations>"
    md = md.replace("</fmiModelDescription>", pad + "</fmiModelDescription>")
    write_zip(path, crane_members(fmu, {"modelDescription.xml": md.encode()}))
    return path


# ---- item 14: many members, each under the old per-member floor ----------------------------
def test_many_small_members_that_inflate_1000_fold_are_refused(crane_fmu2, tmp_path,
                                                               tmpdir_env):
    """The issue's archive: 130 members of 15 MiB each (1.9 GB) in 2 MB."""
    bomb = padded(crane_fmu2, tmp_path / "bomb.fmu", 130, 15 * MIB)
    packed = bomb.stat().st_size
    assert packed < 3e6
    tic = time.monotonic()
    for load in (FmuArchive, read_description):
        with pytest.raises(FMUError) as info:
            load(bomb)
        msg = str(info.value)
        assert str(bomb) in msg and "\n" not in msg
        # the figure: 130 x 15 MiB plus the crane's 159 kB over the archive's bytes
        assert f"{packed} bytes would inflate" in msg and "-fold to 1950.2 MiB" in msg, msg
        assert "'resources/pad000.bin'" in msg and "FMUKF_MAX_EXTRACT_RATIO" in msg, msg
    assert time.monotonic() - tic < 5
    assert extracted_bytes(tmpdir_env) == 0


def test_the_absolute_cap_holds_with_the_ratio_check_off(crane_fmu2, tmp_path, tmpdir_env,
                                                         monkeypatch):
    bomb = padded(crane_fmu2, tmp_path / "bomb.fmu", 130, 15 * MIB)
    monkeypatch.setenv("FMUKF_MAX_EXTRACT_RATIO", "inf")
    with pytest.raises(FMUError) as info:
        FmuArchive(bomb)
    msg = str(info.value)
    # the crane's 11 members and 68 pads make 1020 MiB; the 69th pad passes 1024 MiB
    assert "archive member 'resources/pad068.bin' (15 MiB)" in msg, msg
    assert "(1035.2 MiB with the members before it) beyond the limit of 1024 MiB" in msg, msg
    assert "FMUKF_MAX_EXTRACT_BYTES" in msg, msg
    assert extracted_bytes(tmpdir_env) == 0


def test_the_limits_are_read_at_each_check_and_can_be_raised(crane_fmu2, tmp_path,
                                                             tmpdir_env, monkeypatch):
    fmu = padded(crane_fmu2, tmp_path / "pad.fmu", 10, MIB)   # 10 MiB from about 60 kB
    with pytest.raises(FMUError, match=r"inflate \d+-fold .* beyond the limit of 100x"):
        FmuArchive(fmu)
    monkeypatch.setenv("FMUKF_MAX_EXTRACT_RATIO", "500")
    with FmuArchive(fmu) as archive:
        pads = sorted((archive.directory / "resources").iterdir())
        assert [p.stat().st_size for p in pads] == [MIB] * 10
    monkeypatch.setenv("FMUKF_MAX_EXTRACT_BYTES", "8M")
    with pytest.raises(FMUError, match=r"beyond the limit of 8 MiB: .*FMUKF_MAX_EXTRACT_BYTES"):
        FmuArchive(fmu)
    monkeypatch.setenv("FMUKF_MAX_EXTRACT_BYTES", "1G")
    FmuArchive(fmu).close()
    assert extracted_bytes(tmpdir_env) == 0


@pytest.mark.parametrize("variable, value, valid", [
    ("FMUKF_MAX_EXTRACT_BYTES", "lots", "a positive whole number of bytes"),
    ("FMUKF_MAX_EXTRACT_BYTES", "0", "a positive whole number of bytes"),
    ("FMUKF_MAX_EXTRACT_BYTES", "1.5G", "a positive whole number of bytes"),
    ("FMUKF_MAX_EXTRACT_RATIO", "0.5", "a number of at least 1"),
    ("FMUKF_MAX_EXTRACT_RATIO", "nan", "a number of at least 1"),
    ("FMUKF_MAX_DESCRIPTION_BYTES", "8 MB", "a positive whole number of bytes"),
])
def test_a_bad_limit_value_names_the_variable(crane_fmu2, tmp_path, tmpdir_env, monkeypatch,
                                              variable, value, valid):
    fmu = padded(crane_fmu2, tmp_path / "pad.fmu", 10, MIB)   # past the ratio check's floor
    monkeypatch.setenv(variable, value)
    with pytest.raises(FMUError) as info:
        FmuArchive(fmu)
    assert f"{variable}={value!r} is not a" in str(info.value) and valid in str(info.value)


# ---- item 14: the model description's size -------------------------------------------------
def test_a_description_of_15_mib_in_86_kb_is_refused_before_parsing(crane_fmu2, tmp_path,
                                                                    tmpdir_env, monkeypatch):
    """The issue's description took 859 MB and 21 s to read; now it is refused at once."""
    fmu = big_description(crane_fmu2, tmp_path / "md.fmu", 15 * MIB)
    assert fmu.stat().st_size < 150_000
    with zipfile.ZipFile(fmu) as zf:
        size = zf.getinfo("modelDescription.xml").file_size
    assert size > 15 * MIB
    tic = time.monotonic()
    with pytest.raises(FMUError) as info:
        read_description(fmu)
    assert time.monotonic() - tic < 2
    msg = str(info.value)
    assert f"modelDescription.xml is 15.0 MiB ({size} bytes)" in msg, msg
    assert "limit of 8 MiB" in msg and "FMUKF_MAX_DESCRIPTION_BYTES" in msg, msg
    # raising that limit leaves the archive's ratio: 15 MiB from about 100 kB
    monkeypatch.setenv("FMUKF_MAX_DESCRIPTION_BYTES", "32M")
    with pytest.raises(FMUError, match=r"-fold .*'modelDescription.xml'.*FMUKF_MAX_EXTRACT_RATIO"):
        read_description(fmu)


def test_the_description_limit_applies_to_folders_and_can_be_lowered(crane_fmu2, tmp_path,
                                                                     tmpdir_env, monkeypatch):
    folder = tmp_path / "crane"
    with zipfile.ZipFile(crane_fmu2) as zf:
        zf.extractall(folder)
        size = zf.getinfo("modelDescription.xml").file_size
    assert read_description(folder).state_names          # 8 kB: well inside 8 MiB
    monkeypatch.setenv("FMUKF_MAX_DESCRIPTION_BYTES", "4K")
    for fmu in (folder, crane_fmu2):
        with pytest.raises(FMUError, match=rf"modelDescription.xml is {size} bytes .*limit of "
                                           rf"4096 bytes"):
            read_description(fmu)
    monkeypatch.setenv("FMUKF_MAX_DESCRIPTION_BYTES", "16KiB")
    assert read_description(crane_fmu2).state_names


# ---- item 16: members zipfile cannot read, binaries that cannot load, deep XML -------------
def test_encrypted_and_deflate64_members_are_refused_naming_the_member(crane_fmu2, tmp_path,
                                                                       tmpdir_env):
    binary = "binaries/linux64/DoublePendulumCrane.so"
    for flags, method, fragment in ((1, 8, "is encrypted"), (0, 9, "is compressed with Deflate64")):
        members = [(n, method if n == binary else m, p, c, s, flags if n == binary else f)
                   for n, m, p, c, s, f in crane_members(crane_fmu2)]
        fmu = tmp_path / f"m{method}.fmu"
        write_zip(fmu, members)
        for load in (FmuArchive, read_description):
            with pytest.raises(FMUError) as info:
                load(fmu)
            assert f"{fmu}: archive member {binary!r} {fragment}" in str(info.value)
    assert extracted_bytes(tmpdir_env) == 0


@pytest.mark.parametrize("content", [b"", b"\x7fELF" + bytes(range(256)) * 40],
                         ids=["empty", "garbage"])
def test_a_binary_that_cannot_load_is_an_fmu_error_and_keeps_the_cwd(crane_fmu2, tmp_path,
                                                                     tmpdir_env, monkeypatch,
                                                                     content):
    from fmukf import load_fmu_model

    binary = "binaries/linux64/DoublePendulumCrane.so"
    fmu = tmp_path / "bad.fmu"
    write_zip(fmu, crane_members(crane_fmu2, {binary: content}))
    work = tmp_path / "work"
    work.mkdir()
    monkeypatch.chdir(work)
    with pytest.raises(FMUError) as info:
        load_fmu_model(fmu)
    msg = str(info.value)
    assert msg.startswith(f"{fmu}: cannot load its binary {binary} (") and "\n" not in msg, msg
    # FMPy changes into the binary's folder to load it and stays there when dlopen fails
    assert Path.cwd() == work
    assert extracted_bytes(tmpdir_env) == 0


def test_a_description_nested_2000_deep_is_one_error_without_a_warning(crane_fmu2, tmp_path,
                                                                       tmpdir_env):
    with zipfile.ZipFile(crane_fmu2) as zf:
        md = zf.read("modelDescription.xml").decode()
    md = md.replace("</fmiModelDescription>", "<VendorAnnotations><Tool name='x'>" + "<a>" * 2000
                    + "</a>" * 2000 + "</Tool></VendorAnnotations></fmiModelDescription>")
    fmu = tmp_path / "deep.fmu"
    write_zip(fmu, crane_members(crane_fmu2, {"modelDescription.xml": md.encode()}))
    import warnings
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with pytest.raises(FMUError, match=r"deep.fmu: cannot read modelDescription.xml: "
                                           r"Excessive depth in document"):
            read_description(fmu)


def test_a_member_that_cannot_be_written_names_the_member(crane_fmu2, tmp_path, tmpdir_env):
    """A file 'resources' and a member 'resources/x.txt' below it: the write fails (as on a
    full disk) and the error names the FMU, the member and the folder."""
    fmu = tmp_path / "clash.fmu"
    extra = [(n, 8, deflate(b"x"), zlib.crc32(b"x"), 1, 0) for n in ("resources",
                                                                      "resources/x.txt")]
    write_zip(fmu, crane_members(crane_fmu2) + extra)
    with pytest.raises(FMUError) as info:
        FmuArchive(fmu)
    msg = str(info.value)
    assert msg.startswith(f"{fmu}: cannot extract archive member 'resources/x.txt' to "), msg
    assert "Not a directory" in msg and "\n" not in msg, msg
    assert extracted_bytes(tmpdir_env) == 0


def test_the_command_line_reports_unreadable_fmus_on_one_line(crane_fmu2, tmp_path):
    """``fmukf init`` in its own process: one error line, exit 1, no 'unexpected'."""
    binary = "binaries/linux64/DoublePendulumCrane.so"
    cases = {
        "enc.fmu": ([(n, m, p, c, s, 1 if n == binary else f)
                     for n, m, p, c, s, f in crane_members(crane_fmu2)], "is encrypted"),
        "d64.fmu": ([(n, 9 if n == binary else m, p, c, s, f)
                     for n, m, p, c, s, f in crane_members(crane_fmu2)],
                    "compressed with Deflate64"),
    }
    for name, (members, fragment) in cases.items():
        write_zip(tmp_path / name, members)
        proc = subprocess.run([sys.executable, "-m", "fmukf", "init", name, "-o", "x.toml"],
                              cwd=tmp_path, capture_output=True, text=True, timeout=120,
                              env=dict(os.environ, TMPDIR=str(tmp_path)))
        err = proc.stderr.strip()
        assert proc.returncode == 1 and len(err.splitlines()) == 1, err
        assert err.startswith("fmukf init: error: ") and fragment in err, err
        assert "unexpected" not in err and not (tmp_path / "x.toml").exists()
