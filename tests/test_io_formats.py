"""Parquet in and out, and the fast (Arrow) CSV reader against the line-by-line one.

References are independent of the code under test: the arrays written, and
Python's own :class:`float` applied to the cells as text.
"""

from __future__ import annotations

import os
import shutil

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from fmukf import io as fio
from fmukf.cli import main
from fmukf.errors import DataError
from fmukf.io import read_csv, write_csv


def _columns(n=200, seed=3):
    rng = np.random.default_rng(seed)
    return {
        "time": np.arange(n) * 0.02,
        "prismatic.s:true": rng.standard_normal(n) * 1e-7,
        "phi": rng.standard_normal(n) * 1e300,
        "with,comma": np.r_[np.nan, rng.standard_normal(n - 1)],
    }


@pytest.mark.parametrize("suffix", [".parquet", ".pq", ".PARQUET"])
def test_parquet_round_trip_is_bit_exact(tmp_path, suffix):
    cols = _columns()
    path = write_csv(tmp_path / f"t{suffix}", cols)
    assert pq.read_table(path).column_names == list(cols)  # really Parquet on disk
    back = read_csv(path)
    assert list(back) == list(cols)
    for name, values in cols.items():
        np.testing.assert_array_equal(back[name], values)
        assert back[name].dtype == np.float64 and back[name].flags.writeable


def test_csv_and_parquet_give_identical_arrays(tmp_path):
    cols = _columns()
    a = read_csv(write_csv(tmp_path / "t.csv", cols))
    b = read_csv(write_csv(tmp_path / "t.parquet", cols))
    assert list(a) == list(b)
    for name in a:
        np.testing.assert_array_equal(a[name], b[name])


def test_parquet_nulls_and_integers_read_as_floats(tmp_path):
    path = tmp_path / "ints.parquet"
    pq.write_table(pa.table({"k": pa.array([1, 2, None], pa.int32()),
                             "x": pa.array([0.5, None, 2.0])}), path)
    data = read_csv(path)
    np.testing.assert_array_equal(data["k"], [1.0, 2.0, np.nan])
    np.testing.assert_array_equal(data["x"], [0.5, np.nan, 2.0])


CSV_TEXT = ("\ufeff# rig 3, 2026-12-16\n"
            'time, s ,"with,comma"\r\n'
            "0,1.5,\r\n"
            "\r\n"
            "   # a comment in the middle\n"
            "0.1, NaN ,2e-3\n"
            "0.2,-inf,+nan\n"
            "0.3,1E3,.5\n")


def _reference(text):
    """Python's float on every cell of the data lines (the documented format)."""
    lines = [ln for ln in text.lstrip("\ufeff").splitlines()
             if ln.strip() and not ln.strip().startswith("#")]
    rows = [ln.split(",") for ln in lines[1:]]
    return np.array([[float(c) if c.strip() else np.nan for c in r] for r in rows])


def test_both_readers_agree_with_python_floats(tmp_path):
    path = tmp_path / "m.csv"
    path.write_bytes(CSV_TEXT.encode("utf-8"))
    ref = _reference(CSV_TEXT)
    data = read_csv(path)
    assert list(data) == ["time", "s", "with,comma"]
    np.testing.assert_array_equal(np.column_stack(list(data.values())), ref)
    lines = fio._read_csv_lines(path, path.read_bytes())
    np.testing.assert_array_equal(np.column_stack(list(lines.values())), ref)


def test_fast_reader_takes_plain_and_commented_files(tmp_path):
    """The Arrow path reads ordinary files itself (no fall-back), bit for bit."""
    cols = _columns(1000)
    path = write_csv(tmp_path / "t.csv", cols)
    commented = tmp_path / "c.csv"
    commented.write_text("# header comment\n" + path.read_text() + "\n# trailing comment\n")
    crlf = tmp_path / "crlf.csv"
    crlf.write_bytes(b"\xef\xbb\xbf" + path.read_bytes().replace(b"\n", b"\r\n"))
    for p in (path, commented, crlf):
        fast = fio._read_csv_arrow(p)
        assert fast is not None
        for name, values in cols.items():
            np.testing.assert_array_equal(fast[name], values)


@pytest.fixture(params=["line-by-line", "arrow"])
def reader(request, monkeypatch):
    """read_csv with the size threshold of the Arrow path at 0 ("arrow") or as shipped."""
    if request.param == "arrow":
        monkeypatch.setattr(fio, "ARROW_MIN_BYTES", 0)
    return request.param


def test_read_csv_takes_arrow_from_the_size_threshold_on(tmp_path, reader, monkeypatch):
    cols = _columns(300)
    path = write_csv(tmp_path / "t.csv", cols)
    if reader == "arrow":  # the line-by-line reader is not needed for a clean file
        monkeypatch.setattr(fio, "_read_csv_lines", None)
    back = read_csv(path)
    for name, values in cols.items():
        np.testing.assert_array_equal(back[name], values)


@pytest.mark.parametrize("text, fragments", [
    ("", ["is empty"]),
    ("time,s,s\n0,1,2\n", ["'s'", "more than once"]),
    ("time,,s\n0,1,2\n", ["header cell 2 is empty"]),
    ("# c\ntime,s\n0,1\n0.1,abc\n", ["line 4", "column 's'", "'abc' is not a number"]),
    ("time,s\n0,1\n0.1\n", ["line 3", "1 cells", "2 columns"]),
    ("time,s\n0,1\n0.1,2,3\n", ["line 3", "3 cells", "2 columns"]),
])
def test_both_paths_report_bad_files_alike(tmp_path, reader, text, fragments):
    p = tmp_path / "bad.csv"
    p.write_text(text)
    with pytest.raises(DataError) as info:
        read_csv(p)
    for fragment in [str(p)] + fragments:
        assert fragment in str(info.value)


@pytest.mark.parametrize("make, fragments", [
    (lambda p: None, ["Parquet file", "does not exist"]),
    (lambda p: p.write_text("time,s\n0,1\n"), ["is not a readable Parquet file"]),
    (lambda p: pq.write_table(pa.table({}), p), ["is empty"]),
    (lambda p: pq.write_table(pa.Table.from_arrays([pa.array([0.0]), pa.array([1.0])],
                                                   names=["s", "s"]), p),
     ["'s'", "more than once"]),
    (lambda p: pq.write_table(pa.Table.from_arrays([pa.array([0.0]), pa.array([1.0])],
                                                   names=["time", ""]), p),
     ["column 2 has an empty name"]),
    (lambda p: pq.write_table(pa.table({"time": [0.0], "s": ["abc"]}), p),
     ["column 's'", "is not a number"]),
    # float64 holds every integer up to 2^53 only (issue 19, item 16)
    (lambda p: pq.write_table(pa.table({"time": pa.array([0, 2**53 + 1], pa.int64())}), p),
     ["column 'time': integer 9007199254740993 in data row 2 is beyond +-2^53"]),
    (lambda p: pq.write_table(pa.table({"t": pa.array([0, None, -2**53 - 5], pa.int64())}), p),
     ["column 't': integer -9007199254740997 in data row 3 is beyond +-2^53"]),
    (lambda p: pq.write_table(pa.table({"time": pa.array([2**64 - 1], pa.uint64())}), p),
     ["column 'time': integer 18446744073709551615 in data row 1", "seconds, not nano"]),
])
def test_bad_parquet_files_name_file_and_column(tmp_path, make, fragments):
    p = tmp_path / "bad.parquet"
    make(p)
    with pytest.raises(DataError) as info:
        read_csv(p)
    msg = str(info.value)
    assert str(p) in msg and "\n" not in msg
    for fragment in fragments:
        assert fragment in msg


def test_parquet_integers_up_to_2_53_read_exactly(tmp_path):
    p = tmp_path / "ints.parquet"
    pq.write_table(pa.table({"a": pa.array([-2**53, 2**53, None], pa.int64()),
                             "b": pa.array([2**53, 0, 1], pa.uint64())}), p)
    data = read_csv(p)
    np.testing.assert_array_equal(data["a"], [-9007199254740992.0, 9007199254740992.0, np.nan])
    np.testing.assert_array_equal(data["b"], [9007199254740992.0, 0.0, 1.0])


def test_parquet_write_refuses_bad_columns_and_leaves_nothing(tmp_path):
    p = tmp_path / "out.parquet"
    with pytest.raises(DataError, match=r"different lengths.*'a': 3.*'b': 2"):
        write_csv(p, {"a": [1, 2, 3], "b": [1, 2]})
    with pytest.raises(DataError, match="column 'a' is not numeric"):
        write_csv(p, {"a": [1.0, "x"]})
    assert os.listdir(tmp_path) == []


def test_parquet_failure_mid_write_keeps_previous_file(tmp_path, monkeypatch):
    p = write_csv(tmp_path / "out.parquet", {"a": [1.0, 2.0]})
    before = p.read_bytes()

    def half_then_fail(table, where, **kw):
        where.write(b"PAR1 half a file")
        raise OSError("No space left on device")

    monkeypatch.setattr(pq, "write_table", half_then_fail)
    with pytest.raises(OSError, match="No space"):
        write_csv(p, {"a": [3.0, 4.0]})
    assert p.read_bytes() == before
    assert os.listdir(tmp_path) == ["out.parquet"]


def test_cli_runs_on_parquet_like_on_csv(tmp_path, monkeypatch, capsys):
    """``fmukf run`` reads Parquet data and writes Parquet estimates equal to the CSV ones."""
    from fmukf.examples import double_pendulum
    from fmukf.simulate import simulate
    from fmukf.spec import FilterSpec

    monkeypatch.chdir(tmp_path)
    shutil.copy(double_pendulum(), "crane.fmu")
    FilterSpec.from_fmu("crane.fmu", algorithm="ukf", sample_time=0.05).save("filter.toml")
    table = simulate("crane.fmu", stop=0.3, sample_time=0.05, inputs={"u": 1.0},
                     noise={"s": 0.01, "phi": 0.01}, seed=0)
    write_csv("meas.csv", table)
    write_csv("meas.parquet", table)
    assert main(["run", "filter.toml", "meas.csv", "-o", "est.csv"]) == 0
    assert main(["run", "filter.toml", "meas.parquet", "-o", "est.parquet"]) == 0
    a, b = read_csv("est.csv"), read_csv("est.parquet")
    assert list(a) == list(b) and len(a["time"]) == 7
    for name in a:
        np.testing.assert_array_equal(a[name], b[name])
    capsys.readouterr()


# ---- one grammar of numbers in both readers (issue 19, item 17) ----------------------------
GOOD_CELLS = ["1.5", " -2e-3 ", "\t+.5", "1.", "00012", "1E+05", "inf", "-Infinity", "+INF",
              "NAN", "-nan", "+NaN", "", "  ", "5e-324", "2.4703282292062328e-324", "1e400",
              "-1e-400", "1.7976931348623159e308", "0." + "0" * 300 + "1", "9" * 400]
BAD_CELLS = ["nan(123)", "nan()", "NaN(0x1)", "1_000", "1_0.5", "\u0661\u0662\u0663",
             "\uff11\uff12\uff13", "\u0967", "0x10", "1.5\xa0", "\u20031.5", "1.5\x0c",
             "snan", "nana", "infinit", "infinityy", "1e", "e5", ".", "-", "+-1", "1.2.3",
             "1 000", "1d5", "1;5", "\u0130nf", "\u212a"]


def _expected(cell: str) -> float:
    """The value the documented grammar gives a good cell: Python's float of it."""
    word = cell.strip(" \t")
    return float("nan") if word.lower() in ("", "nan", "+nan", "-nan") else float(word)


def _outcome(read, path):
    try:
        return read(path)
    except DataError as exc:
        return str(exc)


@pytest.mark.parametrize("cell", GOOD_CELLS + BAD_CELLS)
def test_both_readers_take_the_same_numbers_and_refuse_the_same_cells(tmp_path, monkeypatch,
                                                                     cell):
    path = tmp_path / "m.csv"
    path.write_text(f"time,x\n0,1\n0.1,{cell}\n0.2,3\n", encoding="utf-8")
    lines = _outcome(lambda p: fio._read_csv_lines(p, p.read_bytes()), path)
    monkeypatch.setattr(fio, "ARROW_MIN_BYTES", 0)
    arrow = _outcome(read_csv, path)
    if cell in BAD_CELLS:
        valid = "(valid: a decimal number in ASCII digits"
        assert lines == arrow == f"{path}, line 3, column 'x': {cell!r} is not a number " + \
            lines[lines.index(valid):], (lines, arrow)
    else:
        assert isinstance(lines, dict) and isinstance(arrow, dict), (lines, arrow)
        want = np.array([1.0, _expected(cell), 3.0])
        for got in (lines["x"], arrow["x"]):
            assert got.tobytes() == want.tobytes(), (cell, got)   # bit for bit, NaN included


def test_a_big_file_reads_alike_through_arrow_and_line_by_line(tmp_path):
    """From 2 MiB on read_csv takes Arrow; with nan(123) or 1_000 in it, the same error."""
    rows = "".join(f"{i * 0.01!r},{i % 7}.25\n" for i in range(200_000))
    for cell in ("nan(123)", "1_000", "-nan", "1e400"):
        path = tmp_path / "big.csv"
        path.write_text("time,x\n" + rows + f"2000,{cell}\n", encoding="utf-8")
        assert path.stat().st_size >= fio.ARROW_MIN_BYTES
        big = _outcome(read_csv, path)
        lines = _outcome(lambda p: fio._read_csv_lines(p, p.read_bytes()), path)
        if isinstance(lines, str):
            assert big == lines and f"line 200002, column 'x': {cell!r} is not a number" in big
        else:
            assert isinstance(big, dict), big
            assert big["x"][-1:].tobytes() == np.array([_expected(cell)]).tobytes()
            np.testing.assert_array_equal(big["x"], lines["x"])


@pytest.mark.parametrize("big", [False, True], ids=["small", "arrow-sized"])
def test_a_cell_over_128_kib_is_one_clear_error(tmp_path, big):
    """A valid number of 200 000 digits: refused by both readers, naming the line."""
    pad = "".join(f"{i},{i}\n" for i in range(250_000)) if big else ""
    path = tmp_path / "long.csv"
    path.write_text("time,x\n" + pad + "1e9,0." + "0" * 200_000 + "1\n", encoding="utf-8")
    assert (path.stat().st_size >= fio.ARROW_MIN_BYTES) == big
    with pytest.raises(DataError) as info:
        read_csv(path)
    msg = str(info.value)
    line = 2 + (250_000 if big else 0)
    assert msg.startswith(f"{path}, line {line}: a cell longer than 131072 characters"), msg
    assert "\n" not in msg and len(msg) < 400
