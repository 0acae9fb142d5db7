"""Offline analysis from the command line, each command in its own process, on the crane
FMU: ``run --smooth`` then ``report`` with the smoothed bands."""

from __future__ import annotations

import shutil

import numpy as np
import pytest
import tomlkit

from fmukf.io import read_csv
from test_cli import fmukf

DT = 0.05
STOP = 4.0
NOISE = {"s": 0.005, "phi": 0.005}
STATES = ["prismatic.s", "prismatic.v", "rev.phi", "rev.w", "revolute2.phi", "revolute2.w"]


@pytest.fixture(scope="module")
def work(tmp_path_factory):
    """The crane FMU, 4 s of simulated measurements, and a UKF spec with R from the noise."""
    from fmukf.examples import double_pendulum

    d = tmp_path_factory.mktemp("cli_offline")
    shutil.copy(double_pendulum(), d / "crane.fmu")
    fmukf("simulate", "crane.fmu", "--stop", STOP, "--sample-time", DT,
          "--input", "u=sine(amplitude=5, frequency=0.2)",
          *[a for k, v in NOISE.items() for a in ("--noise", f"{k}={v}")], "--seed", 5,
          "-o", "meas.csv", cwd=d)
    fmukf("init", "crane.fmu", "-o", "ukf.toml", "--algorithm", "ukf", "--sample-time", DT,
          "--integrator", "rk4", "--step", 0.01, cwd=d)
    doc = tomlkit.parse((d / "ukf.toml").read_text())
    for name, table in doc["outputs"].items():
        table["R"] = NOISE[name] ** 2
    (d / "ukf.toml").write_text(tomlkit.dumps(doc))
    return d


def test_run_smooth_adds_smoothed_columns_and_report_draws_them(work):
    proc = fmukf("run", "ukf.toml", "meas.csv", "-o", "est.csv", "--smooth", cwd=work)
    assert "(smoothed " in proc.stdout
    est = read_csv(work / "est.csv")
    meas = read_csv(work / "meas.csv")
    cols = list(est)
    for name in STATES:
        assert cols.index(f"{name}:smoothed") > cols.index(f"{name}:sd")
        # smoothed sd never above the filtered one, equal at the last sample
        assert np.all(est[f"{name}:smoothed_sd"] <= est[f"{name}:sd"] * (1 + 1e-9))
        assert est[f"{name}:smoothed_sd"][-1] == pytest.approx(est[f"{name}:sd"][-1])
    # the smoother uses later data: over the whole run the unmeasured states come out better
    for name in ("prismatic.v", "rev.w"):
        truth = meas[f"{name}:true"]
        rmse_f = np.sqrt(np.mean((est[name] - truth) ** 2))
        rmse_s = np.sqrt(np.mean((est[f"{name}:smoothed"] - truth) ** 2))
        assert rmse_s < rmse_f, (name, rmse_s, rmse_f)
    proc = fmukf("report", "est.csv", "--measurements", "meas.csv", "-o", "report", cwd=work)
    assert (work / "report" / "states.png").stat().st_size > 0


def test_run_lag_writes_the_apis_fixed_lag_estimates(work):
    """``--lag 8`` (no --smooth needed) writes what ``Estimator.run(data, lag=8)`` gives,
    which is the fixed-lag smoother of the run's record, not the fixed-interval one."""
    from fmukf.estimator import Estimator
    from fmukf.filters import smooth

    proc = fmukf("run", "ukf.toml", "meas.csv", "-o", "est-lag.csv", "--lag", 8, cwd=work)
    assert f"fixed lag of 8 filter sample(s) ({8 * DT:g} s)" in proc.stdout
    assert "(smoothed " in proc.stdout
    cli = read_csv(work / "est-lag.csv")
    data = read_csv(work / "meas.csv")
    api = Estimator.from_spec(work / "ukf.toml").run(data, lag=8)
    assert list(cli) == list(api.to_table())
    for key, column in api.to_table().items():
        np.testing.assert_array_equal(cli[key], column, err_msg=key)
    full = Estimator.from_spec(work / "ukf.toml").run(data, smooth=True)
    lagged = smooth(full.result, lag=8)
    for i, name in enumerate(STATES):
        np.testing.assert_allclose(cli[f"{name}:smoothed"], lagged.means[:, i], rtol=0,
                                   atol=1e-12)
    gap = np.abs(cli["rev.w:smoothed"] - full.result.smoothed.means[:, STATES.index("rev.w")])
    assert gap.max() > 1e-4   # not the fixed-interval estimates
    bad = fmukf("run", "ukf.toml", "meas.csv", "-o", "x.csv", "--lag", -1, cwd=work,
                check=False)
    assert bad.returncode == 2 and "argument --lag: '-1' must be >= 0" in bad.stderr
    assert not (work / "x.csv").exists()


def test_run_first_predict_writes_the_apis_predict_first_estimates(work):
    from fmukf.estimator import Estimator

    fmukf("run", "ukf.toml", "meas.csv", "-o", "est-first.csv", "--first", "predict", cwd=work)
    cli = read_csv(work / "est-first.csv")
    data = read_csv(work / "meas.csv")
    api = Estimator.from_spec(work / "ukf.toml").run(data, first="predict").to_table()
    default = Estimator.from_spec(work / "ukf.toml").run(data).to_table()
    for key, column in api.items():
        np.testing.assert_array_equal(cli[key], column, err_msg=key)
    assert np.max(np.abs(cli["prismatic.s"] - default["prismatic.s"])) > 1e-6


def test_tune_writes_the_spec_back_with_its_comments(work):
    """From R = 100 R* the tuned R lands near the simulated noise (0.005^2 = 2.5e-5); the
    edit is confined to the tuned values, comments and layout stay."""
    doc = tomlkit.parse((work / "ukf.toml").read_text())
    for name, table in doc["outputs"].items():
        table["R"] = 100 * NOISE[name] ** 2
    text = tomlkit.dumps(doc).replace("\n[outputs.", "\n# a comment the user wrote\n[outputs.", 1)
    (work / "start.toml").write_text(text)
    proc = fmukf("tune", "start.toml", "meas.csv", "-o", "tuned.toml", "--tune", "R:s",
                 "--tune", "R:phi", cwd=work)
    assert "log-likelihood" in proc.stdout and "mean NIS" in proc.stdout
    assert "R:phi" in proc.stdout and "R:s" in proc.stdout
    tuned = tomlkit.parse((work / "tuned.toml").read_text())
    for name, sd in NOISE.items():
        assert 0.5 * sd ** 2 < tuned["outputs"][name]["R"] < 2 * sd ** 2
    before = [ln for ln in text.splitlines() if not ln.startswith("R =")]
    after = [ln for ln in (work / "tuned.toml").read_text().splitlines()
             if not ln.startswith("R =")]
    assert before == after


def test_tune_refuses_unknown_entries_and_writes_nothing(work):
    proc = fmukf("tune", "ukf.toml", "meas.csv", "-o", "bad.toml", "--tune", "Q:nope",
                 cwd=work, check=False)
    assert proc.returncode != 0
    assert "'nope' is not a state of the spec; valid states: prismatic.s" in proc.stderr
    assert not (work / "bad.toml").exists()
