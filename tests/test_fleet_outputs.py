"""A fleet run's output folder: fmukf writes only into a folder marked as its own (or a
new or empty one), and ``--resume`` runs again a dataset whose data changed. One
one-worker local cluster for the whole module; the refusals need none (they come
before a cluster starts)."""

from __future__ import annotations

import hashlib
import os
import shutil
from pathlib import Path

import pytest

from fmukf.cli import main
from fmukf.errors import DataError
from fmukf.fleet import run_fleet
from fmukf.fleet.folder import MARKER, SIGNATURE
from fmukf.fleet.summary import read_summary

pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning")

STOP = 1.0


@pytest.fixture(scope="module")
def case(tmp_path_factory):
    """crane.fmu, filter.toml (EKF at 0.05 s) and four simulated logs: a, b, c and
    changed (another seed, for b)."""
    from conftest import crane_cli_folder

    from fmukf.io import write_csv
    from fmukf.simulate import simulate

    d = crane_cli_folder(tmp_path_factory.mktemp("outputs"), "ekf", STOP)
    for seed, name in enumerate(("a", "b", "c", "changed"), start=1):
        table = simulate(d / "crane.fmu", stop=STOP, sample_time=0.05,
                         inputs={"u": f"sine(amplitude={seed}, frequency=0.5)"},
                         noise={"s": 0.01, "phi": 0.01}, seed=seed)
        write_csv(d / f"{name}.csv", table)
    return d


@pytest.fixture(scope="module")
def client():
    from fmukf.fleet.cluster import fleet_client

    with fleet_client(workers=1) as c:
        yield c


def _data(case: Path, folder: Path) -> Path:
    folder.mkdir()
    for name in ("a", "b", "c"):
        shutil.copy(case / f"{name}.csv", folder / f"{name}.csv")
    return folder


def _tree(folder: Path) -> dict[str, bytes]:
    return {p.relative_to(folder).as_posix(): p.read_bytes()
            for p in sorted(folder.rglob("*")) if p.is_file()}


def test_a_folder_that_is_not_a_fleet_folder_of_fmukf_is_refused_and_left_as_it_was(
        case, tmp_path, capsys):
    """A user's folder holding a summary.csv and an estimates/a.csv of its own: the fleet
    run (and ``--resume``) is refused with one line naming the folder and what would do,
    before a cluster starts, and every file stays as it was; so with a marker that is a
    link, or a file of that name that fmukf did not write."""
    data = _data(case, tmp_path / "data")
    docs = tmp_path / "mydocs"
    (docs / "estimates").mkdir(parents=True)
    (docs / "summary.csv").write_text("my budget,2026\nrent,1200\n")
    (docs / "estimates" / "a.csv").write_text("my own estimate\n")
    (docs / "notes.txt").write_text("keep me\n")
    before = _tree(docs)
    spec = str(case / "filter.toml")
    for resume in ([], ["--resume"]):
        status = main(["run", spec, str(data), "-o", str(docs), "--workers", "1", *resume],
                      isolate=False)
        err = capsys.readouterr().err
        assert status == 1, err
        (line,) = err.splitlines()
        assert f"-o {docs}: the folder exists and is not a fleet folder of fmukf" in line
        assert f"holds no {MARKER}" in line and "new or empty folder" in line
        assert ("--resume continues only a folder a fleet run of fmukf made" in line) == \
            bool(resume)
        assert _tree(docs) == before
    (tmp_path / "elsewhere.txt").write_text(f"{SIGNATURE}\n")
    os.symlink(tmp_path / "elsewhere.txt", docs / MARKER)
    with pytest.raises(DataError, match=rf"{MARKER} is not a regular file"):
        run_fleet(spec, [data], docs, workers=1, echo=str)
    (docs / MARKER).unlink()
    (docs / MARKER).write_text("something else\n")
    with pytest.raises(DataError, match=rf"{MARKER} is not the marker fmukf writes"):
        run_fleet(spec, [data], docs, workers=1, resume=True, echo=str)
    (docs / MARKER).unlink()
    assert _tree(docs) == before


def test_a_new_or_empty_folder_is_marked_and_a_marked_one_is_used_again(case, client,
                                                                        tmp_path):
    """The run marks the folder it makes, and an empty one it adopts, with a file whose
    first line says fmukf made it; a run into the marked folder (again, or resumed)
    replaces its own outputs."""
    data = _data(case, tmp_path / "data")
    spec = case / "filter.toml"
    empty = tmp_path / "empty"
    empty.mkdir()
    for out in (tmp_path / "new", empty):
        result = run_fleet(spec, [data], out, client=client, echo=str)
        assert result.failed == 0 and result.ran == 3
        marker = out / MARKER
        assert marker.is_file() and not marker.is_symlink()
        assert marker.read_text().splitlines()[0] == SIGNATURE
        assert sorted(p.name for p in out.iterdir()) == [MARKER, "estimates", "summary.csv",
                                                         "summary.parquet"]
    again = run_fleet(spec, [data / "a.csv"], empty, client=client, echo=str)
    assert (again.ran, again.failed) == (1, 0)
    assert [r["dataset"] for r in read_summary(empty)] == ["a"]


def test_resume_runs_again_exactly_the_dataset_whose_file_changed(case, client, tmp_path):
    """b.csv replaced by another log between two runs (its modification time set back to
    the old one): ``--resume`` estimates b again, its estimates those of a single run of
    the new file, and leaves a and c (and their files) alone; each summary row holds the
    SHA-256 of its file as ``sha256sum`` computes it."""
    data = _data(case, tmp_path / "data")
    spec = case / "filter.toml"
    out = tmp_path / "out"
    first = run_fleet(spec, [data], out, client=client, echo=str)
    assert (first.ran, first.skipped, first.failed) == (3, 0, 0)
    digests = {n: hashlib.sha256((data / f"{n}.csv").read_bytes()).hexdigest()
               for n in ("a", "b", "c")}
    first_rows = {r["dataset"]: r for r in read_summary(out)}
    kept = {n: (out / "estimates" / f"{n}.csv").stat() for n in ("a", "c")}
    old_b = (out / "estimates" / "b.csv").read_bytes()
    stamp = (data / "b.csv").stat()
    shutil.copy(case / "changed.csv", data / "b.csv")
    os.utime(data / "b.csv", ns=(stamp.st_atime_ns, stamp.st_mtime_ns))
    assert (data / "b.csv").stat().st_size != stamp.st_size or \
        (data / "b.csv").read_bytes() != (case / "b.csv").read_bytes()
    second = run_fleet(spec, [data], out, client=client, resume=True, echo=str)
    assert (second.ran, second.skipped, second.failed) == (1, 2, 0)
    assert main(["run", str(spec), str(data / "b.csv"), "-o", str(tmp_path / "single.csv")],
                isolate=False) == 0
    new_b = (out / "estimates" / "b.csv").read_bytes()
    assert new_b == (tmp_path / "single.csv").read_bytes() and new_b != old_b
    for name, stat in kept.items():
        now = (out / "estimates" / f"{name}.csv").stat()
        assert (now.st_ino, now.st_mtime_ns) == (stat.st_ino, stat.st_mtime_ns), name
    rows = {r["dataset"]: r for r in read_summary(out)}
    assert sorted(rows) == ["a", "b", "c"] and all(r["status"] == "ok" for r in rows.values())
    assert {n: r.get("input_sha256") for n, r in first_rows.items()} == digests
    assert rows["b"]["input_sha256"] == hashlib.sha256(
        (case / "changed.csv").read_bytes()).hexdigest()
    assert rows["a"] == first_rows["a"] and rows["c"] == first_rows["c"]


def test_a_units_digest_changes_with_its_folder_and_only_its_own(tmp_path):
    """A unit of a partitioned Parquet dataset is keyed by the files under its folder:
    rewriting one unit's rows changes its digest and not the other unit's."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    from fmukf.fleet.datasets import expand_inputs

    table = pa.table({"unit": ["x", "x", "y"], "time": [0.0, 1.0, 0.0], "s": [1.0, 2.0, 3.0]})
    pq.write_to_dataset(table, tmp_path / "fleet", partition_cols=["unit"])
    before = {d.name: d.digest() for d in expand_inputs([tmp_path / "fleet"])}
    (part,) = (tmp_path / "fleet" / "unit=x").iterdir()
    pq.write_table(pa.table({"time": [0.0, 1.0], "s": [1.0, 2.5]}), part)
    after = {d.name: d.digest() for d in expand_inputs([tmp_path / "fleet"])}
    assert after["y"] == before["y"] and after["x"] != before["x"]
