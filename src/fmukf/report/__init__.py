"""An estimation report: figures, consistency tests and an ``index.html``.

Reads an estimate table as :meth:`fmukf.estimator_run.EstimatorRun.to_table` writes it
and, optionally, the measurement table (:mod:`fmukf.report.tables`; every column in
docs/outputs.md), and draws the figures of :mod:`fmukf.report.figures`.

Consistency (Bar-Shalom, Li & Kirubarajan, *Estimation with Applications to
Tracking and Navigation*, 2001, sec. 5.4): with estimation error ``e_k`` and
covariance ``P_k``, ``NEES_k = e_k^T P_k^-1 e_k ~ chi2(n)`` over the ``n`` states with a
known truth, and with innovation ``nu_k`` and its covariance ``S_k``,
``NIS_k = nu_k^T S_k^-1 nu_k ~ chi2(m_k)`` for a consistent filter; their means after
settling against the bounds of :func:`fmukf.settling.consistency`, the rule every
command shares.
"""

from __future__ import annotations

import html
import math
import os
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from fmukf.io import atomic_folder
from fmukf.report import figures
from fmukf.report.tables import (ParameterEstimate, ReportMetrics, VariableMetrics, metrics,
                                 nees_series, nis_series, read_tables)
from fmukf.settling import DEFAULT_SETTLE_FRACTION, ConsistencyStat, describe

__all__ = ["ConsistencyStat", "ParameterEstimate", "ReportMetrics", "VariableMetrics",
           "report_metrics", "units_of", "write_report", "DEFAULT_SETTLE_FRACTION"]


def report_metrics(estimates: Mapping[str, np.ndarray],
                   measurements: Mapping[str, np.ndarray] | None = None, *,
                   settle_time: float | None = None,
                   sources: tuple[str, str] = ("estimates", "measurements"),
                   parameters: Sequence[str] = ()) -> ReportMetrics:
    """RMSE (filtered and smoothed), mean sd and 3-sd coverage per variable with truth,
    the estimated ``parameters`` at the last sample, and NEES / NIS means.

    Only samples with ``t >= t_0 + settle_time`` count (default: the first
    ``DEFAULT_SETTLE_FRACTION`` of the run is skipped). ``sources`` name the two
    tables in error messages (e.g. their file names).
    """
    return metrics(read_tables(estimates, measurements, sources, parameters), settle_time)


# ---- html ------------------------------------------------------------------------------

CSS = ("body{font-family:sans-serif;max-width:60em;margin:1em auto;color:#222}"
        "table{border-collapse:collapse;margin:0.5em 0}td,th{border:1px solid #bbb;"
        "padding:0.2em 0.6em;text-align:right}th{background:#eee}td:first-child{text-align:"
        "left}img{max-width:100%}")


def _num(x: float) -> str:
    return "-" if not math.isfinite(x) else f"{x:.4g}"


def _gated_note(tab) -> str:
    """One paragraph naming the measurements the innovation gate skipped ("" for none)."""
    e = html.escape
    items = []
    for v in tab.outputs:
        gated = tab.gated(v)
        if gated is not None and gated.any():
            times = ", ".join(f"{t:.4g}" for t in tab.time[gated][:5])
            more = " ..." if gated.sum() > 5 else ""
            items.append(f"{e(v.name)}: {int(gated.sum())} (t = {times}{more} s)")
    if not items:
        return ""
    return ("<p class='gated'><b>Innovation gate</b>: measurements skipped as implausible "
            "(marked &times; in the outputs figure): " + "; ".join(items) + ".</p>")


def _error_table(metrics: ReportMetrics, units: Mapping[str, str]) -> list[str]:
    e = html.escape
    smoothed = any(math.isfinite(v.rmse_smoothed) for v in metrics.variables)
    head = "<th>RMSE smoothed</th><th>inside &plusmn;3 sd smoothed</th>" if smoothed else ""
    parts = [f"<h2>Errors {e(describe(metrics.settle_time))}</h2><table><tr><th>variable</th>"
             "<th>kind</th><th>unit</th><th>RMSE</th><th>mean sd</th>"
             f"<th>inside &plusmn;3 sd</th>{head}</tr>"]
    for v in metrics.variables:
        unit = e(units.get(v.name) or "-")
        tail = (f"<td>{_num(v.rmse_smoothed)}</td><td>{_num(100 * v.inside_3sd_smoothed)} %"
                f"</td>" if smoothed else "")
        parts.append(f"<tr><td>{e(v.name)}</td><td>{v.kind}</td><td>{unit}</td>"
                     f"<td>{_num(v.rmse)}</td><td>{_num(v.mean_sd)}</td>"
                     f"<td>{_num(100 * v.inside_3sd)} %</td>{tail}</tr>")
    parts.append("</table>")
    return parts


def _parameter_table(metrics: ReportMetrics, units: Mapping[str, str]) -> list[str]:
    e = html.escape
    truth = any(math.isfinite(p.true) for p in metrics.parameters)
    parts = ["<h2>Estimated parameters (at the last sample)</h2><table><tr><th>parameter"
             "</th><th>unit</th><th>estimate</th><th>sd</th>"
             + ("<th>true</th>" if truth else "") + "</tr>"]
    for p in metrics.parameters:
        parts.append(f"<tr><td>{e(p.name)}</td><td>{e(units.get(p.name) or '-')}</td>"
                     f"<td>{_num(p.value)}</td><td>{_num(p.sd)}</td>"
                     + (f"<td>{_num(p.true)}</td>" if truth else "") + "</tr>")
    parts.append("</table>")
    return parts


def _html(title: str, metrics: ReportMetrics, figures: list[tuple[str, str]],
          gated: str = "", units: Mapping[str, str] | None = None) -> str:
    units = units or {}
    e = html.escape
    parts = [f"<!DOCTYPE html>\n<html><head><meta charset='utf-8'><title>{e(title)}</title>"
             f"<style>{CSS}</style></head><body>", f"<h1>{e(title)}</h1>"]
    if gated:
        parts.append(gated)
    if metrics.parameters:
        parts += _parameter_table(metrics, units)
    if metrics.variables:
        parts += _error_table(metrics, units)
    stats = [s for s in (metrics.nees, metrics.nis) if s is not None]
    if stats:
        parts.append(f"<h2>Consistency (chi-square, 95 %) {e(describe(metrics.settle_time))}"
                     "</h2><table><tr><th>test</th><th>dof</th><th>samples</th><th>mean</th>"
                     "<th>bounds of the mean</th><th>samples inside bounds</th>"
                     "<th>verdict</th></tr>")
        for s in stats:
            verdict = "consistent" if s.consistent else "outside bounds"
            parts.append(f"<tr><td>{s.name}</td><td>{s.dof}</td><td>{s.samples}</td>"
                         f"<td>{_num(s.mean)}</td><td>[{_num(s.mean_bounds[0])}, "
                         f"{_num(s.mean_bounds[1])}]</td><td>{_num(100 * s.inside_fraction)} "
                         f"%</td><td>{verdict}</td></tr>")
        parts.append("</table><p>The bounds of the mean treat the samples as independent; "
                     "along one run the errors are correlated, so a single run's mean "
                     "spreads wider than they suggest (average several runs for a firm "
                     "verdict). NEES is over the states with a known truth.</p>")
    for caption, file in figures:
        parts.append(f"<h2>{e(caption)}</h2><p><img src='{e(file)}' alt='{e(caption)}'></p>")
    parts.append("</body></html>\n")
    return "\n".join(parts)


def units_of(fmu_path) -> dict[str, str]:
    """Variable name -> unit as the FMU declares them (variables without a unit left out)."""
    from fmukf.fmu import read_description

    desc = read_description(fmu_path)
    return {name: v.unit for name, v in desc.variables.items() if v.unit}


def write_report(estimates: Mapping[str, np.ndarray],
                 measurements: Mapping[str, np.ndarray] | None, out_dir: str | os.PathLike,
                 *, settle_time: float | None = None, title: str = "fmukf estimation report",
                 sources: tuple[str, str] = ("estimates", "measurements"),
                 units: Mapping[str, str] | None = None, parameters: Sequence[str] = (),
                 measured_columns: Mapping[str, str | None] | None = None) -> Path:
    """Write PNG figures and ``index.html`` into ``out_dir``; return its path.

    Figures: ``outputs.png`` (measured vs estimated outputs, ±3 sd), ``states.png``
    (each state with its ±3 sd band, the smoothed estimate beside it, the truth where
    known), ``parameters.png`` (the estimated ``parameters`` likewise; without their
    names they are drawn as states), ``errors.png`` (estimate minus truth, filtered
    and smoothed, scaled to the errors after settling) and ``consistency.png`` (NEES and
    NIS against chi-square 95 % bounds). ``index.html`` shows them with the tables of
    :func:`report_metrics` (``settle_time``, ``sources`` and ``parameters`` as there).
    ``units`` (variable name -> unit, e.g. from :func:`units_of`) label the axes and
    the tables; ``measured_columns`` (output name -> data column, the spec's
    ``column``; default the output's name) find the measurements.

    The folder is built under a temporary name beside ``out_dir`` and moved into
    place at the end, so a failure leaves no partial report. An existing
    ``out_dir`` is replaced only when it is empty or holds a previous report.
    """
    out_dir = Path(out_dir)
    tab = read_tables(estimates, measurements, sources, parameters, units, measured_columns)
    result = metrics(tab, settle_time)
    settle = result.settle_time
    with atomic_folder(out_dir, "report folder") as tmp:
        drawn: list[tuple[str, str]] = []
        if tab.outputs:
            figures.plot_estimates(tab, tab.outputs, tmp / "outputs.png", color="C0",
                                   heading="Measured and estimated outputs", measured=True)
            drawn.append(("Measured and estimated outputs", "outputs.png"))
        if tab.states:
            figures.plot_estimates(tab, tab.states, tmp / "states.png", color="C1",
                                   heading="State estimates with ±3 sd bands", measured=False)
            drawn.append(("State estimates (±3 sd) and truth", "states.png"))
        if tab.parameters:
            figures.plot_estimates(tab, tab.parameters, tmp / "parameters.png", color="C5",
                                   heading="Estimated parameters with ±3 sd bands",
                                   measured=False)
            drawn.append(("Estimated parameters (±3 sd)", "parameters.png"))
        with_truth = [v for v in tab.estimated + tab.outputs if tab.truth(v) is not None]
        if with_truth:
            figures.plot_errors(tab, with_truth, settle, tmp / "errors.png")
            drawn.append(("Estimation errors (y-axis scaled to the errors after settling)",
                          "errors.png"))
        series = []
        nees = nees_series(tab)
        if nees is not None:
            series.append(("NEES", *nees))
        nis = nis_series(tab)
        if nis is not None:
            series.append(("NIS", *nis))
        if series:
            figures.plot_consistency(tab, series, settle, tmp / "consistency.png")
            drawn.append(("NEES and NIS against chi-square 95 % bounds", "consistency.png"))
        page = _html(title, result, drawn, _gated_note(tab), tab.units)
        (tmp / "index.html").write_text(page, encoding="utf-8")
    return out_dir
