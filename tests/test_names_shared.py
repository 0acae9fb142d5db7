"""States that are also outputs of the same name (tests/fmus/van_der_pol: states x0, x1
are the outputs x0, x1, as in the Modelica Reference FMUs' VanDerPol), end to end for FMI 2
and FMI 3: init, simulate, run, report and export each keep the state's and the output's
own columns, panels and FMI names (the scheme of fmukf.columns, docs/outputs.md), and the
exported FMU stepped by FMPy gives `fmukf run`'s numbers."""

from __future__ import annotations

import re
import shutil
import zipfile

import numpy as np
import pytest
import tomlkit
from scipy.stats import chi2

from conftest import build_test_fmu
from fmukf.io import read_csv
from test_cli import fmukf
from export_setup import Driven

DT, STOP, NOISE = 0.05, 10.0, 0.02
STATE_COLUMNS = ["x0", "x1", "mu"]
ESTIMATE_COLUMNS = ["time", "x0", "x1", "mu", "x0:sd", "x1:sd", "mu:sd",
                    "x0:smoothed", "x1:smoothed", "mu:smoothed",
                    "x0:smoothed_sd", "x1:smoothed_sd", "mu:smoothed_sd",
                    "x0:output", "x0:output:sd", "x1:output", "x1:output:sd",
                    "x0:output:innovation", "x1:output:innovation",
                    "x0:output:gated", "x1:output:gated", "nis", "nees", "nees_dof"]


@pytest.fixture(scope="module", params=[2, 3], ids=["fmi2", "fmi3"])
def vdp(request, tmp_path_factory):
    """init -> edit -> simulate -> run --smooth -> report -> export, on one FMI version."""
    d = tmp_path_factory.mktemp(f"vdp{request.param}")
    shutil.copy(build_test_fmu("van_der_pol", request.param), d / "vdp.fmu")
    init = fmukf("init", "vdp.fmu", "-o", "filter.toml", "--sample-time", DT,
                 "--estimate", "mu", cwd=d)
    doc = tomlkit.parse((d / "filter.toml").read_text())
    for table in doc["outputs"].values():
        table["R"] = NOISE ** 2                       # R from the simulated noise
    doc["states"]["x0"]["init"] = 1.8                 # a wrong initial guess
    doc["states"]["x0"]["P0"] = 0.09
    doc["parameters"]["mu"]["init"] = 1.3             # true 1
    doc["parameters"]["mu"]["P0"] = 0.25
    (d / "filter.toml").write_text(tomlkit.dumps(doc))
    fmukf("simulate", "vdp.fmu", "--stop", STOP, "--sample-time", DT,
          "--input", "u=sine(amplitude=0.5, frequency=0.3)", "--noise", f"x0={NOISE}",
          "--noise", f"x1={NOISE}", "--seed", 4, "-o", "meas.csv", cwd=d)
    run = fmukf("run", "filter.toml", "meas.csv", "-o", "est.csv", "--smooth", cwd=d)
    report = fmukf("report", "est.csv", "--measurements", "meas.csv", "--spec", "filter.toml",
                   "-o", "report", cwd=d)
    fmukf("export", "filter.toml", "-o", "est.fmu", "--fmi-version", request.param, cwd=d)
    return {"dir": d, "fmi": request.param, "init": init.stdout, "run": run.stdout,
            "report": report.stdout, "meas": read_csv(d / "meas.csv"),
            "est": read_csv(d / "est.csv")}


def test_init_reads_each_output_from_its_own_column(vdp):
    spec = tomlkit.parse((vdp["dir"] / "filter.toml").read_text())
    assert "2 states (x0, x1)" in vdp["init"] and "outputs: x0, x1" in vdp["init"]
    assert list(spec["states"]) == ["x0", "x1"] and list(spec["outputs"]) == ["x0", "x1"]
    assert [spec["outputs"][n]["column"] for n in ("x0", "x1")] == ["x0", "x1"]
    assert spec["inputs"]["u"]["column"] == "u"


def test_simulate_writes_the_state_and_the_output_truth_each_in_its_column(vdp):
    meas = vdp["meas"]
    assert list(meas) == ["time", "u", "x0", "x1", "x0:true", "x1:true", "x0:output:true",
                          "x1:output:true"]
    # one FMU variable: the output's truth is the state's, the measurement adds the noise
    np.testing.assert_array_equal(meas["x0:output:true"], meas["x0:true"])
    noise = meas["x0"] - meas["x0:true"]
    assert 0.7 * NOISE < np.std(noise) < 1.3 * NOISE


def test_run_writes_the_documented_columns_and_the_output_beside_the_state(vdp):
    est, meas = vdp["est"], vdp["meas"]
    assert list(est) == ESTIMATE_COLUMNS
    # h(x) = x: the output of the estimate and its first-order sd are the state's
    np.testing.assert_allclose(est["x0:output"], est["x0"], rtol=0, atol=1e-12)
    np.testing.assert_allclose(est["x1:output:sd"], est["x1:sd"], rtol=1e-9, atol=0)
    # the innovation of the first sample (an update of the prior init) is y_0 - init
    assert est["x0:output:innovation"][0] == pytest.approx(meas["x0"][0] - 1.8, abs=1e-12)
    # NEES over the two states with a known truth (mu's is not in the data)
    np.testing.assert_array_equal(est["nees_dof"], 2.0)
    assert "mean NEES" in vdp["run"] and "(dof 2," in vdp["run"].split("mean NEES")[1]
    # the estimated parameter in the summary, value and sd at the last sample
    line = next(ln for ln in vdp["run"].splitlines() if ln.strip().startswith("mu "))
    assert f"{est['mu'][-1]:.4g} (sd {est['mu:sd'][-1]:.4g})" in line
    assert abs(est["mu"][-1] - 1.0) < 3 * est["mu:sd"][-1] + 0.02


def test_report_gives_states_and_outputs_their_own_panels_and_rows(vdp, monkeypatch):
    from fmukf.report import figures, write_report

    page = (vdp["dir"] / "report" / "index.html").read_text()
    for name in ("x0", "x1"):   # a row per kind in the table of errors
        assert f"<tr><td>{name}</td><td>state</td>" in page
        assert f"<tr><td>{name}</td><td>output</td>" in page
    assert "<td>mu</td>" in page and "Estimated parameters" in page
    assert sorted(p.name for p in (vdp["dir"] / "report").glob("*.png")) == [
        "consistency.png", "errors.png", "outputs.png", "parameters.png", "states.png"]
    drawn = {}
    monkeypatch.setattr(figures, "save", lambda fig, path: drawn.setdefault(path.name, fig))
    write_report(vdp["est"], vdp["meas"], vdp["dir"] / "again", parameters=["mu"])

    def panels(name):
        return [(ax.get_ylabel(), ax.get_legend_handles_labels()[1])
                for ax in drawn[name].axes]

    states = panels("states.png")
    assert [y for y, _ in states] == ["x0", "x1"]
    assert all({"filtered", "smoothed", "true"} <= set(labels) for _, labels in states)
    outputs = panels("outputs.png")
    assert [y for y, _ in outputs] == ["x0 (output)", "x1 (output)"]
    assert all("measured" in labels and "smoothed" not in labels for _, labels in outputs)
    assert [y for y, _ in panels("parameters.png")] == ["mu"]
    # the state panel draws the state's columns, the output panel the output's
    lines = {ln.get_label(): ln.get_ydata() for ln in drawn["states.png"].axes[0].get_lines()}
    np.testing.assert_array_equal(lines["smoothed"], vdp["est"]["x0:smoothed"])


def test_report_judges_nees_on_the_states_with_truth(vdp):
    """mu estimated on a plant of 2 true states: NEES has dof 2, and the printed bounds are
    chi2.ppf({0.025, 0.975}, 2 K) / K over the K samples after settling."""
    t = vdp["est"]["time"]
    K = int(np.sum(t >= t[0] + 0.2 * (t[-1] - t[0])))
    lo, hi = chi2.ppf([0.025, 0.975], 2 * K) / K
    for out in (vdp["run"], vdp["report"]):
        line = next(ln for ln in out.splitlines() if "mean NEES" in ln)
        assert f"(dof 2, {K} samples after settling (t >= t0 + 2 s); 95 % bounds of the " \
               f"mean [{lo:.4g}, {hi:.4g}])" in line


def test_export_names_the_state_and_the_output_apart_and_equals_run(vdp):
    fmu = vdp["dir"] / "est.fmu"
    with zipfile.ZipFile(fmu) as z:
        xml = z.read("modelDescription.xml").decode()
    names = re.findall(r'<(?:ScalarVariable|Float64) name="([^"]+)"', xml)
    outputs = ["x_x0", "x_x1", "x_mu", "sd_x0", "sd_x1", "sd_mu", "x_x0_output", "x_x1_output",
               "sd_x0_output", "sd_x1_output", "nis"]
    assert ("time" in names) == (vdp["fmi"] == 3)     # FMI 3's independent variable
    names = [n for n in names if n != "time"]
    assert names[:3 + len(outputs)] == ["u", "m_x0", "m_x1", *outputs]
    assert 'name="x_x0_output"' in xml and "output x0 of the estimate" in xml
    assert "estimate of state x0" in xml
    data, est = vdp["meas"], vdp["est"]
    drv = Driven(str(fmu))
    try:
        vr = drv.vr
        got = []
        for k in range(data["time"].shape[0]):
            drv.set([vr["u"], vr["m_x0"], vr["m_x1"]], [data["u"][k], data["x0"][k],
                                                       data["x1"][k]])
            drv.do_step(float(data["time"][k]), DT)
            got.append(drv.get([vr[n] for n in outputs]))
    finally:
        drv.close()
    columns = ["x0", "x1", "mu", "x0:sd", "x1:sd", "mu:sd", "x0:output", "x1:output",
               "x0:output:sd", "x1:output:sd", "nis"]
    ref = np.column_stack([est[c] for c in columns])
    np.testing.assert_allclose(np.array(got), ref, rtol=1e-9, atol=1e-300)
