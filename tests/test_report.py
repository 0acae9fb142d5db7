"""The report: files and links, metrics against closed forms, atomic folder writes."""

from __future__ import annotations

import math
import os
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pytest
from scipy.stats import chi2

import fmukf.report.figures as figures_module
from fmukf.errors import DataError
from fmukf.report import report_metrics, write_report
from fmukf.report.tables import nis_series, read_tables

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


class _Links(HTMLParser):
    def __init__(self):
        super().__init__()
        self.refs: list[str] = []

    def handle_starttag(self, tag, attrs):
        for key, value in attrs:
            if key in ("src", "href") and value:
                self.refs.append(value)


def html_references(index: Path) -> list[str]:
    parser = _Links()
    parser.feed(index.read_text(encoding="utf-8"))
    return parser.refs


def synthetic(seed=0, sd_scale=1.0, n=1001, dt=0.01):
    """Estimates whose errors are exactly N(0, sd^2) draws, and a measurement table
    on a grid twice as fine that holds the (linear) truth of the states.

    ``sd_scale`` < 1 makes the reported sd over-confident by that factor."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) * dt
    sd_a = np.full(n, 0.1)
    sd_b = 0.05 * (1 + t)
    a_true, b_true = 0.5 * t, -t
    a = a_true + sd_a * rng.standard_normal(n)
    b = b_true + sd_b * rng.standard_normal(n)
    S = 0.2**2
    innov = math.sqrt(S) * rng.standard_normal(n)
    est = {"time": t, "a": a, "b": b, "y": a, "a:sd": sd_a * sd_scale, "b:sd": sd_b * sd_scale,
           "y:sd": sd_a * sd_scale, "y:innovation": innov, "nis": innov**2 / S}
    tm = np.arange(2 * n - 1) * (dt / 2)
    meas = {"time": tm, "y": 0.5 * tm + 0.2 * rng.standard_normal(tm.size),
            "a:true": 0.5 * tm, "b:true": -tm, "y:true": 0.5 * tm}
    return est, meas


def test_report_files_and_links_exist(tmp_path):
    est, meas = synthetic()
    out = write_report(est, meas, tmp_path / "report")
    names = sorted(p.name for p in out.iterdir())
    assert names == [".fmukf-folder", "consistency.png", "errors.png", "index.html", "outputs.png",
                     "states.png"]
    refs = html_references(out / "index.html")
    assert sorted(refs) == ["consistency.png", "errors.png", "outputs.png", "states.png"]
    for ref in refs:
        data = (out / ref).read_bytes()
        assert data[:8] == PNG_MAGIC and len(data) > 5000
    text = (out / "index.html").read_text()
    assert "RMSE" in text and "NEES" in text and "NIS" in text
    # no temporary folders left beside the report
    assert sorted(p.name for p in tmp_path.iterdir()) == ["report"]


def test_gated_measurements_are_marked_and_leave_the_nis_dof(tmp_path):
    est, meas = synthetic(n=201)
    gated = np.zeros(201)
    gated[[50, 120]] = 1.0
    est["y:gated"] = gated
    est["nis"] = np.where(gated > 0, np.nan, est["nis"])
    text = (write_report(est, meas, tmp_path / "r") / "index.html").read_text()
    assert "Innovation gate" in text and "y: 2 (t = 0.5, 1.2 s)" in text
    assert "&plusmn;3 sd" in text
    labelled = write_report(est, meas, tmp_path / "u", units={"a": "m", "y": "V"})
    assert "<td>a</td><td>state</td><td>m</td>" in (labelled / "index.html").read_text()
    t, dof = nis_series(read_tables(est, meas))
    assert dof[50] == 0 and dof[51] == 1
    assert "Innovation gate" not in (write_report(synthetic()[0], None, tmp_path / "s")
                                     / "index.html").read_text()


def test_without_truth_only_outputs_states_and_nis(tmp_path):
    est, _ = synthetic()
    out = write_report(est, None, tmp_path / "r")
    refs = html_references(out / "index.html")
    assert sorted(refs) == ["consistency.png", "outputs.png", "states.png"]
    assert all((out / r).is_file() for r in refs)


def test_metrics_match_direct_computation_and_chi_square(tmp_path):
    est, meas = synthetic(seed=3)
    m = report_metrics(est, meas)  # default: skip the first 20 % = 2 s
    assert m.settle_time == pytest.approx(2.0)
    after = est["time"] >= 2.0
    K = int(after.sum())
    rmse_a = np.sqrt(np.mean((est["a"] - 0.5 * est["time"])[after] ** 2))
    assert m.rmse("a") == pytest.approx(rmse_a, rel=1e-12)
    assert m.rmse("y") == pytest.approx(rmse_a, rel=1e-12)
    # NEES from the sds: sum of 2 squared standard normals, chi2(2) with the
    # per-sample 95 % bounds [-2 ln 0.975, -2 ln 0.025] in closed form.
    nees = m.nees
    assert nees.dof == 2 and nees.samples == K
    z = ((est["a"] - 0.5 * est["time"]) / est["a:sd"]) ** 2 \
        + ((est["b"] + est["time"]) / est["b:sd"]) ** 2
    lo, hi = -2 * math.log(0.975), -2 * math.log(0.025)
    inside = np.mean((z[after] >= lo) & (z[after] <= hi))
    assert nees.inside_fraction == pytest.approx(inside, abs=1e-12)
    # a consistent filter: coverage 95 % within 4 binomial sds, mean within its bounds
    assert abs(nees.inside_fraction - 0.95) < 4 * math.sqrt(0.95 * 0.05 / K)
    # the sum of K independent chi2(2) samples is chi2(2 K): the mean's 95 % bounds
    assert nees.mean_bounds == pytest.approx(tuple(chi2.ppf([0.025, 0.975], 2 * K) / K),
                                             rel=1e-12)
    # and about normal with mean 2, sd 2/sqrt(K)
    half_width = 1.96 * 2 / math.sqrt(K)
    assert nees.mean_bounds == pytest.approx((2 - half_width, 2 + half_width), rel=2e-3)
    assert nees.consistent
    assert m.nis.dof == 1 and m.nis.consistent
    assert m.nis.mean_bounds == pytest.approx(tuple(chi2.ppf([0.025, 0.975], K) / K), rel=1e-12)
    assert m.nis.mean == pytest.approx(np.mean(est["nis"][after]), rel=1e-12)
    # coverage of +-3 sd for a normal: 99.73 %
    cover = {v.name: v.inside_3sd for v in m.variables}
    assert abs(cover["b"] - 0.9973) < 4 * math.sqrt(0.9973 * 0.0027 / K) + 1 / K


def test_overconfident_filter_is_flagged():
    est, meas = synthetic(seed=4, sd_scale=0.5)
    m = report_metrics(est, meas, settle_time=1.0)
    assert m.nees.mean == pytest.approx(8.0, rel=0.1)  # 4 x chi2(2) mean
    assert not m.nees.consistent
    cover = {v.name: v.inside_3sd for v in m.variables}
    assert cover["a"] < 0.95  # P(|z| <= 1.5) = 0.866


def test_nees_column_is_used_when_present():
    est, meas = synthetic(seed=5)
    est["nees"] = np.full(est["time"].size, 2.0)
    m = report_metrics(est, meas)
    assert m.nees.mean == 2.0 and m.nees.dof == 2


def test_failed_report_leaves_nothing_and_keeps_previous(tmp_path, monkeypatch):
    est, meas = synthetic()
    out = tmp_path / "report"

    def broken(*args, **kwargs):
        raise RuntimeError("plot failed")

    monkeypatch.setattr(figures_module, "plot_errors", broken)
    with pytest.raises(RuntimeError, match="plot failed"):
        write_report(est, meas, out)
    assert list(tmp_path.iterdir()) == []
    monkeypatch.undo()
    write_report(est, meas, out)
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    monkeypatch.setattr(figures_module, "plot_errors", broken)
    with pytest.raises(RuntimeError, match="plot failed"):
        write_report(est, meas, out)
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    assert [p.name for p in tmp_path.iterdir()] == ["report"]


def test_refuses_folder_that_is_not_a_report(tmp_path):
    est, meas = synthetic()
    (tmp_path / "mine").mkdir()
    (tmp_path / "mine" / "thesis.tex").write_text("keep me")
    with pytest.raises(DataError, match="does not hold a previous report"):
        write_report(est, meas, tmp_path / "mine")
    assert os.listdir(tmp_path / "mine") == ["thesis.tex"]


@pytest.mark.parametrize("mutate, fragment", [
    (lambda e: e.pop("time"), "no 'time' column"),
    (lambda e: [e.pop(k) for k in list(e) if k.endswith(":sd") or k.endswith(":innovation")],
     "estimates: no estimated variables"),
    (lambda e: e.__setitem__("a", e["a"][:-1]), "column 'a' has 1000 values"),
    (lambda e: e.__setitem__("time", e["time"][::-1].copy()), "strictly increasing"),
])
def test_bad_estimate_tables(tmp_path, mutate, fragment):
    est, meas = synthetic()
    mutate(est)
    with pytest.raises(DataError, match=fragment):
        write_report(est, meas, tmp_path / "r")
    assert list(tmp_path.iterdir()) == []
