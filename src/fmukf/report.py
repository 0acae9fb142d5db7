"""An estimation report: figures, consistency tests and an ``index.html``.

Reads an estimate table as :meth:`fmukf.estimator_run.EstimatorRun.to_table` writes
it (``time``, each state and output, ``<name>:sd``, ``<output>:innovation``,
``nis``, optionally ``nees`` and, from ``fmukf run --smooth``, ``<state>:smoothed`` /
``<state>:smoothed_sd``, drawn as a second band beside the filtered one) and, optionally, the measurement table (measured
outputs, ``<name>:true`` columns). Truth may sit in either table; a measurement
table on a finer time grid (sample factor > 1) is interpolated onto the estimate
times.

Consistency (Bar-Shalom, Li & Kirubarajan, *Estimation with Applications to
Tracking and Navigation*, 2001, sec. 5.4): with estimation error ``e_k`` and
covariance ``P_k``, ``NEES_k = e_k^T P_k^-1 e_k ~ chi2(n_x)``, and with innovation
``nu_k`` and its covariance ``S_k``, ``NIS_k = nu_k^T S_k^-1 nu_k ~ chi2(n_y)`` for a
consistent filter. Per-sample two-sided 95 % bounds are ``chi2.ppf(0.025, n)`` and
``chi2.ppf(0.975, n)``; the mean of ``K`` samples has bounds
``chi2.ppf(q, K n) / K`` (assuming independent samples, so indicative only). When
the table has no ``nees`` column, NEES is computed from the reported standard
deviations, ``sum_i (e_i / sd_i)^2``, which ignores cross-covariances.
"""

from __future__ import annotations

import html
import math
import os
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import dataclasses

import numpy as np

from fmukf import chi2
from fmukf.errors import DataError
from fmukf.io import atomic_folder
from fmukf.settling import DEFAULT_SETTLE_FRACTION, settled

__all__ = ["ConsistencyStat", "ReportMetrics", "VariableMetrics", "report_metrics",
           "units_of", "write_report", "DEFAULT_SETTLE_FRACTION"]



@dataclass(frozen=True)
class VariableMetrics:
    """Error statistics of one variable after settling."""

    name: str
    kind: str  # "state" or "output"
    rmse: float
    mean_sd: float
    inside_3sd: float  # fraction of samples with |error| <= 3 sd


@dataclass(frozen=True)
class ConsistencyStat:
    """Mean of NEES or NIS after settling against its chi-square 95 % bounds."""

    name: str
    dof: int
    samples: int
    mean: float
    mean_bounds: tuple[float, float]
    inside_fraction: float  # fraction of samples inside the per-sample bounds

    @property
    def consistent(self) -> bool:
        return self.mean_bounds[0] <= self.mean <= self.mean_bounds[1]


@dataclass(frozen=True)
class ReportMetrics:
    settle_time: float
    variables: tuple[VariableMetrics, ...]
    nees: ConsistencyStat | None
    nis: ConsistencyStat | None

    def rmse(self, name: str) -> float:
        for v in self.variables:
            if v.name == name:
                return v.rmse
        raise KeyError(f"no error statistics for {name!r} (no ':true' column); have "
                       f"{', '.join(v.name for v in self.variables) or 'none'}")


# ---- reading the tables --------------------------------------------------------------


@dataclass
class _Tables:
    time: np.ndarray
    states: list[str]
    outputs: list[str]
    est: Mapping[str, np.ndarray]
    meas: Mapping[str, np.ndarray] | None
    meas_time: np.ndarray | None
    units: Mapping[str, str] = dataclasses.field(default_factory=dict)

    def label(self, name: str) -> str:
        """``name [unit]`` for axes (the bare name where the unit is unknown)."""
        unit = self.units.get(name)
        return f"{name} [{unit}]" if unit else name

    def sd(self, name: str) -> np.ndarray | None:
        return self.est.get(f"{name}:sd")

    def truth(self, name: str) -> np.ndarray | None:
        key = f"{name}:true"
        if key in self.est:
            return np.asarray(self.est[key], dtype=float)
        if self.meas is not None and key in self.meas:
            return _on_grid(self.meas_time, np.asarray(self.meas[key], float), self.time)
        return None

    def gated(self, name: str) -> np.ndarray | None:
        """Samples where the innovation gate skipped output ``name`` (None: no column)."""
        key = f"{name}:gated"
        return None if key not in self.est else np.asarray(self.est[key], float) > 0

    def measured(self, name: str) -> tuple[np.ndarray, np.ndarray] | None:
        if self.meas is not None and name in self.meas:
            return self.meas_time, np.asarray(self.meas[name], dtype=float)
        return None


def _on_grid(t_src: np.ndarray, values: np.ndarray, t: np.ndarray) -> np.ndarray:
    out = np.interp(t, t_src, values)
    out[(t < t_src[0]) | (t > t_src[-1])] = np.nan
    return out


def _checked_time(table: Mapping[str, np.ndarray], what: str) -> np.ndarray:
    from fmukf.io import check_time

    if "time" not in table:
        raise DataError(f"{what} has no 'time' column (columns: "
                        f"{', '.join(repr(c) for c in table) or 'none'})")
    t = check_time(table["time"], what)
    for name, col in table.items():
        if np.shape(col) != t.shape:
            raise DataError(f"{what}: column {name!r} has {np.size(col)} values, "
                            f"'time' has {t.size}")
    return t


def _read_tables(estimates: Mapping, measurements: Mapping | None,
                 sources: tuple[str, str] = ("estimates", "measurements")) -> _Tables:
    t = _checked_time(estimates, sources[0])
    outputs = [c[: -len(":innovation")] for c in estimates if c.endswith(":innovation")]
    sd_names = [c[: -len(":sd")] for c in estimates if c.endswith(":sd")]
    states = [n for n in sd_names if n not in outputs and n in estimates]
    missing = [n for n in outputs if n not in estimates]
    if missing:
        raise DataError(f"{sources[0]}: innovations but no estimate column for "
                        f"{', '.join(map(repr, missing))}")
    if not states and not outputs:
        raise DataError(f"{sources[0]}: no estimated variables (expected '<name>' with "
                        "'<name>:sd' columns, as written by 'fmukf run'); columns: "
                        f"{', '.join(repr(c) for c in estimates)}")
    t_meas = None if measurements is None else _checked_time(measurements, sources[1])
    return _Tables(t, states, outputs, estimates, measurements, t_meas)


# ---- metrics ---------------------------------------------------------------------------


def _consistency(name: str, values: np.ndarray, dof: np.ndarray) -> ConsistencyStat | None:
    ok = np.isfinite(values) & (dof > 0)
    if not np.any(ok):
        return None
    v, d = values[ok], dof[ok].astype(int)
    K, total = v.size, int(d.sum())
    lo, hi = chi2.ppf(0.025, d), chi2.ppf(0.975, d)
    return ConsistencyStat(name=name, dof=int(np.round(total / K)), samples=K,
                           mean=float(v.mean()),
                           mean_bounds=(float(chi2.ppf(0.025, total) / K),
                                        float(chi2.ppf(0.975, total) / K)),
                           inside_fraction=float(np.mean((v >= lo) & (v <= hi))))


def _nees_series(tab: _Tables) -> tuple[np.ndarray, np.ndarray] | None:
    """``(nees, dof)`` per sample, from the ``nees`` column or from the sds."""
    with_truth = [n for n in tab.states if tab.truth(n) is not None]
    if "nees" in tab.est:
        # over the states with a known truth (an estimated parameter's is usually unknown)
        return np.asarray(tab.est["nees"], float), np.full(tab.time.size,
                                                           len(with_truth) or len(tab.states))
    if not with_truth:
        return None
    z = np.zeros(tab.time.size)
    for n in with_truth:
        sd = tab.sd(n)
        z += ((np.asarray(tab.est[n], float) - tab.truth(n)) / sd) ** 2
    return z, np.full(tab.time.size, len(with_truth))


def _nis_series(tab: _Tables) -> tuple[np.ndarray, np.ndarray] | None:
    if "nis" not in tab.est:
        return None
    dof = np.zeros(tab.time.size)
    for n in tab.outputs:
        dof += np.isfinite(np.asarray(tab.est[f"{n}:innovation"], float))
        if f"{n}:gated" in tab.est:        # gated elements keep their innovation, not in NIS
            dof -= np.asarray(tab.est[f"{n}:gated"], float) > 0
    return np.asarray(tab.est["nis"], float), dof


def _metrics(tab: _Tables, settle_time: float | None) -> ReportMetrics:
    after, settle = settled(tab.time, settle_time)
    rows = []
    for kind, names in (("state", tab.states), ("output", tab.outputs)):
        for n in names:
            truth = tab.truth(n)
            if truth is None:
                continue
            e = (np.asarray(tab.est[n], float) - truth)[after]
            sd = tab.sd(n)
            sd = np.full(e.shape, np.nan) if sd is None else np.asarray(sd, float)[after]
            ok = np.isfinite(e)
            rows.append(VariableMetrics(
                name=n, kind=kind, rmse=float(np.sqrt(np.mean(e[ok] ** 2))) if ok.any() else
                math.nan, mean_sd=float(np.nanmean(sd)) if np.isfinite(sd).any() else math.nan,
                inside_3sd=float(np.mean(np.abs(e[ok]) <= 3 * sd[ok])) if ok.any() else math.nan))
    nees = _nees_series(tab)
    nis = _nis_series(tab)
    return ReportMetrics(
        settle_time=settle, variables=tuple(rows),
        nees=None if nees is None else _consistency("NEES", nees[0][after], nees[1][after]),
        nis=None if nis is None else _consistency("NIS", nis[0][after], nis[1][after]))


def report_metrics(estimates: Mapping[str, np.ndarray],
                   measurements: Mapping[str, np.ndarray] | None = None, *,
                   settle_time: float | None = None,
                   sources: tuple[str, str] = ("estimates", "measurements")) -> ReportMetrics:
    """RMSE, mean sd and 3-sd coverage per variable with truth, and NEES / NIS means.

    Only samples with ``t >= t_0 + settle_time`` count (default: the first
    ``DEFAULT_SETTLE_FRACTION`` of the run is skipped). ``sources`` name the two
    tables in error messages (e.g. their file names).
    """
    return _metrics(_read_tables(estimates, measurements, sources), settle_time)


# ---- figures ---------------------------------------------------------------------------


#: Figure margins in inches: room for tick labels and a y label at the left, the time
#: label below, the title above, the legends at the right (outside the data, see
#: :func:`_legend_outside`); panels share the time axis, so they stack closely.
_MARGINS = {"left": 0.85, "right": 1.95, "bottom": 0.45, "top": 0.45, "gap": 0.2}
_WIDTH, _PANEL = 10.8, 2.2


def _figure(n_rows: int):
    """A figure of ``n_rows`` stacked panels on a fixed grid (in inches).

    A fixed grid instead of matplotlib's constrained layout, which measures every
    text of the figure in an extra drawing pass and so doubles the cost of a save.
    """
    from matplotlib.figure import Figure

    m = _MARGINS
    height = _PANEL * n_rows + 0.6
    fig = Figure(figsize=(_WIDTH, height))
    panel = (height - m["bottom"] - m["top"] - m["gap"] * (n_rows - 1)) / n_rows
    fig.subplots_adjust(left=m["left"] / _WIDTH, right=1 - m["right"] / _WIDTH,
                        bottom=m["bottom"] / height, top=1 - m["top"] / height,
                        hspace=m["gap"] / panel)
    axes = fig.subplots(n_rows, 1, sharex=True, squeeze=False)[:, 0]
    return fig, axes


def _title(fig, text: str) -> None:
    """The figure title, 0.1 in below the top edge (inside the fixed top margin)."""
    fig.suptitle(text, y=1 - 0.1 / fig.get_figheight(), va="top")


def _save(fig, path: Path) -> None:
    """PNG at 90 dpi; zlib level 1 (the same pixels, written about 3x faster than level 6)."""
    fig.savefig(path, dpi=90, pil_kwargs={"compress_level": 1})


SMOOTHED_COLOR = "C4"


def _band(ax, t, mean, sd, color, label="estimate", band_label="±3 sd"):
    ax.plot(t, mean, color=color, lw=1.2, label=label)
    if sd is not None:
        sd = np.asarray(sd, float)
        ax.fill_between(t, mean - 3 * sd, mean + 3 * sd, color=color, alpha=0.2, lw=0,
                        label=band_label)


def _legend_outside(ax) -> None:
    """The legend right of the axes, never over the data."""
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=7, borderaxespad=0.0)


def _plot_estimates(tab: _Tables, names: list[str], path: Path, *, color: str, title: str,
                    measured: bool) -> None:
    """One panel per variable: estimate with its ±3 sd band, truth, and the measurements."""
    fig, axes = _figure(len(names))
    for ax, n in zip(axes, names):
        meas = tab.measured(n) if measured else None
        if meas is not None:
            ax.plot(meas[0], meas[1], ".", ms=2.5, color="0.55", label="measured")
        _band(ax, tab.time, np.asarray(tab.est[n], float), tab.sd(n), color,
              label="filtered" if f"{n}:smoothed" in tab.est else "estimate")
        if f"{n}:smoothed" in tab.est:       # from 'fmukf run --smooth'
            _band(ax, tab.time, np.asarray(tab.est[f"{n}:smoothed"], float),
                  tab.est.get(f"{n}:smoothed_sd"), SMOOTHED_COLOR, label="smoothed",
                  band_label="±3 sd (smoothed)")
        truth = tab.truth(n)
        if truth is not None:
            ax.plot(tab.time, truth, "--", color="k", lw=1.0, label="true")
        ax.set_ylabel(tab.label(n))
        gated = tab.gated(n) if measured else None
        if gated is not None and gated.any():
            y = np.asarray(tab.est[n], float)
            ax.plot(tab.time[gated], y[gated], "x", ms=6, color="C3",
                    label="gated (measurement skipped)")
        _legend_outside(ax)
    axes[-1].set_xlabel("time [s]")
    _title(fig, title)
    _save(fig, path)


def _plot_errors(tab: _Tables, names: list[str], path: Path) -> None:
    fig, axes = _figure(len(names))
    for ax, n in zip(axes, names):
        e = np.asarray(tab.est[n], float) - tab.truth(n)
        ax.plot(tab.time, e, color="C3", lw=1.0, label="error")
        sd = tab.sd(n)
        if sd is not None:
            sd = np.asarray(sd, float)
            ax.fill_between(tab.time, -3 * sd, 3 * sd, color="C3", alpha=0.15, lw=0,
                            label="±3 sd")
        ax.axhline(0.0, color="k", lw=0.5)
        ax.set_ylabel(tab.label(n))
        _legend_outside(ax)
    axes[-1].set_xlabel("time [s]")
    _title(fig, "Estimation errors (estimate - true)")
    _save(fig, path)


def _plot_consistency(tab: _Tables, series: list[tuple[str, np.ndarray, np.ndarray]],
                      settle: float, path: Path) -> None:
    fig, axes = _figure(len(series))
    for ax, (name, values, dof) in zip(axes, series):
        d = np.where(dof > 0, dof, np.nan)
        ax.fill_between(tab.time, chi2.ppf(0.025, d), chi2.ppf(0.975, d), color="C2",
                        alpha=0.18, lw=0, label="χ² 95% band")
        ax.plot(tab.time, d, color="C2", lw=1.0, label="expected mean (dof)")
        ax.semilogy(tab.time, np.where(values > 0, values, np.nan), ".", ms=2.5, color="C0",
                    label=name)
        ax.axvline(tab.time[0] + settle, color="0.5", ls=":", lw=1.0, label="settled")
        ax.set_ylabel(name)
        _legend_outside(ax)
    axes[-1].set_xlabel("time [s]")
    _title(fig, "Filter consistency")
    _save(fig, path)


# ---- html ------------------------------------------------------------------------------

_CSS = ("body{font-family:sans-serif;max-width:60em;margin:1em auto;color:#222}"
        "table{border-collapse:collapse;margin:0.5em 0}td,th{border:1px solid #bbb;"
        "padding:0.2em 0.6em;text-align:right}th{background:#eee}td:first-child{text-align:"
        "left}img{max-width:100%}")


def _num(x: float) -> str:
    return "-" if not math.isfinite(x) else f"{x:.4g}"


def _gated_note(tab: _Tables) -> str:
    """One paragraph naming the measurements the innovation gate skipped ("" for none)."""
    e = html.escape
    items = []
    for n in tab.outputs:
        gated = tab.gated(n)
        if gated is not None and gated.any():
            times = ", ".join(f"{t:.4g}" for t in tab.time[gated][:5])
            more = " ..." if gated.sum() > 5 else ""
            items.append(f"{e(n)}: {int(gated.sum())} (t = {times}{more} s)")
    if not items:
        return ""
    return ("<p class='gated'><b>Innovation gate</b>: measurements skipped as implausible "
            "(marked &times; in the outputs figure): " + "; ".join(items) + ".</p>")


def _html(title: str, metrics: ReportMetrics, figures: list[tuple[str, str]],
          gated: str = "", units: Mapping[str, str] | None = None) -> str:
    units = units or {}
    e = html.escape
    parts = [f"<!DOCTYPE html>\n<html><head><meta charset='utf-8'><title>{e(title)}</title>"
             f"<style>{_CSS}</style></head><body>", f"<h1>{e(title)}</h1>"]
    if gated:
        parts.append(gated)
    if metrics.variables:
        parts.append(f"<h2>Errors after settling (t &ge; t<sub>0</sub> + "
                     f"{metrics.settle_time:.4g} s)</h2><table><tr><th>variable</th>"
                     "<th>kind</th><th>unit</th><th>RMSE</th><th>mean sd</th>"
                     "<th>inside &plusmn;3 sd</th></tr>")
        for v in metrics.variables:
            unit = e(units.get(v.name) or "-")
            parts.append(f"<tr><td>{e(v.name)}</td><td>{v.kind}</td><td>{unit}</td>"
                         f"<td>{_num(v.rmse)}</td>"
                         f"<td>{_num(v.mean_sd)}</td><td>{_num(100 * v.inside_3sd)} %</td></tr>")
        parts.append("</table>")
    stats = [s for s in (metrics.nees, metrics.nis) if s is not None]
    if stats:
        parts.append("<h2>Consistency (chi-square, 95 %)</h2><table><tr><th>test</th>"
                     "<th>dof</th><th>samples</th><th>mean</th><th>bounds of the mean</th>"
                     "<th>samples inside bounds</th><th>verdict</th></tr>")
        for s in stats:
            verdict = "consistent" if s.consistent else "outside bounds"
            parts.append(f"<tr><td>{s.name}</td><td>{s.dof}</td><td>{s.samples}</td>"
                         f"<td>{_num(s.mean)}</td><td>[{_num(s.mean_bounds[0])}, "
                         f"{_num(s.mean_bounds[1])}]</td><td>{_num(100 * s.inside_fraction)} "
                         f"%</td><td>{verdict}</td></tr>")
        parts.append("</table><p>The bounds of the mean treat the samples as independent; "
                     "along one run the errors are correlated, so a single run's mean "
                     "spreads wider than they suggest (average several runs for a firm "
                     "verdict).</p>")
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
                 units: Mapping[str, str] | None = None) -> Path:
    """Write PNG figures and ``index.html`` into ``out_dir``; return its path.

    Figures: ``outputs.png`` (measured vs estimated outputs, ±3 sd), ``states.png``
    (each state with its ±3 sd band and the truth where known), ``errors.png``
    (estimate minus truth, where truth is known) and ``consistency.png`` (NEES
    and NIS against chi-square 95 % bounds). ``index.html`` shows them with the
    tables of :func:`report_metrics` (``settle_time`` and ``sources`` as there).
    ``units`` (variable name -> unit, e.g. from :func:`units_of`) label the axes and
    the table.

    The folder is built under a temporary name beside ``out_dir`` and moved into
    place at the end, so a failure leaves no partial report. An existing
    ``out_dir`` is replaced only when it is empty or holds a previous report.
    """
    out_dir = Path(out_dir)
    tab = dataclasses.replace(_read_tables(estimates, measurements, sources),
                              units=dict(units or {}))
    metrics = _metrics(tab, settle_time)
    with atomic_folder(out_dir, "report folder") as tmp:
        figures: list[tuple[str, str]] = []
        if tab.outputs:
            _plot_estimates(tab, tab.outputs, tmp / "outputs.png", color="C0",
                            title="Measured and estimated outputs", measured=True)
            figures.append(("Measured and estimated outputs", "outputs.png"))
        if tab.states:
            _plot_estimates(tab, tab.states, tmp / "states.png", color="C1",
                            title="State estimates with ±3 sd bands", measured=False)
            figures.append(("State estimates (±3 sd) and truth", "states.png"))
        with_truth = [n for n in tab.states + tab.outputs if tab.truth(n) is not None]
        if with_truth:
            _plot_errors(tab, with_truth, tmp / "errors.png")
            figures.append(("Estimation errors", "errors.png"))
        series = []
        nees = _nees_series(tab)
        if nees is not None:
            series.append(("NEES", *nees))
        nis = _nis_series(tab)
        if nis is not None:
            series.append(("NIS", *nis))
        if series:
            _plot_consistency(tab, series, metrics.settle_time, tmp / "consistency.png")
            figures.append(("NEES and NIS against chi-square 95 % bounds", "consistency.png"))
        page = _html(title, metrics, figures, _gated_note(tab), tab.units)
        (tmp / "index.html").write_text(page, encoding="utf-8")
    return out_dir
