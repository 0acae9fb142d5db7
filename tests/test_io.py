"""CSV round trip, error messages and atomic writes of fmukf.io."""

from __future__ import annotations

import os

import numpy as np
import pytest

from fmukf.errors import DataError
from fmukf.io import (atomic_open, atomic_write_text, check_time, read_csv, require_columns,
                      write_csv)


def test_round_trip_is_bit_exact(tmp_path):
    rng = np.random.default_rng(1)
    cols = {
        "time": np.arange(50) * 0.02,
        "prismatic.s:true": rng.standard_normal(50) * 1e-7,
        "phi": rng.standard_normal(50) * 1e300,
        "with,comma": np.r_[np.nan, rng.standard_normal(49)],
    }
    path = write_csv(tmp_path / "t.csv", cols)
    back = read_csv(path)
    assert list(back) == list(cols)
    for name, values in cols.items():
        np.testing.assert_array_equal(back[name], values)  # NaN == NaN here


def test_reads_comments_blank_cells_and_nan_words(tmp_path):
    p = tmp_path / "m.csv"
    p.write_text("# logged on the rig\ntime, s ,phi\n0,1.5,\n\n0.1, NaN ,2e-3\n")
    data = read_csv(p)
    assert list(data) == ["time", "s", "phi"]
    np.testing.assert_array_equal(data["time"], [0.0, 0.1])
    assert np.isnan(data["s"][1]) and data["s"][0] == 1.5
    assert np.isnan(data["phi"][0]) and data["phi"][1] == 2e-3


@pytest.mark.parametrize("text, fragments", [
    ("", ["is empty"]),
    ("# only a comment\n", ["is empty"]),
    ("time,s,s\n0,1,2\n", ["'s'", "more than once"]),
    ("time,,s\n0,1,2\n", ["header cell 2 is empty"]),
    ("time,s\n0,1\n0.1,abc\n", ["line 3", "column 's'", "'abc' is not a number"]),
    ("time,s\n0,1\n0.1\n", ["line 3", "1 cells", "2 columns"]),
])
def test_bad_files_name_file_line_and_column(tmp_path, text, fragments):
    p = tmp_path / "bad.csv"
    p.write_text(text)
    with pytest.raises(DataError) as info:
        read_csv(p)
    msg = str(info.value)
    assert str(p) in msg
    for fragment in fragments:
        assert fragment in msg


def test_missing_file(tmp_path):
    with pytest.raises(DataError, match="does not exist"):
        read_csv(tmp_path / "nope.csv")


def test_write_rejects_ragged_columns_and_leaves_nothing(tmp_path):
    p = tmp_path / "out.csv"
    with pytest.raises(DataError, match=r"different lengths.*'a': 3.*'b': 2"):
        write_csv(p, {"a": [1, 2, 3], "b": [1, 2]})
    assert os.listdir(tmp_path) == []


def test_failure_mid_write_keeps_previous_file_and_no_temp(tmp_path):
    p = tmp_path / "out.csv"
    write_csv(p, {"a": [1.0, 2.0]})
    before = p.read_bytes()

    class Boom(Exception):
        pass

    # a bad column is refused before anything is written
    with pytest.raises(DataError, match="column 'a' is not numeric"):
        write_csv(p, {"a": [1.0, "x"]})
    # a failure half way through writing: the old file stays, the temp file goes
    with pytest.raises(Boom):
        with atomic_open(p) as fh:
            fh.write("a\n3.0\n")
            raise Boom("disk pulled")
    assert p.read_bytes() == before
    assert sorted(os.listdir(tmp_path)) == ["out.csv"]


def test_failure_inside_write_csv_leaves_no_file(tmp_path, monkeypatch):
    """The csv writer itself failing mid-file (after the header) leaves nothing."""
    import csv as csv_module

    real_writer = csv_module.writer

    class FailingWriter:
        def __init__(self, fh, **kw):
            self._w = real_writer(fh, **kw)

        def writerow(self, row):
            self._w.writerow(row)

        def writerows(self, rows):
            for i, row in enumerate(rows):
                if i == 2:
                    raise OSError("No space left on device")
                self._w.writerow(row)

    monkeypatch.setattr(csv_module, "writer", FailingWriter)
    with pytest.raises(OSError, match="No space"):
        write_csv(tmp_path / "est.csv", {"time": np.arange(5.0), "x": np.ones(5)})
    assert os.listdir(tmp_path) == []


def test_atomic_write_into_missing_folder(tmp_path):
    with pytest.raises(DataError, match="does not exist"):
        atomic_write_text(tmp_path / "no" / "f.txt", "x")


def test_require_columns_lists_missing_and_present():
    with pytest.raises(DataError, match=r"lacks column\(s\) 'phi'.*present: 'time', 's'"):
        require_columns({"time": np.zeros(1), "s": np.zeros(1)}, ["s", "phi"], "m.csv")


@pytest.mark.parametrize("t, fragment", [
    ([0.0, 0.1, 0.1], "row 3 has 0.1 after 0.1 in row 2"),
    ([0.0, 0.2, 0.1], "row 3 has 0.1 after 0.2"),
    ([0.0, np.nan], "non-finite value nan in data row 2"),
    ([], "non-empty"),
])
def test_check_time(t, fragment):
    with pytest.raises(DataError, match="strictly increasing|non-finite|non-empty") as info:
        check_time(t, "m.csv")
    assert fragment in str(info.value)
    assert "m.csv" in str(info.value)


def test_check_time_accepts_increasing():
    np.testing.assert_array_equal(check_time([0, 1, 3]), [0.0, 1.0, 3.0])


def test_a_write_over_the_file_size_limit_names_the_file_and_leaves_it_as_it_was(tmp_path):
    """RLIMIT_FSIZE makes the write fail with EFBIG, as a full disk fails with ENOSPC: one
    error naming the output, the previous file unchanged, no temporary file left."""
    import subprocess
    import sys

    (tmp_path / "out.csv").write_text("previous\n")
    script = ("import resource, signal\nimport numpy as np\n"
              "signal.signal(signal.SIGXFSZ, signal.SIG_IGN)\n"
              "resource.setrlimit(resource.RLIMIT_FSIZE, (4096, 4096))\n"
              "from fmukf.errors import DataError\nfrom fmukf.io import write_csv\n"
              "try:\n    write_csv('out.csv', {'time': np.arange(100000.0)})\n"
              "except DataError as e:\n    print(e)\n")
    proc = subprocess.run([sys.executable, "-c", script], cwd=tmp_path, capture_output=True,
                          text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == ("cannot write out.csv: File too large (nothing was written; "
                                   "out.csv is as it was)")
    assert [p.name for p in tmp_path.iterdir()] == ["out.csv"]
    assert (tmp_path / "out.csv").read_text() == "previous\n"
