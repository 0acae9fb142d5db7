"""``fmukf export``: the filter of a spec as an FMI 2 or FMI 3 Co-Simulation FMU, run
without Python.

The exported FMU (either FMI version, nesting an FMI 2 or FMI 3 plant), stepped by FMPy
over the data of a ``fmukf simulate`` run (one measurement missing in some rows), must
reproduce what ``Estimator.run`` (the code of ``fmukf run``) computes on the same spec and
data, to 1e-9 relative, for the four algorithms and sample factors 1 and 2; pass FMPy's
validation; link no libpython; restore a saved FMU state to bit-identical outputs; and
after a reset run as after instantiate. A spec the C core cannot carry is refused, naming
what is missing.
"""

import shutil
import subprocess
import zipfile
from pathlib import Path

import numpy as np
import pytest
import tomlkit
from fmpy import read_model_description
from fmpy.validation import validate_fmu

from conftest import build_test_fmu
from fmukf.cli import main
from fmukf.export import ExportError, export_fmu
from fmukf.fmu.probe import FmuCapabilityWarning
from fmukf.io import read_csv
from export_setup import (ALGORITHMS, DT, FMI, Driven, driven_run, estimating_spec_for,
                          reference_of, spec_for)


@pytest.mark.parametrize("plant", [2, 3], ids=["plant2", "plant3"])
@FMI
@pytest.mark.parametrize("factor", [1, 2])
@pytest.mark.parametrize("algorithm", ALGORITHMS)
def test_exported_fmu_equals_fmukf_run(export_work, algorithm, factor, fmi, plant):
    """Every pairing: an FMI 2 or FMI 3 estimator nesting an FMI 2 or FMI 3 plant."""
    spec = spec_for(export_work, algorithm, factor, plant)
    fmu = export_fmu(spec, export_work / f"{algorithm}{factor}-{fmi}-{plant}.fmu", fmi_version=fmi)
    data = read_csv(export_work / "meas.csv")
    ref = reference_of(spec, data)
    got = driven_run(fmu, data)[::factor, :ref.shape[1]]   # the posterior of the last filter sample
    assert got.shape == ref.shape
    np.testing.assert_allclose(got, ref, rtol=1e-9, atol=1e-300)
    # the filter did export_work: it moved the estimate of the wrong initial guess
    assert abs(got[-1, 0] - 0.1) > 1e-3


@FMI
def test_exported_fmu_validates_and_links_no_python(export_work, fmi):
    import fmpy

    fmu = export_fmu(spec_for(export_work, "ukf", 1), export_work / f"crane_ukf{fmi}.fmu", fmi_version=fmi)
    assert validate_fmu(str(fmu)) == []
    md = read_model_description(str(fmu))
    assert md.fmiVersion == f"{fmi}.0"
    assert md.coSimulation.canHandleVariableCommunicationStepSize
    assert md.coSimulation.canGetAndSetFMUstate and md.coSimulation.canSerializeFMUstate
    assert md.defaultExperiment.stepSize == str(DT) or float(md.defaultExperiment.stepSize) == DT
    names = {v.name: v for v in md.modelVariables}
    assert names["x_prismatic_s"].description == "estimate of state prismatic.s"
    assert names["m_phi"].causality == "input"
    assert names["x_prismatic_s"].type == ("Float64" if fmi == 3 else "Real")
    outputs = [v for v in md.modelVariables if v.causality == "output"]
    assert [u.variable for u in md.outputs] == outputs
    assert [u.variable for u in md.initialUnknowns] == outputs
    if fmi == 3:
        assert names["time"].causality == "independent"
    folder = fmpy.platform if fmi == 2 else fmpy.platform_tuple
    with zipfile.ZipFile(fmu) as zf:
        listed = zf.namelist()
        assert "resources/plant/modelDescription.xml" in listed
        binary = export_work / f"estimator{fmi}.so"
        binary.write_bytes(zf.read(f"binaries/{folder}/crane_ukf{fmi}.so"))
    readelf = shutil.which("readelf")
    if readelf is None:
        pytest.skip("readelf not installed")
    dynamic = subprocess.run([readelf, "-d", str(binary)], capture_output=True, text=True,
                             check=True).stdout
    needed = [line.split("[")[1].rstrip("]") for line in dynamic.splitlines() if "NEEDED" in line]
    assert needed and not any("python" in n for n in needed), needed


def test_cvode_integrator_is_refused(export_work):
    spec = spec_for(export_work, "ukf", 1, method="cvode")
    with pytest.raises(ExportError, match="cvode.*fixed-step explicit Runge-Kutta"):
        export_fmu(spec, export_work / "never.fmu")
    assert not (export_work / "never.fmu").exists()


def test_implicit_integrator_is_refused(export_work):
    with pytest.raises(ExportError, match="'radau5' is not in the C core"):
        export_fmu(spec_for(export_work, "ukf", 1, method="radau5"), export_work / "never.fmu")


def test_co_simulation_plant_is_refused(export_work):
    doc = tomlkit.parse((export_work / "base2.toml").read_text())
    doc["fmu"]["mode"] = "cs"
    doc["integrator"]["method"] = "fmu"
    (export_work / "cs.toml").write_text(tomlkit.dumps(doc))
    with pytest.raises(ExportError, match="runs the plant in Model Exchange.*mode = 'cs'"):
        export_fmu(export_work / "cs.toml", export_work / "never.fmu")


def test_plant_without_binary_for_the_platform_is_refused(export_work):
    with zipfile.ZipFile(export_work / "crane.fmu") as src, \
            zipfile.ZipFile(export_work / "nobinary.fmu", "w") as dst:
        for item in src.infolist():
            if not item.filename.startswith("binaries/"):
                dst.writestr(item, src.read(item))
    doc = tomlkit.parse((export_work / "base2.toml").read_text())
    doc["fmu"]["path"] = "nobinary.fmu"
    (export_work / "nobinary.toml").write_text(tomlkit.dumps(doc))
    with pytest.raises(ExportError, match=r"no binary binaries/linux64/DoublePendulumCrane\.so"):
        export_fmu(export_work / "nobinary.toml", export_work / "never.fmu")


def test_plant_with_events_exports(tmp_path):
    """The thermostat (a state event, its heater a discrete variable) exports with the
    core's event protocol (tests/test_export_events.py compares the runs)."""
    fmu = build_test_fmu("thermostat", 2)
    shutil.copy(fmu, tmp_path / "plant.fmu")
    assert main(["init", str(tmp_path / "plant.fmu"), "-o", str(tmp_path / "f.toml"),
                 "--integrator", "rk4"], isolate=False) == 0
    out = export_fmu(tmp_path / "f.toml", tmp_path / "thermostat.fmu")
    assert validate_fmu(str(out)) == []
    with zipfile.ZipFile(out) as zf:
        config = zf.read("resources/filter.cfg").decode().splitlines()
    assert {"events 1", "nz 1", "needs_completed 0", "follow 1"} <= set(config)


def test_cli_export_both_fmi_versions_and_a_refusal(export_work, capsys):
    spec = spec_for(export_work, "ukf-sr", 1)
    assert main(["export", spec, "-o", str(export_work / "cli.fmu")], isolate=False) == 0
    assert read_model_description(str(export_work / "cli.fmu")).fmiVersion == "2.0"
    assert "wrote" in capsys.readouterr().out
    assert main(["export", spec, "-o", str(export_work / "cli3.fmu"), "--fmi-version", "3"],
                isolate=False) == 0
    assert read_model_description(str(export_work / "cli3.fmu")).fmiVersion == "3.0"
    assert "FMI 3.0 Co-Simulation" in capsys.readouterr().out
    with pytest.raises(ExportError, match="--fmi-version 4: .*use --fmi-version 2 or 3"):
        export_fmu(spec, export_work / "never.fmu", fmi_version=4)
    assert not (export_work / "never.fmu").exists()


@FMI
@pytest.mark.parametrize("algorithm", ALGORITHMS)
def test_exported_fmu_estimates_parameters_as_fmukf_run(export_work, algorithm, fmi):
    """An estimated parameter is a state of the exported filter: x_m_load / sd_m_load in
    kg equal ``fmukf run``'s m_load / m_load:sd, and the rest of the run with it."""
    spec = estimating_spec_for(export_work, algorithm, fmi)
    fmu = export_fmu(spec, export_work / f"estimating-{algorithm}-{fmi}.fmu", fmi_version=fmi)
    names = {v.name: v for v in read_model_description(str(fmu)).modelVariables}
    assert names["x_m_load"].description == "estimate of parameter m_load"
    assert (names["P0_m_load"].causality, names["P0_m_load"].start) == ("parameter", "25.0")
    data = read_csv(export_work / "meas.csv")
    ref = reference_of(spec, data)
    drv = Driven(fmu)
    try:
        got = np.array([drv.step(data, k) for k in range(data["time"].shape[0])])
        assert drv.outputs[6] == "x_m_load" and drv.outputs[13] == "sd_m_load"
    finally:
        drv.close()
    got = got[:, :ref.shape[1]]
    assert got.shape == ref.shape
    np.testing.assert_allclose(got, ref, rtol=1e-9, atol=1e-300)
    # after 1 s the estimate moved from 15 kg to the truth (20 kg) within 3 sd
    assert abs(got[-1, 6] - 20.0) < 3 * got[-1, 13] < 1.0


def test_estimated_parameter_init_p0_q_set_by_the_host(export_work):
    """init_m_load, P0_m_load, Q_m_load are physical, as in the spec: set by the host,
    the FMU runs what ``fmukf run`` runs on the edited spec."""
    spec = estimating_spec_for(export_work, "ukf")
    fmu = export_fmu(spec, export_work / "estimating-tuned.fmu", fmi_version=2)
    doc = tomlkit.parse(Path(spec).read_text())
    doc["parameters"]["m_load"].update({"init": 18.0, "P0": 9.0, "Q": 0.0})
    edited = export_work / "estimating-tuned.toml"
    edited.write_text(tomlkit.dumps(doc))
    data = read_csv(export_work / "meas.csv")
    ref = reference_of(str(edited), data)
    got = driven_run(fmu, data, {"init_m_load": 18.0, "P0_m_load": 9.0,
                                 "Q_m_load": 0.0})[:, :ref.shape[1]]
    np.testing.assert_allclose(got, ref, rtol=1e-9, atol=1e-300)
    assert not np.allclose(got, reference_of(spec, data), rtol=1e-6)


def test_estimated_fixed_parameter_is_refused_naming_it(tmp_path):
    # a fixed parameter takes a re-initialized plant per value, which the C core lacks
    fmu = build_test_fmu("gain_fixed", 2)
    spec = tmp_path / "fixed.toml"
    assert main(["init", str(fmu), "-o", str(spec), "--sample-time", "0.1", "--integrator",
                 "rk4", "--step", "0.01", "--estimate", "b"], isolate=False) == 0
    with pytest.raises(ExportError, match=r"fixed parameter\(s\) b, which need a "
                                          r"re-initialized plant"), \
            pytest.warns(FmuCapabilityWarning, match="re-initializes"):   # the load says so
        export_fmu(spec, tmp_path / "fixed.fmu")
    assert not (tmp_path / "fixed.fmu").exists()


#: a folder name that a file URI must percent-encode: a space, '%', '#' and a UTF-8 letter


@FMI
def test_the_exported_gate_recovers_a_lost_track_as_fmukf_run_does(export_work, fmi):
    """s measured with noise of sd 0.3 by a filter that assumes R tiny: the gate rejects
    runs of samples; after gate_limit = 5 in a row the output is taken ungated, in the
    exported FMU as in fmukf run (same estimates, so the same samples gated)."""
    import warnings

    doc = tomlkit.parse(Path(spec_for(export_work, "ukf", 1)).read_text())
    doc["filter"]["options"]["gate_limit"] = 5
    spec = export_work / f"gate-recovery-{fmi}.toml"
    spec.write_text(tomlkit.dumps(doc))
    data = {k: np.array(v, copy=True) for k, v in read_csv(export_work / "meas.csv").items()}
    data["s"] += np.random.default_rng(7).normal(0.0, 0.3, data["s"].shape)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        ref = reference_of(str(spec), data)
    assert any("5 samples in a row" in str(w.message) for w in caught)
    drv = Driven(export_fmu(str(spec), export_work / f"gate-recovery-{fmi}.fmu", fmi_version=fmi))
    try:
        got = np.array([drv.step(data, k) for k in range(data["time"].shape[0])])
    finally:
        drv.close()
    np.testing.assert_allclose(got[:, :ref.shape[1]], ref, rtol=1e-9, atol=1e-300)
