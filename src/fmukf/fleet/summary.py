"""The fleet summary: one row per dataset, NIS outliers across the fleet, resume.

``summary.csv`` and ``summary.parquet`` hold the same rows: the dataset, its status
(``ok`` / ``failed``) and one-line error, the input and estimates files, the
``path`` that ran the filter (``compiled core`` or ``python``), the
figures of :meth:`fmukf.estimator_run.EstimatorRun.summary` (samples, mean NIS and its
degrees of freedom, share inside the 95 % chi-square interval, gated updates,
log-likelihood, and with the truth known mean NEES and ``rmse:<state>`` after
settling), ``nis_outlier``, the run time, the worker, warnings, ``run_key`` (a
hash of the spec, the FMU and the run options) and ``input_sha256`` (the SHA-256 of the
dataset's content, :meth:`fmukf.fleet.datasets.Dataset.digest`: for a file, of its
bytes, as ``sha256sum`` prints it): ``--resume`` keeps only rows of the same run key
whose dataset has the same digest now.

A dataset is a NIS outlier when its mean NIS is far from the fleet's: with
``x_i = log(mean NIS_i)`` over the datasets that ran, the modified z-score
``0.6745 (x_i - median x) / MAD`` exceeds 3.5 in magnitude (Iglewicz & Hoaglin,
How to Detect and Handle Outliers, 1993, sec. 3.3). The logarithm makes a filter
that is twice too confident as odd as one that is twice too cautious.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from fmukf.io import atomic_open

__all__ = ["SUMMARY_CSV", "SUMMARY_PARQUET", "DIGEST_COLUMN", "mark_outliers", "write_summary",
           "read_summary", "OUTLIER_Z", "OUTLIER_MIN_DATASETS"]

SUMMARY_CSV = "summary.csv"
SUMMARY_PARQUET = "summary.parquet"
OUTLIER_Z = 3.5
"""Modified z-score beyond which a dataset's mean NIS marks it an outlier."""
OUTLIER_MIN_DATASETS = 5
"""Fewer datasets that ran than this mark no outliers (no fleet to compare with)."""

HEAD = ("dataset", "status", "error", "input", "estimates", "path", "samples", "mean_nis",
        "nis_dof", "nis_in_95", "nis_outlier", "gated", "log_likelihood", "mean_nees",
        "nees_in_95", "settle_time")
DIGEST_COLUMN = "input_sha256"
"""The summary column of each dataset's content digest (what ``--resume`` compares)."""
TAIL = ("run_time_s", "worker", "warnings", "run_key", DIGEST_COLUMN)
TEXT_COLUMNS = ("dataset", "status", "error", "input", "estimates", "path", "worker", "warnings",
                "run_key", DIGEST_COLUMN)
FLAG_COLUMNS = ("nis_outlier",)
COUNT_COLUMNS = ("samples", "nis_dof", "gated")
DROPPED_FIGURES = ("algorithm", "gated_rows", "path_reason")
"""Figures of the per-dataset summary not kept (the spec's algorithm; the row list; the
path's reason, which ``fmukf run`` on one dataset prints)."""


def mark_outliers(rows: Sequence[dict[str, Any]]) -> None:
    """Set ``nis_outlier`` in each row (None where the dataset did not run)."""
    x = {i: math.log(r["mean_nis"]) for i, r in enumerate(rows)
         if r.get("status") == "ok" and isinstance(r.get("mean_nis"), float)
         and math.isfinite(r["mean_nis"]) and r["mean_nis"] > 0}
    values = np.array(list(x.values()))
    mad = float(np.median(np.abs(values - np.median(values)))) if values.size else 0.0
    for i, r in enumerate(rows):
        if i not in x:
            r["nis_outlier"] = None
        elif values.size < OUTLIER_MIN_DATASETS or mad == 0.0:
            r["nis_outlier"] = False
        else:
            r["nis_outlier"] = bool(abs(0.6745 * (x[i] - np.median(values)) / mad) > OUTLIER_Z)


def columns_of(rows: Iterable[Mapping[str, Any]]) -> list[str]:
    """The summary's columns: the fixed head, ``rmse:*`` and other figures, the tail."""
    extra: list[str] = []
    for r in rows:
        extra += [k for k in r if k not in HEAD and k not in TAIL and k not in extra]
    return [*HEAD, *sorted(extra), *TAIL]


def _cell(value) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return ""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value)
    return str(value)


def write_summary(folder: Path, rows: Sequence[dict[str, Any]]) -> list[Path]:
    """Write ``summary.csv`` and ``summary.parquet`` into ``folder``, atomically."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    columns = columns_of(rows)
    with atomic_open(folder / SUMMARY_CSV, "w") as fh:
        writer = csv.writer(fh, lineterminator="\n")
        writer.writerow(columns)
        writer.writerows([_cell(r.get(c)) for c in columns] for r in rows)
    arrays = {}
    for c in columns:
        kind = pa.string() if c in TEXT_COLUMNS else pa.bool_() if c in FLAG_COLUMNS \
            else pa.float64()
        values = [r.get(c) for r in rows]
        if kind == pa.float64():
            values = [None if v is None else float(v) for v in values]
        arrays[c] = pa.array(values, type=kind)
    with atomic_open(folder / SUMMARY_PARQUET, "wb") as fh:
        pq.write_table(pa.table(arrays), fh)
    return [folder / SUMMARY_CSV, folder / SUMMARY_PARQUET]


def read_summary(folder: Path) -> list[dict[str, Any]]:
    """The rows of ``folder/summary.csv`` (empty when there is none), typed as written."""
    path = folder / SUMMARY_CSV
    if not path.is_file():
        return []
    rows = []
    with open(path, newline="", encoding="utf-8") as fh:
        for raw in csv.DictReader(fh):
            row: dict[str, Any] = {}
            for key, text in raw.items():
                if key is None:
                    continue
                if key in TEXT_COLUMNS:
                    row[key] = text or ""
                elif text in ("", None):
                    row[key] = None
                elif key in FLAG_COLUMNS:
                    row[key] = text == "true"
                elif key in COUNT_COLUMNS:
                    row[key] = int(float(text))
                else:
                    try:
                        row[key] = float(text)
                    except ValueError:
                        row[key] = None
            rows.append(row)
    return rows
