"""A fleet's DATA operands as datasets, on real Parquet datasets written by pyarrow (no
cluster needed): the values of a ``unit`` partition are names, never numbers."""

from __future__ import annotations

import numpy as np
import pytest

from fmukf.errors import DataError
from fmukf.fleet.datasets import expand_inputs


def _write_units(folder, units: dict[str, dict[str, list[float]]]) -> None:
    """A Parquet dataset partitioned by ``unit`` (pyarrow's own layout): ``units`` maps a
    unit value (text) to its columns."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    parts = [pa.table({"unit": [unit] * len(cols["time"]), **cols})
             for unit, cols in units.items()]
    pq.write_to_dataset(pa.concat_tables(parts), folder, partition_cols=["unit"])


def test_units_1_and_01_are_two_datasets_each_with_its_own_rows(tmp_path):
    """``unit=1`` and ``unit=01``: pyarrow's Hive partitioning takes both for the integer
    1; they are two units, and each dataset holds exactly the rows written for it."""
    units = {"1": {"time": [0.0, 0.1, 0.2, 0.3, 0.4], "y": [1.0, 2.0, 3.0, 4.0, 5.0]},
             "01": {"time": [0.0, 0.5, 1.0], "y": [-1.0, -2.0, -3.0]}}
    _write_units(tmp_path / "fleet", units)
    assert sorted(p.name for p in (tmp_path / "fleet").iterdir()) == ["unit=01", "unit=1"]
    datasets = expand_inputs([tmp_path / "fleet"])
    assert [d.name for d in datasets] == ["01", "1"]
    assert [d.output_name for d in datasets] == ["01.parquet", "1.parquet"]
    for d in datasets:
        columns = d.payload()
        assert sorted(columns) == ["time", "y"], d.name
        for key, values in units[d.name].items():
            assert np.array_equal(columns[key], values), (d.name, key, columns[key])
    # a value pyarrow writes percent-escaped (a space, a slash) is its folder's text: a
    # file name, and the unit's rows
    _write_units(tmp_path / "named", {"plant 7": {"time": [0.0, 1.0], "y": [7.0, 8.0]},
                                      "a/b": {"time": [0.0], "y": [9.0]}})
    datasets = expand_inputs([tmp_path / "named"])
    assert [d.name for d in datasets] == ["a%2Fb", "plant%207"]
    assert [d.payload()["y"].tolist() for d in datasets] == [[9.0], [7.0, 8.0]]


def test_units_whose_names_differ_only_in_case_are_refused_naming_both_folders(tmp_path):
    """``unit=A`` and ``unit=a`` name estimates files ``A.parquet`` and ``a.parquet``,
    one file on a case-insensitive file system: refused, both folders named; likewise
    names equal after Unicode normalization (NFC and NFD of "é"), across operands."""
    _write_units(tmp_path / "fleet", {"A": {"time": [0.0], "y": [1.0]},
                                      "a": {"time": [0.0], "y": [2.0]}})
    if len(list((tmp_path / "fleet").iterdir())) != 2:
        pytest.skip("the test folder's file system does not tell case apart")
    with pytest.raises(DataError) as err:
        expand_inputs([tmp_path / "fleet"])
    message = str(err.value)
    assert "\n" not in message
    assert str(tmp_path / "fleet" / "unit=A") in message
    assert str(tmp_path / "fleet" / "unit=a") in message
    assert "case" in message and "rename one" in message
    (tmp_path / "one").mkdir()
    (tmp_path / "two").mkdir()
    composed, decomposed = "caf\u00e9", "cafe\u0301"
    (tmp_path / "one" / f"{composed}.csv").write_text("time,y\n0,1\n")
    (tmp_path / "two" / f"{decomposed}.csv").write_text("time,y\n0,1\n")
    with pytest.raises(DataError) as err:
        expand_inputs([tmp_path / "one", tmp_path / "two"])
    assert str(tmp_path / "one" / f"{composed}.csv") in str(err.value)
    assert str(tmp_path / "two" / f"{decomposed}.csv") in str(err.value)


def test_a_partition_folder_without_a_value_is_refused(tmp_path):
    _write_units(tmp_path / "fleet", {"x": {"time": [0.0], "y": [1.0]}})
    (tmp_path / "fleet" / "unit=").mkdir()
    with pytest.raises(DataError, match=r"unit=: a partition folder without a unit value"):
        expand_inputs([tmp_path / "fleet"])
