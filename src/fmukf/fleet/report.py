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
from collections.abc import Mapping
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


#: up to this many datasets, fleet.png names each on its time axis; beyond, it numbers
#: them and the table gives each dataset's number
NAMED_DATASETS = 40
_WIDTH, _PANEL = 10.8, 2.0
_LEFT, _RIGHT, _TOP = 1.1, 2.4, 0.45   # inches: y labels, legends, title


def _plain_ticks(ax, y: np.ndarray) -> None:
    """A log y-axis where the values span more than 30x, else linear; plain tick labels
    (``2.15``, not ``2.15x10^0``)."""
    from matplotlib.ticker import FuncFormatter, NullFormatter, ScalarFormatter

    finite = y[np.isfinite(y)]
    if finite.size and np.all(finite > 0) and finite.max() > 30 * finite.min():
        ax.set_yscale("log")
        ax.yaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))
        ax.yaxis.set_minor_formatter(NullFormatter())
    else:
        plain = ScalarFormatter(useOffset=False, useMathText=False)
        plain.set_scientific(False)
        ax.yaxis.set_major_formatter(plain)


def _panel(ax, x: np.ndarray, y: np.ndarray, odd: np.ndarray, names: list[str] | None,
           label: str) -> None:
    ax.plot(x[~odd], y[~odd], "o", ms=3, color="C0", label="dataset")
    if odd.any():
        ax.plot(x[odd], y[odd], "o", ms=5, color="C3", label="NIS outlier")
        if names is not None:      # no names on the axis: beside the outliers' dots
            right = x.size / 2
            for xi, yi, name in zip(x[odd], y[odd], np.asarray(names)[odd]):
                ax.annotate(name, (xi, yi), xytext=(-4 if xi > right else 4, 4),
                            textcoords="offset points", ha="right" if xi > right else "left",
                            fontsize=7, color="C3")
    _plain_ticks(ax, y)
    ax.set_ylabel(label)
    ax.grid(alpha=0.3)


def _plot(rows: list[dict], rmse: list[str], path: Path,
          units: Mapping[str, str] | None = None) -> None:
    """``fleet.png``: the datasets in the order of their mean NIS, one panel for mean NIS
    against a consistent filter's interval and one per state's RMSE; the datasets'
    names on the shared axis (beyond :data:`NAMED_DATASETS`, their numbers, which the
    page's table lists)."""
    from matplotlib.figure import Figure

    from fmukf.report.figures import legend_outside, save

    units = units or {}
    rows = sorted(rows, key=lambda r: r["mean_nis"])
    names = [r["dataset"] for r in rows]
    named = len(rows) <= NAMED_DATASETS
    # room below the panels: the names, rotated (at most 0.06 in per character at 7 pt)
    bottom = 0.5 + (0.06 * min(max(len(n) for n in names), 60) if named else 0.2)
    n = 1 + len(rmse)
    height = _PANEL * n + _TOP + bottom
    fig = Figure(figsize=(_WIDTH, height))
    fig.subplots_adjust(left=_LEFT / _WIDTH, right=1 - _RIGHT / _WIDTH,
                        bottom=bottom / height, top=1 - _TOP / height, hspace=0.3 / _PANEL)
    axes = fig.subplots(n, 1, sharex=True, squeeze=False)[:, 0]
    x = np.arange(len(rows))
    odd = np.array([bool(r.get("nis_outlier")) for r in rows])
    _panel(axes[0], x, np.array([r["mean_nis"] for r in rows]), odd,
           None if named else names, "mean NIS [-]")
    dof = float(np.median([r["nis_dof"] for r in rows]))
    samples = float(np.median([r.get("nis_samples") or r["samples"] for r in rows]))
    lo, hi = chi2.ppf([0.025, 0.975], samples * dof) / samples
    axes[0].axhline(dof, color="k", lw=0.8, label=f"expected ({dof:g})")
    axes[0].axhspan(lo, hi, color="k", alpha=0.1, lw=0, label="95 % of a consistent mean")
    for ax, key in zip(axes[1:], rmse):
        state = key[len("rmse:"):]
        unit = f" [{units[state]}]" if state in units else ""
        y = np.array([r[key] if isinstance(r.get(key), float) else np.nan for r in rows])
        _panel(ax, x, y, odd, None if named else names, f"RMSE {state}{unit}")
    for ax in axes:
        legend_outside(ax)
    bottom_axis = axes[-1]
    if named:
        bottom_axis.set_xticks(x, names, rotation=90, fontsize=7)
        for label, outlier in zip(bottom_axis.get_xticklabels(), odd):
            if outlier:
                label.set_color("C3")
        bottom_axis.set_xlabel("datasets, in the order of their mean NIS")
    else:
        from matplotlib.ticker import MaxNLocator

        bottom_axis.xaxis.set_major_locator(MaxNLocator(integer=True))
        bottom_axis.set_xlabel("datasets by mean NIS (the number in the table's '#' column)")
    bottom_axis.set_xlim(-0.6, len(rows) - 0.4)
    fig.suptitle(f"Fleet of {len(rows)} datasets (figures after settling)",
                 y=1 - 0.1 / height, va="top")
    save(fig, path)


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


def _dataset_report(fleet: Path, row: dict, target: Path, settle_time: float | None,
                    spec: dict) -> None:
    from fmukf.io import read_csv
    from fmukf.report import write_report

    estimates = read_csv(_estimates_file(fleet, row))
    source = Path(row["input"])
    measurements = read_csv(source) if source.is_file() else None
    write_report(estimates, measurements, target, settle_time=settle_time,
                 title=f"fmukf report: {row['dataset']}",
                 sources=(row["estimates"], row["input"]), **spec)


def write_fleet_report(fleet_dir: str | os.PathLike, out_dir: str | os.PathLike | None = None,
                       settle_time: float | None = None, spec=None) -> Path:
    """Write the fleet report of a fleet run's folder; return the report folder.

    ``spec`` (the run's :class:`~fmukf.spec.FilterSpec`, optional) gives the units of
    the figures and tables, and the datasets' reports its parameters and columns."""
    fleet = Path(fleet_dir)
    if not (fleet / SUMMARY_CSV).is_file():
        raise DataError(f"{fleet} holds no {SUMMARY_CSV}; give the -o folder of a fleet run "
                        f"('fmukf run FILTER.toml DATA... -o OUT_DIR')")
    rows = read_summary(fleet)
    ok = _ok(rows)
    out = Path(out_dir) if out_dir is not None else fleet / REPORT_FOLDER
    rmse = sorted({k for r in ok for k in r if k.startswith("rmse:")})
    params = sorted({k for r in ok for k in r if k.startswith(("parameter:", "parameter_sd:"))})
    detailed = {r["dataset"] for r in _detailed(ok)}
    extra: dict[str, Any] = {}
    if spec is not None:
        from fmukf.report import units_of

        extra = {"units": units_of(spec.fmu_path),
                 "parameters": tuple(p.name for p in spec.estimated),
                 "measured_columns": {o.name: o.column for o in spec.outputs}}
    position = {r["dataset"]: i for i, r in enumerate(sorted(ok, key=lambda r: r["mean_nis"]))}
    with atomic_folder(out, "report folder") as tmp:
        if ok:
            _plot(ok, rmse, tmp / "fleet.png", extra.get("units"))
        for row in ok:
            if row["dataset"] in detailed:
                _dataset_report(fleet, row, tmp / "datasets" / row["dataset"], settle_time,
                                extra)
        columns = ["mean_nis", "nis_outlier", "gated", "log_likelihood", *rmse, *params]
        head = "".join(f"<th>{html.escape(c)}</th>" for c in
                       ["dataset", "status", "#", *columns, "report"])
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
                         f"<td>{position.get(row['dataset'], '-')}</td>"
                         + "".join(f"<td>{_cell(row.get(c))}</td>" for c in columns)
                         + f"<td>{link}</td></tr>")
        failed = sum(r["status"] != "ok" for r in rows)
        outliers = [r["dataset"] for r in ok if r.get("nis_outlier")]
        from fmukf.report import CSS

        page = (f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>fmukf fleet "
                f"report</title><style>{CSS}</style></head><body><h1>fmukf fleet report: "
                f"{html.escape(fleet.name)}</h1><p>{len(rows)} datasets: {len(ok)} estimated, "
                f"{failed} failed; NIS outliers: {html.escape(', '.join(outliers) or 'none')}."
                f" Mean NIS and RMSE after settling, as the fleet run computed them (the "
                f"summary's settle_time); '#': the dataset's place in the figure.</p>" + ("<img src='fleet.png' alt='fleet'>" if ok else "")
                + f"<table><tr>{head}</tr>{''.join(lines)}</table></body></html>")
        (tmp / "index.html").write_text(page, encoding="utf-8")
    return out
