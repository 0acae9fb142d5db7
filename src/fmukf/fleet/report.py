"""``fmukf report OUT_DIR``: the fleet at a glance, from a fleet run's summary.

``OUT_DIR/report/index.html`` shows the mean NIS of every dataset sorted, against the
expected mean (the measured outputs' degrees of freedom) and the two-sided 95 %
interval of a consistent filter's mean over the median run length, ``K`` samples of
``m`` outputs: ``chi2.ppf({0.025, 0.975}, K m) / K`` (Bar-Shalom, Li & Kirubarajan
2001, sec. 5.4.2); RMSE per state sorted likewise; NIS outliers (see
:mod:`fmukf.fleet.summary`) in red and named. The table lists every dataset with a
link to its own report (:func:`fmukf.report.write_report`), which is drawn for the
outliers and for the :data:`TYPICAL` datasets nearest the fleet's median NIS (to
compare with), and to its estimates file otherwise.
"""

from __future__ import annotations

import html
import math
import os
from pathlib import Path
from typing import Any

import numpy as np

from fmukf import chi2
from fmukf.errors import DataError
from fmukf.fleet.summary import SUMMARY_CSV, read_summary
from fmukf.io import atomic_folder

__all__ = ["write_fleet_report", "TYPICAL", "REPORT_FOLDER"]

REPORT_FOLDER = "report"
TYPICAL = 2
"""Datasets nearest the median mean NIS that get their own report beside the outliers."""


def _ok(rows) -> list[dict]:
    return [r for r in rows if r["status"] == "ok" and isinstance(r.get("mean_nis"), float)
            and math.isfinite(r["mean_nis"])]


def _sorted_panel(ax, rows: list[dict], key: str, label: str) -> None:
    rows = sorted(rows, key=lambda r: r[key])
    x = np.arange(len(rows))
    y = np.array([r[key] for r in rows])
    odd = np.array([bool(r.get("nis_outlier")) for r in rows])
    ax.plot(x[~odd], y[~odd], "o", ms=3, color="C0", label="dataset")
    if odd.any():
        ax.plot(x[odd], y[odd], "o", ms=5, color="C3", label="NIS outlier")
        for xi, r in zip(x[odd], [r for r, o in zip(rows, odd) if o]):
            ax.annotate(r["dataset"], (xi, r[key]), xytext=(-4, 4), textcoords="offset points",
                        ha="right", fontsize=7, color="C3")
    if np.all(y > 0):
        ax.set_yscale("log")
    from matplotlib.ticker import MaxNLocator

    ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    ax.set_ylabel(label)
    ax.grid(alpha=0.3)


def _plot(rows: list[dict], rmse: list[str], path: Path) -> None:
    from matplotlib.figure import Figure

    from fmukf.report import _legend_outside, _save

    n = 1 + len(rmse)
    fig = Figure(figsize=(10.8, 2.2 * n + 0.6))
    fig.subplots_adjust(left=0.09, right=0.82, bottom=0.45 / (2.2 * n + 0.6),
                        top=1 - 0.45 / (2.2 * n + 0.6), hspace=0.35)
    axes = fig.subplots(n, 1, squeeze=False)[:, 0]
    _sorted_panel(axes[0], rows, "mean_nis", "mean NIS")
    dof = float(np.median([r["nis_dof"] for r in rows]))
    samples = float(np.median([r["samples"] for r in rows]))
    lo, hi = chi2.ppf([0.025, 0.975], samples * dof) / samples
    axes[0].axhline(dof, color="k", lw=0.8, label=f"expected ({dof:g})")
    axes[0].axhspan(lo, hi, color="k", alpha=0.1, lw=0, label="95 % of a consistent mean")
    for ax, key in zip(axes[1:], rmse):
        _sorted_panel(ax, [r for r in rows if isinstance(r.get(key), float)], key,
                      key.replace("rmse:", "RMSE "))
    for ax in axes:
        _legend_outside(ax)
    axes[-1].set_xlabel("datasets, sorted per panel")
    fig.suptitle(f"Fleet of {len(rows)} datasets", y=1 - 0.1 / fig.get_figheight(), va="top")
    _save(fig, path)


def _detailed(rows: list[dict]) -> list[dict]:
    odd = [r for r in rows if r.get("nis_outlier")]
    median = np.median([math.log(r["mean_nis"]) for r in rows]) if rows else 0.0
    usual = sorted((r for r in rows if not r.get("nis_outlier") and r["mean_nis"] > 0),
                   key=lambda r: abs(math.log(r["mean_nis"]) - median))
    return odd + usual[:TYPICAL]


def _cell(value: Any) -> str:
    if value is None:
        return "-"
    if isinstance(value, bool):
        return "yes" if value else ""
    if isinstance(value, float):
        return "-" if not math.isfinite(value) else f"{value:.4g}"
    return html.escape(str(value))


def _estimates_file(fleet: Path, row: dict) -> Path | None:
    from fmukf.fleet.run import ESTIMATES_FOLDER

    return fleet / ESTIMATES_FOLDER / Path(row["estimates"]).name if row["estimates"] else None


def _dataset_report(fleet: Path, row: dict, target: Path, settle_time: float | None) -> None:
    from fmukf.io import read_csv
    from fmukf.report import write_report

    estimates = read_csv(_estimates_file(fleet, row))
    source = Path(row["input"])
    measurements = read_csv(source) if source.is_file() else None
    write_report(estimates, measurements, target, settle_time=settle_time,
                 title=f"fmukf report: {row['dataset']}",
                 sources=(row["estimates"], row["input"]))


def write_fleet_report(fleet_dir: str | os.PathLike, out_dir: str | os.PathLike | None = None,
                       settle_time: float | None = None) -> Path:
    """Write the fleet report of a fleet run's folder; return the report folder."""
    fleet = Path(fleet_dir)
    if not (fleet / SUMMARY_CSV).is_file():
        raise DataError(f"{fleet} holds no {SUMMARY_CSV}; give the -o folder of a fleet run "
                        f"('fmukf run FILTER.toml DATA... -o OUT_DIR')")
    rows = read_summary(fleet)
    ok = _ok(rows)
    out = Path(out_dir) if out_dir is not None else fleet / REPORT_FOLDER
    rmse = sorted({k for r in ok for k in r if k.startswith("rmse:")})
    detailed = {r["dataset"] for r in _detailed(ok)}
    with atomic_folder(out, "report folder") as tmp:
        if ok:
            _plot(ok, rmse, tmp / "fleet.png")
        for row in ok:
            if row["dataset"] in detailed:
                _dataset_report(fleet, row, tmp / "datasets" / row["dataset"], settle_time)
        columns = ["mean_nis", "nis_outlier", "gated", "log_likelihood", *rmse]
        head = "".join(f"<th>{html.escape(c)}</th>" for c in
                       ["dataset", "status", *columns, "report"])
        lines = []
        for row in sorted(rows, key=lambda r: (r["status"] == "ok", -(r.get("mean_nis") or 0))):
            name = html.escape(row["dataset"])
            if row["dataset"] in detailed:
                link = f'<a href="datasets/{name}/index.html">report</a>'
            elif row["estimates"]:
                target = os.path.relpath(_estimates_file(fleet, row), out)
                link = f'<a href="{html.escape(Path(target).as_posix())}">estimates</a>'
            else:
                link = html.escape(row["error"])
            style = ' style="color:#c00"' if row.get("nis_outlier") or row["status"] != "ok" \
                else ""
            lines.append(f"<tr{style}><td>{name}</td><td>{html.escape(row['status'])}</td>"
                         + "".join(f"<td>{_cell(row.get(c))}</td>" for c in columns)
                         + f"<td>{link}</td></tr>")
        failed = sum(r["status"] != "ok" for r in rows)
        outliers = [r["dataset"] for r in ok if r.get("nis_outlier")]
        from fmukf.report import _CSS

        page = (f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>fmukf fleet "
                f"report</title><style>{_CSS}</style></head><body><h1>fmukf fleet report: "
                f"{html.escape(fleet.name)}</h1><p>{len(rows)} datasets: {len(ok)} estimated, "
                f"{failed} failed; NIS outliers: {html.escape(', '.join(outliers) or 'none')}."
                f"</p>" + ("<img src='fleet.png' alt='fleet'>" if ok else "")
                + f"<table><tr>{head}</tr>{''.join(lines)}</table></body></html>")
        (tmp / "index.html").write_text(page, encoding="utf-8")
    return out
