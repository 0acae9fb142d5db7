"""The fleet summary: one row per dataset, NIS outliers across the fleet, resume.

``summary.csv`` and ``summary.parquet`` hold the same rows: the dataset, its status
(``ok`` / ``failed``) and one-line error, the input and estimates files, the
``path`` that ran the filter (``compiled core`` or ``python``), the
figures of :meth:`fmukf.estimator_run.EstimatorRun.summary` (samples; mean NIS after
settling with its degrees of freedom, samples, 95 % bounds and the share inside the
per-sample interval; gated updates; log-likelihood; each estimated parameter's
``parameter:<p>`` / ``parameter_sd:<p>``; with the truth known mean NEES likewise and
``rmse:<state>`` after settling), ``nis_outlier``, the run time, the worker, warnings, ``run_key`` (a
hash of the spec, the FMU and the run options) and ``input_sha256`` (the SHA-256 of the
dataset's content, :meth:`fmukf.fleet.datasets.Dataset.digest`: for a file, of its
bytes, as ``sha256sum`` prints it): ``--resume`` keeps only rows of the same run key
whose dataset has the same digest now.

A dataset is a NIS outlier when its mean NIS is far from the fleet's: with
``x_i = log(mean NIS_i)`` over the datasets that ran, the modified z-score
``(x_i - median x) / s_i`` exceeds 3.5 in magnitude, with ``s_i = MAD / 0.6745``
(Iglewicz & Hoaglin, How to Detect and Handle Outliers, 1993, sec. 3.3) but at least
``sqrt(2 / (K_i m_i))``, the sd of a consistent filter's ``log(mean NIS)`` over the
dataset's ``K_i`` samples of ``m_i`` measured elements: a fleet whose means happen to
agree more closely than chance allows does not turn chance into outliers. The
logarithm makes a filter that is twice too confident as odd as one that is twice too
cautious.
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
        "nis_dof", "nis_samples", "nis_low", "nis_high", "nis_in_95", "nis_outlier", "gated",
        "log_likelihood", "mean_nees", "nees_dof", "nees_samples", "nees_low", "nees_high",
        "nees_in_95", "settle_time")
DIGEST_COLUMN = "input_sha256"
"""The summary column of each dataset's content digest (what ``--resume`` compares)."""
TAIL = ("run_time_s", "worker", "warnings", "run_key", DIGEST_COLUMN)
TEXT_COLUMNS = ("dataset", "status", "error", "input", "estimates", "path", "worker", "warnings",
                "run_key", DIGEST_COLUMN)
FLAG_COLUMNS = ("nis_outlier",)
COUNT_COLUMNS = ("samples", "nis_dof", "nis_samples", "gated", "nees_dof", "nees_samples")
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
        elif values.size < OUTLIER_MIN_DATASETS:
            r["nis_outlier"] = False
        else:
            spread = max(mad / 0.6745, _sampling_sd(r))
            r["nis_outlier"] = bool(spread > 0 and
                                    abs(x[i] - np.median(values)) / spread > OUTLIER_Z)


def _sampling_sd(row: Mapping[str, Any]) -> float:
    """The sd of ``log(mean NIS)`` of a consistent filter over the row's samples,
    ``sqrt(2 / (K m))`` (``K`` samples of ``m`` measured elements; 0 where unknown)."""
    K, m = row.get("nis_samples"), row.get("nis_dof")
    return math.sqrt(2.0 / (K * m)) if K and m else 0.0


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
