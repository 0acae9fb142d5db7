"""The report's figures are readable: every text inside the canvas (fleet.png and a run's
figures), plain tick labels, units and dataset names on fleet.png, errors.png scaled to
the errors after settling; the report's tables of parameters and smoothed errors."""

from __future__ import annotations

import math

import numpy as np
import pytest
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.text import Text

from fmukf.fleet import report as fleet_report
from fmukf.report import figures, report_metrics, write_report


def texts_outside(fig) -> list[str]:
    """The drawn texts whose bounding box (in the figure's renderer) leaves the canvas:
    titles, labels, legends, annotations, and the tick labels inside each axis' view."""
    canvas = FigureCanvasAgg(fig)
    canvas.draw()
    renderer = canvas.get_renderer()
    width, height = canvas.get_width_height()
    ticks, drawn = set(), []
    for ax in fig.axes:
        for axis, (lo, hi) in ((ax.xaxis, ax.get_xlim()), (ax.yaxis, ax.get_ylim())):
            lo, hi = sorted((lo, hi))
            for tick in axis.get_major_ticks() + axis.get_minor_ticks():
                ticks.update((id(tick.label1), id(tick.label2)))
                if lo <= tick.get_loc() <= hi:       # outside the view: not drawn
                    drawn += [label for label in (tick.label1, tick.label2)
                              if label.get_visible()]
    drawn += [t for t in fig.findobj(Text) if id(t) not in ticks and t.get_visible()]
    out = []
    for t in drawn:
        if not t.get_text().strip():
            continue
        box = t.get_window_extent(renderer)
        if box.x0 < -0.5 or box.y0 < -0.5 or box.x1 > width + 0.5 or box.y1 > height + 0.5:
            out.append(f"{t.get_text()!r} at {box.bounds}")
    return out


def _captured(monkeypatch) -> dict:
    drawn: dict = {}
    monkeypatch.setattr(figures, "save", lambda fig, path: drawn.setdefault(path.name, fig))
    return drawn


def _rows(n: int, long_names: bool = False) -> list[dict]:
    rng = np.random.default_rng(1)
    rows = []
    for i in range(n):
        name = f"test-bench-unit-{i:03d}-2026-12-16" if long_names else f"unit{i:02d}"
        nis = float(2.0 * np.exp(0.1 * rng.standard_normal()))
        rows.append({"dataset": name, "status": "ok", "mean_nis": nis, "nis_dof": 2,
                     "samples": 501, "nis_samples": 401, "nis_outlier": False,
                     "rmse:prismatic.s": float(0.0021 + 1e-4 * rng.random()),
                     "rmse:revolute2.phi": float(0.0153 + 1e-3 * rng.random())})
    rows[3]["mean_nis"], rows[3]["nis_outlier"] = 9.0, True
    return rows


@pytest.mark.parametrize("n, long_names", [(12, True), (30, False), (120, False)])
def test_fleet_figure_texts_lie_inside_the_canvas(monkeypatch, tmp_path, n, long_names):
    drawn = _captured(monkeypatch)
    rows = _rows(n, long_names)
    units = {"prismatic.s": "m", "revolute2.phi": "rad"}
    fleet_report._plot(rows, ["rmse:prismatic.s", "rmse:revolute2.phi"], tmp_path / "fleet.png",
                       units)
    fig = drawn["fleet.png"]
    assert texts_outside(fig) == []
    axes = fig.axes
    assert [ax.get_ylabel() for ax in axes] == ["mean NIS [-]", "RMSE prismatic.s [m]",
                                                "RMSE revolute2.phi [rad]"]
    for ax in axes:   # plain numbers: no offset, no 'x10^k'
        labels = [t.get_text() for t in ax.yaxis.get_ticklabels() if t.get_text()]
        assert labels and not any("10^" in s or "times" in s or "$" in s for s in labels)
        assert ax.yaxis.get_offset_text().get_text() == ""
    ticks = [t.get_text() for t in axes[-1].get_xticklabels()]
    order = [r["dataset"] for r in sorted(rows, key=lambda r: r["mean_nis"])]
    if n <= fleet_report.NAMED_DATASETS:    # each dot named on the shared axis, in order
        assert ticks == order
        red = [t.get_text() for t in axes[-1].get_xticklabels() if t.get_color() == "C3"]
        assert red == [rows[3]["dataset"]]
    else:                                   # numbered; the outlier named beside its dot
        assert rows[3]["dataset"] in [t.get_text() for t in axes[0].texts]


def _run_table(n=801, dt=0.0125, transient=100.0, wide=50.0):
    """A run of 10 s whose errors start ``transient`` times their settled size and decay,
    their sd ``1 + wide`` times its settled size."""
    rng = np.random.default_rng(2)
    t = np.arange(n) * dt
    sd = 0.01 * (1 + wide * np.exp(-t / 0.2))
    truth = np.sin(t)
    start = np.where(t < 0.5, transient * 0.01 * np.exp(-t / 0.1), 0.0)
    est = {"time": t, "revolute2.phi": truth + start + sd * rng.standard_normal(n),
           "revolute2.phi:sd": sd, "m_load": np.linspace(15.0, 19.9, n),
           "m_load:sd": np.linspace(5.0, 0.05, n)}
    est["revolute2.phi:smoothed"] = truth + 0.5 * sd * rng.standard_normal(n)
    est["revolute2.phi:smoothed_sd"] = 0.5 * sd
    est["m_load:smoothed"] = np.full(n, 19.9)
    est["m_load:smoothed_sd"] = np.full(n, 0.05)
    est["phi"] = est["revolute2.phi"]
    est["phi:sd"] = sd
    est["phi:innovation"] = 0.01 * rng.standard_normal(n)
    est["phi:gated"] = np.zeros(n)
    est["phi:gated"][[5, 300]] = 1.0
    est["nis"] = rng.chisquare(1, n)
    meas = {"time": t, "phi": truth + 0.01 * rng.standard_normal(n),
            "revolute2.phi:true": truth, "phi:true": truth}
    return est, meas


def test_run_figures_texts_lie_inside_the_canvas(monkeypatch, tmp_path):
    drawn = _captured(monkeypatch)
    est, meas = _run_table()
    write_report(est, meas, tmp_path / "r", parameters=["m_load"],
                 units={"revolute2.phi": "rad", "m_load": "kg", "phi": "rad"})
    assert sorted(drawn) == ["consistency.png", "errors.png", "outputs.png", "parameters.png",
                             "states.png"]
    for name, fig in drawn.items():
        assert texts_outside(fig) == [], name


def test_errors_figure_is_scaled_to_the_errors_after_settling(monkeypatch, tmp_path):
    drawn = _captured(monkeypatch)
    est, meas = _run_table()
    write_report(est, meas, tmp_path / "r", settle_time=2.0)
    ax = drawn["errors.png"].axes[0]
    t = est["time"]
    after = t >= 2.0
    e = est["revolute2.phi"] - meas["revolute2.phi:true"]
    es = est["revolute2.phi:smoothed"] - meas["revolute2.phi:true"]
    settled = max(np.abs(e[after]).max(), np.abs(es[after]).max(),
                  3 * est["revolute2.phi:sd"][after].max())
    assert ax.get_ylim() == pytest.approx((-1.1 * settled, 1.1 * settled), rel=1e-12)
    assert np.abs(e).max() > 10 * settled       # the transient is clipped ...
    lines = {ln.get_label(): ln for ln in ax.get_lines()}
    marked = lines["beyond the axis (clipped)"]  # ... and its samples marked at the edge
    up = (e > 1.1 * settled) | (es > 1.1 * settled)
    np.testing.assert_array_equal(marked.get_xdata(), t[up])
    assert {"filtered error", "smoothed error", "settled"} <= set(lines)
    # without a transient beyond 1.5x the settled range, matplotlib's own limits
    drawn.clear()
    calm, _ = _run_table(transient=0.0, wide=0.0)
    write_report(calm, meas, tmp_path / "calm", settle_time=2.0)
    ax = drawn["errors.png"].axes[0]
    assert "beyond the axis (clipped)" not in {ln.get_label() for ln in ax.get_lines()}
    e = calm["revolute2.phi"] - meas["revolute2.phi:true"]
    assert ax.get_ylim()[1] > np.abs(e).max()   # every error inside the axis


def test_report_tables_give_parameters_and_smoothed_errors(tmp_path):
    est, meas = _run_table()
    m = report_metrics(est, meas, parameters=["m_load"], settle_time=2.0)
    (p,) = m.parameters
    assert (p.name, p.value, p.sd) == ("m_load", est["m_load"][-1], est["m_load:sd"][-1])
    assert math.isnan(p.true)
    after = est["time"] >= 2.0
    es = (est["revolute2.phi:smoothed"] - meas["revolute2.phi:true"])[after]
    (state,) = [v for v in m.variables if v.kind == "state"]
    assert state.rmse_smoothed == pytest.approx(np.sqrt(np.mean(es ** 2)), rel=1e-12)
    inside = np.mean(np.abs(es) <= 3 * est["revolute2.phi:smoothed_sd"][after])
    assert state.inside_3sd_smoothed == pytest.approx(inside)
    page = (write_report(est, meas, tmp_path / "r", parameters=["m_load"],
                         units={"m_load": "kg"}) / "index.html").read_text()
    assert "Estimated parameters" in page and "RMSE smoothed" in page
    assert f"<td>m_load</td><td>kg</td><td>{est['m_load'][-1]:.4g}</td>" in page
