"""What configures the exported estimator FMU at instantiate: the parameters a host
sets, its resources/filter.cfg (damaged, malformed, a wrong token), the resource
location it is given, and a plant reading its own resources from an odd folder."""

import shutil
import zipfile
from pathlib import Path

import numpy as np
import pytest
import tomlkit
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave
from fmpy.fmi3 import FMU3Slave
from fmpy.validation import validate_fmu

from conftest import build_test_fmu
from fmukf.cli import main
from fmukf.export import export_fmu
from fmukf.io import read_csv
from export_setup import DT, FMI, Driven, driven_run, reference_of, spec_for


TUNED = {"init_prismatic_s": -0.05, "Q_prismatic_v": 1e-4, "P0_rev_phi": 0.05, "R_s": 4e-4}


@FMI
@pytest.mark.parametrize("algorithm", ["ekf", "ukf-sr"])
def test_parameters_set_by_the_host_act_as_the_edited_spec(export_work, algorithm, fmi):
    """init / Q / P0 / R are FMI parameters: set before initialization, the FMU computes
    what ``fmukf run`` computes on the spec with those values."""
    fmu = export_fmu(spec_for(export_work, algorithm, 1), export_work / f"tuned-{algorithm}-{fmi}.fmu",
                     fmi_version=fmi)
    md = read_model_description(str(fmu))
    names = {v.name: v for v in md.modelVariables}
    assert names["R_s"].causality == "parameter" and names["R_s"].variability == "fixed"
    assert names["Q_prismatic_v"].description.endswith("prismatic.v")
    doc = tomlkit.parse(Path(spec_for(export_work, algorithm, 1)).read_text())
    doc["states"]["prismatic.s"]["init"] = TUNED["init_prismatic_s"]
    doc["states"]["prismatic.v"]["Q"] = TUNED["Q_prismatic_v"]
    doc["states"]["rev.phi"]["P0"] = TUNED["P0_rev_phi"]
    doc["outputs"]["s"]["R"] = TUNED["R_s"]
    edited = export_work / f"tuned-{algorithm}-{fmi}.toml"
    edited.write_text(tomlkit.dumps(doc))
    data = read_csv(export_work / "meas.csv")
    ref = reference_of(str(edited), data)
    got = driven_run(fmu, data, TUNED)[:, :ref.shape[1]]
    np.testing.assert_allclose(got, ref, rtol=1e-9, atol=1e-300)
    untuned = reference_of(spec_for(export_work, algorithm, 1), data)
    assert not np.allclose(got, untuned, rtol=1e-6)   # the parameters did change the filter


@FMI
def test_a_non_positive_variance_parameter_is_an_fmi_error(export_work, capfd, fmi):
    from fmpy.fmi1 import FMICallException

    fmu = export_fmu(spec_for(export_work, "ekf", 1), export_work / f"bad-parameter{fmi}.fmu", fmi_version=fmi)
    with pytest.raises(FMICallException, match=f"fmi{fmi}ExitInitializationMode"):
        Driven(fmu, {"R_s": -1.0})
    vr = read_model_description(str(fmu)).modelVariables
    ref = next(v.valueReference for v in vr if v.name == "R_s")
    assert (f"parameter R[0] (value reference {ref}) = -1: must be a positive number"
            in capfd.readouterr().out)


def test_isolated_spec_exports(export_work):
    doc = tomlkit.parse((export_work / "base2.toml").read_text())
    doc["fmu"]["isolate"] = True
    (export_work / "isolated.toml").write_text(tomlkit.dumps(doc))
    assert validate_fmu(str(export_fmu(export_work / "isolated.toml", export_work / "isolated.fmu"))) == []


@FMI
def test_a_damaged_filter_cfg_fails_instantiate_with_a_message(export_work, capfd, fmi):
    fmu = export_fmu(spec_for(export_work, "ukf", 1), export_work / f"damaged{fmi}.fmu", fmi_version=fmi)
    with zipfile.ZipFile(fmu) as src, zipfile.ZipFile(export_work / f"no-Qs{fmi}.fmu", "w") as dst:
        for item in src.infolist():
            data = src.read(item)
            if item.filename == "resources/filter.cfg":
                data = b"".join(line for line in data.splitlines(keepends=True)
                                if not line.startswith(b"Qs "))
            dst.writestr(item, data)
    with pytest.raises(Exception, match="Failed to instantiate"):
        Driven(export_work / f"no-Qs{fmi}.fmu")
    assert "item Qs is missing (needs 36 numbers)" in capfd.readouterr().out


def _damaged(export_work, name: str, edit) -> Path:
    """The UKF FMU (FMI 2) with filter.cfg's lines replaced by edit(lines)."""
    fmu = export_fmu(spec_for(export_work, "ukf", 1), export_work / "damage-base.fmu")
    out = export_work / f"{name}.fmu"
    with zipfile.ZipFile(fmu) as src, zipfile.ZipFile(out, "w") as dst:
        for item in src.infolist():
            data = src.read(item)
            if item.filename == "resources/filter.cfg":
                data = b"".join(edit(data.splitlines(keepends=True)))
            dst.writestr(item, data)
    return out


def _with(lines, key: bytes, new: bytes):
    return [new if line.startswith(key + b" ") else line for line in lines]


def test_a_filter_cfg_line_of_any_length_is_read_whole(export_work):
    """Q's line padded past 2 MiB (a large filter's matrices make such lines): read whole,
    the same outputs as the FMU as exported."""
    data = read_csv(export_work / "meas.csv")
    padded = _damaged(export_work, "padded", lambda ls: [
        line.replace(b" ", b" " * (1 << 21), 1) if line.startswith(b"Q ") else line for line in ls])
    outs = []
    for fmu in (export_work / "damage-base.fmu", padded):
        drv = Driven(fmu)
        try:
            outs.append(drv.run(data, range(5)))
        finally:
            drv.close()
    assert np.array_equal(outs[0], outs[1], equal_nan=True)


@pytest.mark.parametrize("name, edit, message", [
    # a second, shorter Q after the full one: it would replace the array the count was read for
    ("twice", lambda ls: ls + [b"Q 1 2\n"], ": item Q is given twice"),
    ("huge-nx", lambda ls: _with(ls, b"nx", b"nx 100000\n"), "item nx is 100000 (must be 1 to 10000)"),
    ("negative-ny", lambda ls: _with(ls, b"ny", b"ny -1\n"), "item ny is -1 (must be 0 to 10000)"),
    ("nan-nu", lambda ls: _with(ls, b"nu", b"nu nan\n"), "item nu holds a number that is not a whole"),
    ("negative-ref", lambda ls: _with(ls, b"u_vr", b"u_vr -1\n"), "item u_vr holds a number"),
])
def test_a_malformed_filter_cfg_fails_instantiate_naming_the_line_or_item(export_work, capfd, name,
                                                                            edit, message):
    with pytest.raises(Exception, match="Failed to instantiate"):
        Driven(_damaged(export_work, name, edit))
    assert message in capfd.readouterr().out


@FMI
def test_a_wrong_instantiation_token_fails_instantiate_with_a_message(export_work, capfd, fmi):
    fmu = export_fmu(spec_for(export_work, "ekf", 1), export_work / f"token{fmi}.fmu", fmi_version=fmi)
    md = read_model_description(str(fmu))
    where = extract(str(fmu))
    cls = FMU3Slave if fmi == 3 else FMU2Slave
    slave = cls(guid="{00000000-0000-0000-0000-000000000000}", unzipDirectory=where,
                modelIdentifier=md.coSimulation.modelIdentifier, instanceName="estimator")
    with pytest.raises(Exception, match="Failed to instantiate"):
        slave.instantiate()
    shutil.rmtree(where, ignore_errors=True)
    assert (f"instantiate: the token {{00000000-0000-0000-0000-000000000000}} is not this "
            f"FMU's ({md.guid}, in its modelDescription.xml)") in capfd.readouterr().out


def _estimator_slave(fmu: Path, folder: Path):
    """The exported FMI 2 FMU ``fmu`` extracted into ``folder``: its ``FMU2Slave`` (library
    loaded, not instantiated) and the folder."""
    md = read_model_description(str(fmu))
    where = Path(extract(str(fmu), unzipdir=str(folder)))
    return FMU2Slave(guid=md.guid, unzipDirectory=str(where),
                     modelIdentifier=md.coSimulation.modelIdentifier,
                     instanceName="estimator"), where


def _instantiate_at(slave, location: str):
    """``fmi2Instantiate`` of ``slave`` as Co-Simulation with ``location`` as its
    fmuResourceLocation: the component, or None."""
    from ctypes import byref

    from fmpy.fmi2 import defaultCallbacks, fmi2CoSimulation, fmi2False

    return slave.fmi2Instantiate(b"estimator", fmi2CoSimulation, slave.guid.encode(),
                                 location.encode(), byref(defaultCallbacks), fmi2False,
                                 fmi2False)


def test_fmi2_resource_location_takes_local_file_uris_and_refuses_others(export_work, tmp_path, capfd):
    """fmuResourceLocation is a URI (FMI 2.0 section 2.1.5): file:///path, file:/path and
    file://localhost/path, percent escapes decoded (the folder's name holds a space, %20),
    instantiate; another host, another scheme, a relative path, a query or a bad escape fail
    instantiate with a message naming the URI (not a misread folder); a plain path (no
    scheme) is taken as a path."""
    from urllib.parse import quote

    fmu = export_fmu(spec_for(export_work, "ekf", 1), export_work / "crane_ekf2.fmu")
    slave, where = _estimator_slave(fmu, tmp_path / "un zipped")
    path = quote(str(where / "resources"))
    assert "%20" in path

    try:
        for location in ((where / "resources").as_uri(), "file:" + path,
                         "file://localhost" + path, "FILE://LocalHost" + path + "/",
                         str(where / "resources")):
            component = _instantiate_at(slave, location)
            assert component is not None, (location, capfd.readouterr().out)
            slave.fmi2FreeInstance(component)
        refused = {
            "file://somehost" + path: "names the host somehost: only local file URIs",
            "http://example.org" + path: "is a http: URI: only local file URIs",
            "file:resources": "is not a local file URI of an absolute path",
            "file://" + path + "?x=1": "is not a local file URI of an absolute path",
            "file://" + path.replace("%20", "%2x"): "holds %2x, which is not a percent escape",
        }
        for location, message in refused.items():
            assert _instantiate_at(slave, location) is None, location
            out = capfd.readouterr().out
            assert f"instantiate: the resource location {location} {message}" in out, out
            assert "cannot open" not in out
    finally:
        slave.freeLibrary()
        shutil.rmtree(where, ignore_errors=True)


def test_fmi2_resource_location_edge_cases_fail_instantiate_saying_why(export_work, tmp_path, capfd):
    """The edges of the URI parse: an escape cut off at the end ('%', '%4'), '%' before a
    non-hex digit, %00 (an embedded NUL), 'file:' alone and 'file://' with an empty path fail
    instantiate with the reason; a location far longer than the 4095 characters a folder may
    take (and than one log message) is named abbreviated, so the reason stays in the message."""
    fmu = export_fmu(spec_for(export_work, "ekf", 1), export_work / "crane_ekf2.fmu")
    slave, where = _estimator_slave(fmu, tmp_path / "unzipped")

    base = (where / "resources").as_uri()
    long = "file:///" + "a" * 5000
    try:
        refused = {
            base + "%": f"the resource location {base}% holds %, which is not a percent escape",
            base + "%4": f"the resource location {base}%4 holds %4, which is not a percent escape",
            base + "%g0": "holds %g0, which is not a percent escape of a character",
            base + "%00x": "holds %00, which is not a percent escape of a character (%XX, XX "
                           "hexadecimal, not 00)",
            "file:": "the resource location file: is not a local file URI of an absolute path",
            "file://": "the resource location file:// is not a local file URI of an absolute path",
            long: f"the resource location {long[:256]}... (5008 characters) is longer than 4095 "
                  "characters",
            "http://" + "h" * 5000: "(5007 characters) is a http: URI: only local file URIs",
            "file://" + "h" * 5000 + "/x": "(5009 characters) names the host " + "h" * 64,
        }
        for location, message in refused.items():
            assert _instantiate_at(slave, location) is None, location[:100]
            out = capfd.readouterr().out
            assert "instantiate: " in out and message in out, (message, out[:2000])
    finally:
        slave.freeLibrary()


def test_a_message_naming_a_long_folder_keeps_its_reason(export_work, tmp_path, capfd):
    """Under a folder whose path fills more than a log line of 1024 bytes, a message that
    names the file first still says what is wrong: an item given twice in filter.cfg, and
    a filter.cfg missing (why it cannot be opened)."""
    fmu = export_fmu(spec_for(export_work, "ekf", 1), export_work / "crane_ekf2.fmu")
    slave, where = _estimator_slave(fmu, tmp_path.joinpath(*["d" * 200] * 6))
    cfg = where / "resources" / "filter.cfg"
    lines = cfg.read_text().splitlines()
    first = next(line for line in lines if line.strip() and not line.startswith("#"))
    cfg.write_text("\n".join([*lines, first]) + "\n")
    try:
        with pytest.raises(Exception, match="Failed to instantiate"):
            slave.instantiate()
        assert (f"{cfg}: line {len(lines) + 1}: item {first.split()[0]} is given twice"
                in capfd.readouterr().out)
        cfg.unlink()
        with pytest.raises(Exception, match="Failed to instantiate"):
            slave.instantiate()
        assert f"cannot open {cfg}: No such file or directory" in capfd.readouterr().out
    finally:
        slave.freeLibrary()


def test_fmi3_resource_path_is_a_path_not_decoded(export_work, tmp_path):
    """FMI 3 passes resourcePath as a file path: a folder whose name holds '%20' is that
    folder, not one with a space."""
    fmu = export_fmu(spec_for(export_work, "ekf", 1), export_work / "crane_ekf-fmi3-literal.fmu", fmi_version=3)
    md = read_model_description(str(fmu))
    where = extract(str(fmu), unzipdir=str(tmp_path / "un%20zipped"))
    slave = FMU3Slave(guid=md.guid, unzipDirectory=where,
                      modelIdentifier=md.coSimulation.modelIdentifier, instanceName="estimator")
    slave.instantiate()
    slave.freeInstance()
    assert not (tmp_path / "un zipped").exists()


ODD_NAME = "odd 50% #\u00e9"


@pytest.fixture(scope="module", params=[2, 3], ids=["plant2", "plant3"])
def resources_plant(request, tmp_path_factory):
    """The plant ``reads_resources`` (its gain k = 3 read at instantiate from
    resources/gain.txt) extracted under a folder named ODD_NAME, a spec over that folder
    (folder.toml) and one over the .fmu (fmu.toml, which export needs), and 1 s of its
    simulated y, both made by fmukf loading the plant from the odd folder."""
    d = tmp_path_factory.mktemp("resources") / ODD_NAME
    d.mkdir()
    fmu = Path(shutil.copy(build_test_fmu("reads_resources", request.param), d / "plant.fmu"))
    with zipfile.ZipFile(fmu) as zf:
        zf.extractall(d / "plant")
    assert main(["simulate", str(d / "plant"), "--stop", "1", "--sample-time", str(DT),
                 "--input", "u=prbs(amplitude=1, period=0.2, seed=2, order=5)",
                 "--noise", "y=0.01", "--seed", "4", "-o", str(d / "meas.csv")],
                isolate=False) == 0
    assert main(["init", str(d / "plant"), "-o", str(d / "folder.toml"), "--sample-time",
                 str(DT), "--integrator", "rk4", "--step", "0.005"], isolate=False) == 0
    doc = tomlkit.parse((d / "folder.toml").read_text())
    doc["states"]["x"]["init"] = 0.5   # a wrong initial guess the filter corrects
    (d / "folder.toml").write_text(tomlkit.dumps(doc))
    doc["fmu"]["path"] = "plant.fmu"
    (d / "fmu.toml").write_text(tomlkit.dumps(doc))
    return d


def test_fmukf_loads_a_plant_reading_its_resources_from_an_odd_folder(resources_plant):
    """FMPy hands the plant its resource folder (FMI 2: the percent-encoded file URI it
    builds; FMI 3: the path): one RK4 step of x' = -a x + k u from x = 0 with u = 1 over
    h = 0.1 s is k (1 - e^(-a h)) / a with the gain k = 3 the plant read from its file."""
    from fmukf.models.fmu_factory import load_fmu_model

    folder = resources_plant / "plant"
    assert "%20" in folder.as_uri() and "%25" in folder.as_uri()
    model = load_fmu_model(folder, integrator="rk4", step=0.1)
    try:
        x1 = model.propagate(np.array([0.0]), np.array([1.0]), 0.0, 0.1)
    finally:
        model.close()
    np.testing.assert_allclose(x1, [3.0 * (1.0 - np.exp(-0.1))], rtol=1e-5)


@FMI
def test_exported_fmu_nests_a_plant_reading_its_resources_from_an_odd_folder(
        resources_plant, tmp_path, fmi):
    """The exported estimator, extracted under a folder whose name a URI must
    percent-encode, instantiates its plant with a resource location that names that folder
    (FMI 2 plant: file URI, percent-encoded; FMI 3: the path), so the plant finds its gain
    table; its outputs equal ``fmukf run`` on the same spec and data (the plant loaded by
    fmukf from an odd folder as well)."""
    d = resources_plant
    fmu = export_fmu(d / "fmu.toml", tmp_path / "estimator.fmu", fmi_version=fmi)
    data = read_csv(d / "meas.csv")
    out = tmp_path / "run.csv"
    assert main(["run", str(d / "folder.toml"), str(d / "meas.csv"), "-o", str(out)],
                isolate=False) == 0
    table = read_csv(out)
    ref = np.column_stack([table[c] for c in ("x", "x:sd", "y", "y:sd", "nis")])
    ref[:, -1] = np.nan_to_num(ref[:, -1], nan=0.0)   # the FMU's nis: 0 without an update
    drv = Driven(str(fmu), unzipdir=tmp_path / ODD_NAME / "estimator")
    try:
        vr = drv.vr
        got = []
        for k in range(data["time"].shape[0]):
            drv.set([vr["u"], vr["m_y"]], [data["u"][k], data["y"][k]])
            drv.do_step(float(data["time"][k]), DT)
            got.append(drv.get([vr[n] for n in drv.outputs]))
    finally:
        drv.close()
    assert drv.outputs == ["x_x", "sd_x", "x_y", "sd_y", "nis", "updated", "xp_x"]
    np.testing.assert_allclose(np.array(got)[:, :5], ref, rtol=1e-9, atol=1e-300)
    # the filter moved the wrong initial guess onto the simulated truth
    assert abs(got[-1][0] - data["x:true"][-1]) < 3 * got[-1][1] < 0.1


@pytest.mark.parametrize("resources_plant", [2], ids=["plant2"], indirect=True)
def test_a_plant_resource_uri_too_long_to_pass_fails_instantiate_with_a_message(
        resources_plant, tmp_path, capfd):
    """A folder whose FMI 2 plant's file URI (each '%' three bytes) would exceed the 4095
    bytes the estimator passes the plant fails instantiate, naming the limit and folder."""
    fmu = export_fmu(resources_plant / "fmu.toml", tmp_path / "estimator.fmu")
    slave, where = _estimator_slave(fmu, tmp_path.joinpath(*["%" * 200] * 7) / "estimator")
    try:
        with pytest.raises(Exception, match="Failed to instantiate"):
            slave.instantiate()
    finally:
        slave.freeLibrary()
    assert ("[ERROR] instantiate: the plant's resource folder needs a file URI longer than "
            f"the 4095 bytes it can be given: {str(where)[:500]}" in capfd.readouterr().out)


@pytest.mark.parametrize("resources_plant", [2], ids=["plant2"], indirect=True)
def test_a_relative_resource_location_gives_the_plant_an_absolute_uri(
        resources_plant, tmp_path, monkeypatch, capfd):
    """A location without a scheme and relative ('resources', as some FMI 2 importers pass)
    is taken from the current folder: the FMI 2 plant gets file:///<cwd>/resources/plant/
    resources (not file://resources/..., a URI naming the host 'resources') and reads its
    gain table there."""
    fmu = export_fmu(resources_plant / "fmu.toml", tmp_path / "estimator.fmu")
    slave, where = _estimator_slave(fmu, tmp_path / ODD_NAME)
    monkeypatch.chdir(where)
    try:
        component = _instantiate_at(slave, "resources")
        assert component is not None, capfd.readouterr().out
        slave.fmi2FreeInstance(component)
    finally:
        slave.freeLibrary()
