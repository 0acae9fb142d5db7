"""One rule for every figure: `fmukf run`, `report`, `tune` and a fleet's summary compute the
mean NIS / NEES the same way (after settling, fmukf.settling), on the same degrees of
freedom (NEES over the states with a known truth), and print the same digits."""

from __future__ import annotations

import math
import re
import shutil

import numpy as np
import pytest
import tomlkit
from scipy.stats import chi2

from conftest import build_test_fmu
from fmukf.io import read_csv
from fmukf.settling import ConsistencyStat, consistency, stat_line
from test_cli import fmukf

DT, STOP, NOISE = 0.05, 8.0, 0.02


@pytest.fixture(scope="module")
def work(tmp_path_factory):
    """Van der Pol (FMI 2) with mu estimated: 2 states with truth, 3 filter states; R
    four times the simulated noise variance, so that tuning R moves it."""
    d = tmp_path_factory.mktemp("rule")
    shutil.copy(build_test_fmu("van_der_pol", 2), d / "vdp.fmu")
    fmukf("init", "vdp.fmu", "-o", "filter.toml", "--sample-time", DT, "--estimate", "mu",
          cwd=d)
    doc = tomlkit.parse((d / "filter.toml").read_text())
    for table in doc["outputs"].values():
        table["R"] = 4 * NOISE ** 2
    doc["parameters"]["mu"]["init"] = 1.2
    doc["parameters"]["mu"]["P0"] = 0.25
    (d / "filter.toml").write_text(tomlkit.dumps(doc))
    fmukf("simulate", "vdp.fmu", "--stop", STOP, "--sample-time", DT,
          "--input", "u=sine(amplitude=0.5, frequency=0.3)", "--noise", f"x0={NOISE}",
          "--noise", f"x1={NOISE}", "--seed", 7, "-o", "meas.csv", cwd=d)
    return d


def _figure(text: str, name: str) -> str:
    """The printed mean ``name`` (``NIS`` / ``NEES``) of a command's output."""
    return re.search(rf"mean {name} (\S+) \(dof", text).group(1)


def _reference(est, column: str, settle: float | None) -> tuple[str, int, int, str, str]:
    """(mean, dof, samples, lower, upper bound) printed as every command prints them,
    computed here from the estimates file: the samples with t >= t0 + settle (default
    20 % of the span), the mean's bounds chi2.ppf(q, sum of dof) / K."""
    t = est["time"]
    after = t >= t[0] + (0.2 * (t[-1] - t[0]) if settle is None else settle)
    values = est[column][after]
    if column == "nis":
        dof = sum(np.isfinite(est[c][after]) & (est[c.replace(":innovation", ":gated")][after]
                                                 == 0)
                  for c in est if c.endswith(":innovation")).astype(float)
    else:
        dof = est["nees_dof"][after]
    ok = np.isfinite(values) & (dof > 0)
    K, total = int(ok.sum()), float(dof[ok].sum())
    lo, hi = chi2.ppf([0.025, 0.975], total) / K
    return (f"{values[ok].mean():.4g}", int(round(total / K)), K, f"{lo:.4g}", f"{hi:.4g}")


@pytest.mark.parametrize("settle", [None, 3.0], ids=["default", "settle3"])
def test_run_report_tune_and_the_fleet_print_the_same_figures(work, settle):
    d = work
    opt = [] if settle is None else ["--settle-time", settle]
    tag = "d" if settle is None else "s"
    run = fmukf("run", "filter.toml", "meas.csv", "-o", f"est-{tag}.csv", *opt, cwd=d).stdout
    est = read_csv(d / f"est-{tag}.csv")
    report = fmukf("report", f"est-{tag}.csv", "--measurements", "meas.csv", "-o",
                   f"report-{tag}", *opt, cwd=d).stdout
    nis, nees = _reference(est, "nis", settle), _reference(est, "nees", settle)
    assert nees[1] == 2                      # the states with a known truth, not mu
    for out in (run, report):
        for name, ref in (("NIS", nis), ("NEES", nees)):
            line = next(ln for ln in out.splitlines() if f"mean {name} " in ln)
            assert (f"mean {name} {ref[0]} (dof {ref[1]}, {ref[2]} samples after settling "
                    in line), (line, ref)
            assert f"95 % bounds of the mean [{ref[3]}, {ref[4]}])" in line
    # tune: the mean NIS before is the spec's filter's, after that of the tuned spec
    tune = fmukf("tune", "filter.toml", "meas.csv", "-o", f"tuned-{tag}.toml", "--tune", "R",
                 *opt, cwd=d).stdout
    before, after, dof = re.search(r"mean NIS (\S+) -> (\S+) \(dof (\d+), after settling",
                                   tune).groups()
    assert before == nis[0]
    run_tuned = fmukf("run", f"tuned-{tag}.toml", "meas.csv", "-o", f"est-tuned-{tag}.csv",
                      *opt, cwd=d).stdout
    tuned = _reference(read_csv(d / f"est-tuned-{tag}.csv"), "nis", settle)
    assert after == tuned[0] == _figure(run_tuned, "NIS") and int(dof) == tuned[1]
    assert f"95 % bounds of the mean [{tuned[3]}, {tuned[4]}])" in tune
    if settle is None:
        assert "after settling (t >= t0 + 1.6 s)" in tune
    else:
        assert "after settling (t >= t0 + 3 s)" in tune


def test_a_fleet_summary_holds_the_figures_of_run(work):
    from fmukf.fleet.summary import read_summary

    d = work
    (d / "data").mkdir()
    for name in ("a", "b"):
        shutil.copy(d / "meas.csv", d / "data" / f"{name}.csv")
    run = fmukf("run", "filter.toml", "meas.csv", "-o", "est-f.csv", cwd=d).stdout
    fmukf("run", "filter.toml", "data", "-o", "fleet", "--workers", "1", cwd=d)
    rows = read_summary(d / "fleet")
    est = read_csv(d / "est-f.csv")
    nis, nees = _reference(est, "nis", None), _reference(est, "nees", None)
    for row in rows:
        assert row["status"] == "ok"
        assert f"{row['mean_nis']:.4g}" == nis[0] == _figure(run, "NIS")
        assert f"{row['mean_nees']:.4g}" == nees[0] == _figure(run, "NEES")
        assert (row["nis_dof"], row["nis_samples"], row["nees_dof"]) == (nis[1], nis[2], 2)
        assert (f"{row['nis_low']:.4g}", f"{row['nis_high']:.4g}") == nis[3:]
        assert row["parameter:mu"] == pytest.approx(est["mu"][-1], rel=1e-12)
        assert row["parameter_sd:mu"] == pytest.approx(est["mu:sd"][-1], rel=1e-12)


def test_consistency_counts_the_measured_elements_of_each_sample():
    """Samples with 0 measured elements (or NaN) and those before settling do not count;
    the mean's bounds are chi2.ppf(q, sum_k m_k) / K in closed form."""
    t = np.arange(11.0)
    values = np.array([9.0, 9.0, 1.0, np.nan, 2.0, 0.5, 3.0, 1.5, 2.5, 0.0, 1.0])
    dof = np.array([2, 2, 2, 0, 1, 2, 2, 1, 2, 0, 2])
    stat = consistency("NIS", values, dof, t, settle=2.0)
    used = [2, 4, 5, 6, 7, 8, 10]
    K, total = len(used), int(dof[used].sum())
    assert (stat.samples, stat.dof) == (K, round(total / K))
    assert stat.mean == pytest.approx(values[used].mean(), rel=1e-15)
    assert stat.mean_bounds == pytest.approx(tuple(chi2.ppf([0.025, 0.975], total) / K),
                                             rel=1e-12)
    inside = [chi2.ppf(0.025, dof[k]) <= values[k] <= chi2.ppf(0.975, dof[k]) for k in used]
    assert stat.inside_fraction == pytest.approx(np.mean(inside))
    assert stat.settle_time == 2.0
    assert consistency("NIS", values, dof, t, settle=None).settle_time == pytest.approx(2.0)
    assert consistency("NIS", np.full(3, np.nan), 1, np.arange(3.0)) is None
    line = stat_line(ConsistencyStat("NEES", 2, 321, 1.98765, (1.787, 2.225), 0.95, 4.0))
    assert line == ("mean NEES 1.988 (dof 2, 321 samples after settling (t >= t0 + 4 s); "
                    "95 % bounds of the mean [1.787, 2.225]): consistent")


def test_a_fleet_agreeing_closer_than_chance_marks_no_outlier():
    """The modified z-score's spread is at least a consistent filter's sampling sd of
    log(mean NIS), sqrt(2 / (K m)): means that agree by chance more closely than that
    (MAD / 0.6745 = 0.006 here, against sqrt(2 / 160) = 0.112) mark nothing at 0.3 off the
    median, and still mark a unit at 2 off it."""
    from fmukf.fleet.summary import mark_outliers

    logs = [0.0, 0.005, -0.005, 0.004, -0.004, 0.003, -0.003, 0.3, -0.3, 2.0]
    rows = [{"status": "ok", "mean_nis": 2.0 * math.exp(x), "nis_samples": 80, "nis_dof": 2}
            for x in logs]
    mark_outliers(rows)
    assert [r["nis_outlier"] for r in rows] == [False] * 9 + [True]
    spread = math.sqrt(2 / 160)
    assert 0.3 / spread < 3.5 < 2.0 / spread
    mad = float(np.median(np.abs(np.array(logs) - np.median(logs))))
    assert 0.3 * 0.6745 / mad > 3.5             # the MAD alone would mark 0.3 and -0.3
