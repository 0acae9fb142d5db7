"""Property-based fuzzing of what fmukf reads from users: specs, CSV, Parquet, FMU archives.

Every input, however mutated, either works or raises one of fmukf's own errors
(:class:`fmukf.errors.FmukfError`) with a one-line message: never another exception
type, a traceback in the message, a hang, or (CSV) a result that differs between the
line-by-line reader and the Arrow reader. The inputs start from real ones: the crane's
spec as ``fmukf init`` writes it, tables ``write_csv`` writes, the crane FMU's archive.

Runs are reproducible (``derandomize=True``, no example database) and bounded: under a
minute in all on a 2-core machine. Examples that once failed are kept as ``@example``s.
"""

from __future__ import annotations

import contextlib
import io
import itertools
import os
import shutil
import signal
import struct
import zipfile
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from fmukf import io as fio
from fmukf.errors import FmukfError

pytestmark = pytest.mark.filterwarnings("ignore::fmukf.fmu.description.FmuValidationWarning")

_SCALE = float(os.environ.get("FMUKF_FUZZ_SCALE", "1"))
"""More examples for a longer hunt (``FMUKF_FUZZ_SCALE=20``; ``FMUKF_FUZZ_RANDOM=1`` draws
new ones each run); the suite runs the default, reproducibly."""
FUZZ = dict(derandomize=not os.environ.get("FMUKF_FUZZ_RANDOM"), database=None,
            deadline=10_000, print_blob=True,
            suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])


def examples(n: int) -> int:
    return max(1, int(n * _SCALE))
HANG_S = 30
"""Seconds one example may take before it counts as a hang."""


class Hang(BaseException):
    """One example ran past :data:`HANG_S` (a BaseException: no ``except Exception`` in the
    code under test may turn it into an error of its own)."""


@contextlib.contextmanager
def bounded(seconds: float = HANG_S):
    def alarm(signum, frame):
        raise Hang(f"no answer within {seconds} s")

    previous = signal.signal(signal.SIGALRM, alarm)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)


def outcome(call):
    """``("ok", value)`` or ``("error", message)`` for an :class:`FmukfError` with a clear
    one-line message; any other exception fails the test as it is."""
    with bounded():
        try:
            return "ok", call()
        except FmukfError as exc:
            message = str(exc)
            assert message.strip() and "\n" not in message and "Traceback" not in message, \
                message
            return "error", message


_counter = itertools.count()


def fresh(folder: Path, name: str) -> Path:
    """A new path in ``folder`` for one example (hypothesis runs many per test)."""
    path = folder / f"{next(_counter)}-{name}"
    return path


@pytest.fixture(scope="module")
def base(tmp_path_factory, crane_fmu2):
    """A folder with crane.fmu and filter.toml as ``fmukf init crane.fmu`` writes them."""
    from fmukf.spec import FilterSpec

    folder = tmp_path_factory.mktemp("fuzz")
    shutil.copy(crane_fmu2, folder / "crane.fmu")
    FilterSpec.from_fmu(folder / "crane.fmu").save(folder / "filter.toml")
    return folder


# ---- mutations of text ----------------------------------------------------------------------
TOML_VALUES = ["0", "-0.0", "1e-300", "1e300", "1e-400", "1e400", "nan", "inf", "-inf",
               "10" + "0" * 400, "-1", "0x10", "1_000", '""', '"x"', "'''a\nb'''", "true",
               "[]", "[1, 2]", "[[1]]", "{}", "{a = 1}", "1979-05-27", "07:32:00",
               '"\\u0000"', '"\U0001F600"', "1.5", "2", "[1e300, -1e300]", '"fmukf:nothing"',
               '"/dev/zero"', '"../../etc/passwd"', '"crane.fmu"']
TOML_BITS = ["[", "]", "[[", "]]", "=", '"', "'", "#", "\n", ",", ".", "{", "}", "\\", " ",
             "\t", "\r", "\x00", "\ufeff", "\u00e9", "states", "outputs", "filter",
             "options", "Q", "R", "P0", "init", "alpha", "gate", "min", "max", "column"]


@st.composite
def mutated_spec(draw, text: str) -> str:
    lines = text.split("\n")
    for _ in range(draw(st.integers(1, 4))):
        op = draw(st.sampled_from(["value", "value", "bits", "delete", "duplicate", "option"]))
        i = draw(st.integers(0, len(lines) - 1))
        if op == "value" and "=" in lines[i]:
            key = lines[i].split("=", 1)[0]
            lines[i] = key + "= " + draw(st.sampled_from(TOML_VALUES))
        elif op == "bits":
            line = lines[i]
            j = draw(st.integers(0, len(line)))
            k = draw(st.integers(j, min(len(line), j + 4)))
            bits = draw(st.lists(st.sampled_from(TOML_BITS) | st.text(max_size=3), max_size=3))
            lines[i] = line[:j] + "".join(bits) + line[k:]
        elif op == "delete" and len(lines) > 1:
            del lines[i]
        elif op == "duplicate":
            lines.insert(i, lines[i])
        elif op == "option":
            key = draw(st.sampled_from(["alpha", "beta", "kappa", "gate", "joseph", "repair",
                                        "gate_mode", "nonsense"]))
            at = next((n for n, ln in enumerate(lines) if ln.startswith("[filter.options]")),
                      None)
            if at is not None:
                lines.insert(at + 1, f"{key} = {draw(st.sampled_from(TOML_VALUES))}")
    return "\n".join(lines)


def test_mutated_specs_parse_or_name_what_is_wrong(base):
    from fmukf.spec import FilterSpec

    text = (base / "filter.toml").read_text()

    @settings(max_examples=examples(300), **FUZZ)
    @given(mutated_spec(text))
    @example(text.replace("init = 0.0 # m\n", "init = 1" + "0" * 400 + "\n", 1))  # OverflowError
    @example(text.replace("m_load = 20.0", "m_load = 0x" + "f" * 4000, 1))        # > 4300 digits
    @example(text.replace('mode = "auto"', 'mode = {a = 1, a = 2}', 1))  # KeyAlreadyPresent
    def check(mutated):
        kind, _ = outcome(lambda: FilterSpec.from_toml(mutated, base_dir=base,
                                                       source=base / "filter.toml"))
        assert kind in ("ok", "error")

    check()


def test_spec_files_of_mutated_bytes_load_or_name_the_file(base):
    from fmukf.spec import FilterSpec

    raw = (base / "filter.toml").read_bytes()

    @settings(max_examples=examples(120), **FUZZ)
    @given(st.data())
    @example(data=None)
    def check(data):
        if data is None:        # a spec that is not UTF-8 (issue 19, item 16)
            mutated = raw.replace(b"# fmukf", b"# fmukf \xff\xfe", 1)
        else:
            mutated = bytearray(raw)
            for _ in range(data.draw(st.integers(1, 8))):
                i = data.draw(st.integers(0, len(mutated) - 1))
                mutated[i] = data.draw(st.integers(0, 255))
            mutated = bytes(mutated)
        path = fresh(base, "filter.toml")
        path.write_bytes(mutated)
        kind, message = outcome(lambda: FilterSpec.load(path, check_fmu=True))
        if kind == "error" and data is None:
            assert str(path) in message and "UTF-8" in message, message

    check()


# ---- CSV: both readers alike ----------------------------------------------------------------
NUMBERISH = "0123456789+-.eEnNaAiIfFtTyY \t_()xX\"',;#\u0661\uff11\xa0\u2003\x0c"


def float_cells():
    return st.floats(allow_nan=True, allow_infinity=True).map(repr)


def odd_cells():
    return (st.sampled_from(["", " ", "nan", "-NaN", "inf", "-Infinity", "1e400", "1_000",
                             "nan(1)", "1.", ".5", "+.5e-3", "0x1p3", "\u0661", "1,2",
                             '"1.5"', '"1"5', '""', "1e", "#1", "0" * 50 + "1"])
            | st.text(alphabet=NUMBERISH, max_size=8)
            | st.text(max_size=4))


@st.composite
def csv_files(draw):
    ncol = draw(st.integers(1, 4))
    names = draw(st.lists(st.sampled_from(["time", "s", "phi", "u", "a,b", " x ", "y"]),
                          min_size=ncol, max_size=ncol, unique=True))
    odd = draw(st.booleans())
    cell = odd_cells() | float_cells() if odd else float_cells()
    rows = draw(st.lists(st.lists(cell, min_size=ncol, max_size=ncol), max_size=12))
    header = ",".join(f'"{n}"' if "," in n else n for n in names)
    lines = [header] + [",".join(r) for r in rows]
    for _ in range(draw(st.integers(0, 2))):          # comments, blank lines
        at = draw(st.integers(0, len(lines)))
        lines.insert(at, draw(st.sampled_from(["# note", "  # note, 3", "", "   ", "\t"])))
    end = draw(st.sampled_from(["\n", "\r\n", "\r"]))
    text = end.join(lines) + draw(st.sampled_from([end, ""]))
    bom = draw(st.sampled_from(["", "\ufeff"]))
    return (bom + text).encode("utf-8"), names, rows, odd


@contextlib.contextmanager
def arrow_for_every_size():
    saved = fio.ARROW_MIN_BYTES
    fio.ARROW_MIN_BYTES = 0
    try:
        yield
    finally:
        fio.ARROW_MIN_BYTES = saved


def same(a, b) -> bool:
    """Two outcomes alike: the same error message, or the same columns bit for bit."""
    if a[0] != b[0]:
        return False
    if a[0] == "error":
        return a[1] == b[1]
    return list(a[1]) == list(b[1]) and all(
        a[1][k].tobytes() == b[1][k].tobytes() for k in a[1])


def test_csv_readers_agree_on_every_file(tmp_path_factory):
    folder = tmp_path_factory.mktemp("csv")
    parsed_by_arrow = []

    @settings(max_examples=examples(500), **FUZZ)
    @given(csv_files())
    @example((b"time,x\n0,nan(123)\n", ["time", "x"], [["0", "nan(123)"]], True))
    @example((b"time,x\n0,1_000\n", ["time", "x"], [["0", "1_000"]], True))
    @example(("time,x\n0,\u0661\n".encode(), ["time", "x"], [["0", "\u0661"]], True))
    @example((b"time,x\n0,1\r# c\r0.1,2\n# d\n", ["time", "x"], [], True))  # lone CRs
    def check(generated):
        data, names, rows, odd = generated
        path = fresh(folder, "m.csv")
        path.write_bytes(data)
        lines = outcome(lambda: fio._read_csv_lines(path, path.read_bytes()))
        with arrow_for_every_size():
            arrow = outcome(lambda: fio.read_csv(path))
        assert same(lines, arrow), (data, lines, arrow)
        if outcome(lambda: fio._read_csv_arrow(path)) not in (("ok", None),):
            parsed_by_arrow.append(path.name)
        if not odd and rows and lines[0] == "ok":   # repr of floats: read back bit for bit
            want = np.array([[float(c) for c in r] for r in rows])
            got = np.column_stack([lines[1][n.strip()] for n in names])
            assert np.array_equal(got, want, equal_nan=True)
        path.unlink()

    check()
    assert len(parsed_by_arrow) >= examples(500) // 10  # Arrow itself read a fair share


# ---- Parquet --------------------------------------------------------------------------------
PARQUET_TYPES = [pa.int8(), pa.int16(), pa.int32(), pa.int64(), pa.uint8(), pa.uint32(),
                 pa.uint64(), pa.float16(), pa.float32(), pa.float64(), pa.bool_(),
                 pa.string(), pa.null(), pa.decimal128(10, 3), pa.timestamp("ns"),
                 pa.date32(), pa.list_(pa.float64()), pa.dictionary(pa.int8(), pa.string())]


def column_of(kind, draw, n):
    if pa.types.is_integer(kind):
        lo, hi = ((-(1 << (kind.bit_width - 1)), (1 << (kind.bit_width - 1)) - 1)
                  if pa.types.is_signed_integer(kind) else (0, (1 << kind.bit_width) - 1))
        values = draw(st.lists(st.none() | st.integers(lo, hi) |
                               st.sampled_from([v for v in (0, 2**53, 2**53 + 1, -2**53 - 1)
                                                if lo <= v <= hi]),
                               min_size=n, max_size=n))
    elif kind == pa.float16():
        values = [None if v is None else np.float16(v) for v in draw(st.lists(
            st.none() | st.floats(width=16), min_size=n, max_size=n))]
    elif pa.types.is_floating(kind):
        width = 32 if kind == pa.float32() else 64
        values = draw(st.lists(st.none() | st.floats(width=width), min_size=n, max_size=n))
    elif kind == pa.bool_():
        values = draw(st.lists(st.none() | st.booleans(), min_size=n, max_size=n))
    elif kind == pa.null():
        values = [None] * n
    elif pa.types.is_dictionary(kind):
        return pa.array(draw(st.lists(st.sampled_from(["a", "b"]), min_size=n, max_size=n)),
                        pa.string()).dictionary_encode()
    elif pa.types.is_list(kind):
        values = [[1.0]] * n
    elif pa.types.is_decimal(kind):
        import decimal
        values = [decimal.Decimal("1.5")] * n
    elif pa.types.is_timestamp(kind) or pa.types.is_date(kind):
        values = list(range(n))
        return pa.array(values, pa.int64() if pa.types.is_timestamp(kind) else
                        pa.int32()).cast(kind)
    else:
        values = draw(st.lists(st.text(max_size=3), min_size=n, max_size=n))
    return pa.array(values, kind)


@st.composite
def parquet_tables(draw):
    n = draw(st.integers(0, 6))
    ncol = draw(st.integers(0, 4))
    kinds = draw(st.lists(st.sampled_from(PARQUET_TYPES), min_size=ncol, max_size=ncol))
    names = draw(st.lists(st.sampled_from(["time", "s", "", " ", "s", "\u00e9", "a.b"]),
                          min_size=ncol, max_size=ncol))
    arrays = [column_of(k, draw, n) for k in kinds]
    return pa.Table.from_arrays(arrays, names=names)


@settings(max_examples=examples(240), **FUZZ)
@given(parquet_tables())
def test_parquet_tables_of_any_type_read_or_name_the_column(tmp_path_factory, table):
    path = fresh(tmp_path_factory.getbasetemp(), "t.parquet")
    pq.write_table(table, path)
    kind, value = outcome(lambda: fio.read_csv(path))
    if kind == "ok":        # every column numeric: each value is its float, exactly
        for name, column in zip(table.column_names, table.columns):
            want = [np.nan if v is None else float(v) for v in column.to_pylist()]
            assert np.array_equal(value[name], np.array(want, dtype=float), equal_nan=True)
            assert all(v is None or abs(float(v)) <= 2**53 or not pa.types.is_integer(
                column.type) for v in column.to_pylist())
    path.unlink()


@pytest.fixture(scope="module")
def parquet_bytes(tmp_path_factory):
    path = tmp_path_factory.mktemp("pq") / "t.parquet"
    rng = np.random.default_rng(1)
    fio.write_csv(path, {"time": np.arange(20) * 0.1, "s": rng.standard_normal(20),
                         "phi": np.r_[np.nan, rng.standard_normal(19)]})
    return path.read_bytes()


def test_parquet_files_of_mutated_bytes_read_or_name_the_file(tmp_path_factory,
                                                              parquet_bytes):
    @settings(max_examples=examples(300), **FUZZ)
    @given(st.data())
    @example(data=None)     # a column name that is not UTF-8: pyarrow's UnicodeDecodeError
    def check(data):
        raw = bytearray(parquet_bytes)
        if data is None:
            raw = bytearray(parquet_bytes.replace(b"phi", b"\x80hi"))
            path = fresh(tmp_path_factory.getbasetemp(), "m.parquet")
            path.write_bytes(bytes(raw))
            kind, message = outcome(lambda: fio.read_csv(path))
            assert kind == "error" and "is not a readable Parquet file" in message, message
            return
        op = data.draw(st.sampled_from(["flip", "flip", "truncate", "footer"]))
        if op == "truncate":
            raw = raw[:data.draw(st.integers(0, len(raw) - 1))]
        else:   # the footer (metadata) is where a reader meets sizes and offsets
            lo = len(raw) - 200 if op == "footer" else 0
            for _ in range(data.draw(st.integers(1, 6))):
                i = data.draw(st.integers(max(lo, 0), len(raw) - 1))
                raw[i] = data.draw(st.integers(0, 255))
        path = fresh(tmp_path_factory.getbasetemp(), "m.parquet")
        path.write_bytes(bytes(raw))
        outcome(lambda: fio.read_csv(path))
        path.unlink()

    check()


# ---- FMU archives ---------------------------------------------------------------------------
def zip_regions(raw: bytes) -> tuple[int, int]:
    """Offsets of the central directory and of the end record in ``raw``."""
    with zipfile.ZipFile(io.BytesIO(raw)) as zf:
        return zf.start_dir, raw.rfind(b"PK\x05\x06")


def test_fmu_archives_of_mutated_bytes_load_or_name_the_fmu(base):
    from fmukf.fmu.archive import FmuArchive
    from fmukf.fmu.description import read_description

    raw = (base / "crane.fmu").read_bytes()
    central, end = zip_regions(raw)

    @settings(max_examples=examples(300), **FUZZ)
    @given(st.data())
    def check(data):
        mutated = bytearray(raw)
        op = data.draw(st.sampled_from(["central", "central", "end", "local", "truncate",
                                        "field"]))
        if op == "truncate":
            mutated = mutated[:data.draw(st.integers(0, len(raw) - 1))]
        elif op == "field":     # one directory field (sizes, offsets, flags, method) set
            entry = data.draw(st.integers(0, 10))
            pos = central
            for _ in range(entry):
                n, m, k = struct.unpack_from("<HHH", mutated, pos + 28)
                pos += 46 + n + m + k
            offset, width = data.draw(st.sampled_from(
                [(8, 2), (10, 2), (20, 4), (24, 4), (28, 2), (42, 4), (16, 4)]))
            value = data.draw(st.sampled_from([0, 1, 9, 99, 0xFFFF, 0xFFFFFFFF, 1 << 31,
                                               len(raw), 2**32 - 30]))
            mutated[pos + offset:pos + offset + width] = \
                (value % (1 << (8 * width))).to_bytes(width, "little")
        else:
            lo, hi = {"central": (central, end), "end": (end, len(raw)),
                      "local": (0, central)}[op]
            for _ in range(data.draw(st.integers(1, 6))):
                i = data.draw(st.integers(lo, hi - 1))
                mutated[i] = data.draw(st.integers(0, 255))
        path = fresh(base, "m.fmu")
        path.write_bytes(bytes(mutated))

        def load():
            read_description(path)
            FmuArchive(path).close()

        outcome(load)
        path.unlink()

    check()


XML_EDITS = [
    ('fmiVersion="2.0"', 'fmiVersion="9.9"'), ('fmiVersion="2.0"', ""),
    ('valueReference="0"', 'valueReference="x"'), ('valueReference="1"', 'valueReference="-1"'),
    ('valueReference="1"', 'valueReference="99999999999999999999"'),
    ('derivative="1"', 'derivative="999"'), ('derivative="1"', 'derivative="x"'),
    ('derivative="1"', 'derivative="0"'), ('index="1"', 'index="0"'),
    ('index="2"', 'index="999"'), ("<Derivatives>", "<Derivatives><Unknown/>"),
    ("<ModelStructure>", ""), ("</ModelStructure>", ""), ('causality="output"', ""),
    ('causality="input"', 'causality="parameter"'), ("<Real", "<Integer"),
    ('start="', 'start="x'), ('start="', 'start="1e999'), ('name="', 'name="\u00e9'),
    ('modelIdentifier="', 'modelIdentifier="../'), ("<ModelExchange", "<CoSimulation"),
    ("<ModelExchange", "<Nothing"), ('numberOfEventIndicators="0"',
                                     'numberOfEventIndicators="-3"'),
    ('guid="', 'guid="\x00'), ("<ScalarVariable", "<ScalarVariable><ScalarVariable"),
    ("</fmiModelDescription>", "<a>" * 300 + "</a>" * 300 + "</fmiModelDescription>"),
    ("<?xml", '<!DOCTYPE x [<!ENTITY e "e">]><?xml'), ('variability="continuous"',
                                                       'variability="discrete"'),
    ('unit="', 'unit="&amp;'), ("<DefaultExperiment", "<DefaultExperiment stopTime=\"x\""),
]


def test_fmus_with_a_mutated_model_description_load_or_name_the_fmu(base):
    from fmukf.fmu.description import read_description

    with zipfile.ZipFile(base / "crane.fmu") as zf:
        members = {i.filename: zf.read(i) for i in zf.infolist()}
    md = members["modelDescription.xml"].decode()

    @settings(max_examples=examples(200), **FUZZ)
    @given(st.lists(st.tuples(st.sampled_from(XML_EDITS), st.integers(0, 5)), min_size=1,
                    max_size=4))
    def check(edits):
        text = md
        for (old, new), nth in edits:
            at = -1
            for _ in range(nth + 1):
                at = text.find(old, at + 1)
                if at < 0:
                    break
            if at >= 0:
                text = text[:at] + new + text[at + len(old):]
        path = fresh(base, "x.fmu")
        with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as zf:
            for name, content in members.items():
                zf.writestr(name, text if name == "modelDescription.xml" else content)
        outcome(lambda: read_description(path))
        path.unlink()

    check()
