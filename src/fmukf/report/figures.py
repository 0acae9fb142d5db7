"""The report's figures: stacked panels on a fixed grid, one PNG each.

``outputs.png`` (measured and estimated outputs), ``states.png`` and ``parameters.png``
(estimates with their ±3 sd bands, the smoothed ones beside them, the truth),
``errors.png`` (estimate minus truth, filtered and smoothed, the y-axis scaled to the
errors after settling) and ``consistency.png`` (NEES and NIS against chi-square bounds).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from fmukf import chi2
from fmukf.report.tables import Tables, Variable

__all__ = ["SMOOTHED_COLOR", "legend_outside", "plot_consistency", "plot_errors",
           "plot_estimates", "save"]

#: Figure margins in inches: room for tick labels and a y label at the left, the time
#: label below, the title above, the legends at the right (outside the data, see
#: :func:`legend_outside`); panels share the time axis, so they stack closely.
_MARGINS = {"left": 1.0, "right": 2.2, "bottom": 0.5, "top": 0.45, "gap": 0.2}
_WIDTH, _PANEL = 10.8, 2.2
SMOOTHED_COLOR = "C4"
#: errors.png clips its y-axis to the errors after settling when the start-up
#: transient reaches beyond this many times that range
CLIP_FACTOR = 1.5


def figure(n_rows: int):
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


def title(fig, text: str) -> None:
    """The figure title, 0.1 in below the top edge (inside the fixed top margin)."""
    fig.suptitle(text, y=1 - 0.1 / fig.get_figheight(), va="top")


def save(fig, path: Path) -> None:
    """PNG at 90 dpi; zlib level 1 (the same pixels, written about 3x faster than level 6)."""
    fig.savefig(path, dpi=90, pil_kwargs={"compress_level": 1})


def legend_outside(ax) -> None:
    """The legend right of the axes, never over the data."""
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=7, borderaxespad=0.0)


def _band(ax, t, mean, sd, color, label="estimate", band_label="±3 sd"):
    ax.plot(t, mean, color=color, lw=1.2, label=label)
    if sd is not None:
        ax.fill_between(t, mean - 3 * sd, mean + 3 * sd, color=color, alpha=0.2, lw=0,
                        label=band_label)


def plot_estimates(tab: Tables, variables: list[Variable], path: Path, *, color: str,
                   heading: str, measured: bool) -> None:
    """One panel per variable: estimate with its ±3 sd band, truth, and the measurements."""
    fig, axes = figure(len(variables))
    for ax, v in zip(axes, variables):
        meas = tab.measured(v) if measured else None
        if meas is not None:
            ax.plot(meas[0], meas[1], ".", ms=2.5, color="0.55", label="measured")
        smoothed = tab.smoothed(v)
        _band(ax, tab.time, tab.values(v), tab.sd(v), color,
              label="filtered" if smoothed is not None else "estimate")
        if smoothed is not None:       # from 'fmukf run --smooth'
            _band(ax, tab.time, smoothed[0], smoothed[1], SMOOTHED_COLOR, label="smoothed",
                  band_label="±3 sd (smoothed)")
        truth = tab.truth(v)
        if truth is not None:
            ax.plot(tab.time, truth, "--", color="k", lw=1.0, label="true")
        ax.set_ylabel(tab.label(v))
        gated = tab.gated(v) if measured else None
        if gated is not None and gated.any():
            y = tab.values(v)
            ax.plot(tab.time[gated], y[gated], "x", ms=6, color="C3",
                    label="gated (measurement skipped)")
        legend_outside(ax)
    axes[-1].set_xlabel("time [s]")
    title(fig, heading)
    save(fig, path)


def settled_limit(series: list[np.ndarray | None], after: np.ndarray) -> tuple[float, float]:
    """``(limit, whole)``: the largest magnitude of ``series`` after settling, and over
    the whole run (NaN-free; 0 where nothing is finite)."""
    def largest(mask):
        values = [np.abs(s[mask]) for s in series if s is not None]
        values = [v[np.isfinite(v)] for v in values]
        return max((float(v.max()) for v in values if v.size), default=0.0)

    return largest(after), largest(np.ones_like(after))


def plot_errors(tab: Tables, variables: list[Variable], settle: float, path: Path) -> None:
    """Estimate minus truth with ±3 sd (and the smoothed error with its own band); the
    y-axis spans the errors and bands after settling, a larger start-up transient is
    clipped and its samples beyond the axis are marked on its edge."""
    fig, axes = figure(len(variables))
    t = tab.time
    after = t >= t[0] + settle
    for ax, v in zip(axes, variables):
        truth = tab.truth(v)
        e, sd = tab.values(v) - truth, tab.sd(v)
        smoothed = tab.smoothed(v)
        ax.plot(t, e, color="C3", lw=1.0, label="error" if smoothed is None else "filtered error")
        if sd is not None:
            ax.fill_between(t, -3 * sd, 3 * sd, color="C3", alpha=0.15, lw=0, label="±3 sd")
        es = sds = None
        if smoothed is not None:
            es, sds = smoothed[0] - truth, smoothed[1]
            ax.plot(t, es, color=SMOOTHED_COLOR, lw=1.0, label="smoothed error")
            if sds is not None:
                ax.fill_between(t, -3 * sds, 3 * sds, color=SMOOTHED_COLOR, alpha=0.15, lw=0,
                                label="±3 sd (smoothed)")
        ax.axhline(0.0, color="k", lw=0.5)
        ax.axvline(t[0] + settle, color="0.5", ls=":", lw=1.0, label="settled")
        limit, whole = settled_limit([e, None if sd is None else 3 * sd, es,
                                      None if sds is None else 3 * sds], after)
        if limit > 0 and whole > CLIP_FACTOR * limit:
            limit *= 1.1
            ax.set_ylim(-limit, limit)
            beyond = [s for s in (e, es) if s is not None]
            up = np.any([s > limit for s in beyond], axis=0)
            down = np.any([s < -limit for s in beyond], axis=0)
            label = "beyond the axis (clipped)"
            for mask, sign, marker in ((up, 1, "^"), (down, -1, "v")):
                if mask.any():
                    ax.plot(t[mask], np.full(int(mask.sum()), sign * 0.96 * limit), marker,
                            ms=3, color="0.35", label=label)
                    label = None
        ax.set_ylabel(tab.label(v))
        legend_outside(ax)
    axes[-1].set_xlabel("time [s]")
    title(fig, "Estimation errors (estimate - true)")
    save(fig, path)


def plot_consistency(tab: Tables, series: list[tuple[str, np.ndarray, np.ndarray]],
                     settle: float, path: Path) -> None:
    fig, axes = figure(len(series))
    for ax, (name, values, dof) in zip(axes, series):
        d = np.where(dof > 0, dof, np.nan)
        ax.fill_between(tab.time, chi2.ppf(0.025, d), chi2.ppf(0.975, d), color="C2",
                        alpha=0.18, lw=0, label="χ² 95% band")
        ax.plot(tab.time, d, color="C2", lw=1.0, label="expected mean (dof)")
        ax.semilogy(tab.time, np.where(values > 0, values, np.nan), ".", ms=2.5, color="C0",
                    label=name)
        ax.axvline(tab.time[0] + settle, color="0.5", ls=":", lw=1.0, label="settled")
        ax.set_ylabel(name)
        legend_outside(ax)
    axes[-1].set_xlabel("time [s]")
    title(fig, "Filter consistency")
    save(fig, path)
