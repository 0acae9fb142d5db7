"""What outside FMI importers need of the exported estimator, each checked through FMPy:

* (a) an FMU state set right after instantiation (fmusim's ``--initial-fmu-state-file``
  resume) carries the initialization and the host's parameters with it;
* (b) every output is finite after initialization and on samples with nothing measured
  (OMSimulator refuses NaN reads), ``x_<output>`` = h(x0) and ``sd_<output>`` from P0,
  ``nis`` 0 with ``updated`` saying how many measurements the update used;
* (c) the ModelStructure's InitialUnknowns declare the parameters they follow;
* (d) the FMI 2 binary exports every FMI 2 function (fmuloader resolves them all), the
  Model Exchange ones answering fmi2Error;
* (e) ``xp_<state>``: the posterior predicted to the end of the communication step, the
  filter's prior there;
* a plant with events exports; one whose FMU state does not work is refused naming the
  attribute or variables that make it one with events and the FMU-state attribute.
"""

import ctypes
import re
import shutil
import zipfile
from pathlib import Path

import numpy as np
import pytest
from fmpy import extract, read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import FMU2Slave
from fmpy.fmi3 import FMU3Slave
from fmpy.validation import validate_fmu

from conftest import build_test_fmu, replace_in_description
from fmukf.cli import main
from fmukf.estimator import Estimator
from fmukf.export import ExportError, export_fmu
from fmukf.io import read_csv
from export_setup import DT, Driven, spec_for

FMI = pytest.mark.parametrize("fmi", [2, 3], ids=["fmi2", "fmi3"])
TUNED = {"init_prismatic_s": -0.05, "Q_prismatic_v": 4e-4, "P0_rev_phi": 0.02, "R_s": 1e-4}


def _bare(fmu: Path):
    """An instance of the exported ``fmu`` in FMPy, instantiated only (no initialization)."""
    md = read_model_description(str(fmu))
    fmi3 = md.fmiVersion.startswith("3")
    slave = (FMU3Slave if fmi3 else FMU2Slave)(
        guid=md.guid, unzipDirectory=extract(str(fmu)),
        modelIdentifier=md.coSimulation.modelIdentifier, instanceName="resumed")
    slave.instantiate()
    return slave, md, fmi3


def _states(slave, fmi3):
    """(set, deserialize) of the FMU state."""
    if fmi3:
        return slave.setFMUState, slave.deserializeFMUState
    return slave.setFMUstate, slave.deSerializeFMUstate


# ---- (a) -------------------------------------------------------------------------------

@FMI
def test_a_state_set_right_after_instantiation_resumes_as_the_saved_instance(export_work, fmi):
    """Save the state of an initialized instance (with parameters the host set) at 0.5 s,
    serialize it; a second instance, only instantiated, takes it (no initialization of its
    own) and steps on: every output equals the first instance's, bit for bit."""
    fmu = export_fmu(spec_for(export_work, "ukf", 1, plant=fmi), export_work / f"resume{fmi}.fmu",
                     fmi_version=fmi)
    data = read_csv(export_work / "meas.csv")
    n = data["time"].shape[0]
    first = Driven(fmu, TUNED)
    get_state, _, free_state, serialize, _ = first.state_calls()
    slave, md, fmi3 = _bare(fmu)
    vr = {v.name: v.valueReference for v in md.modelVariables}
    outs = [vr[o] for o in first.outputs]
    set_, get = (slave.setFloat64, slave.getFloat64) if fmi3 else (slave.setReal, slave.getReal)
    set_state, deserialize = _states(slave, fmi3)
    try:
        first.run(data, range(50))
        saved = get_state()
        blob = bytes(serialize(saved))
        free_state(saved)
        expected = first.run(data, range(50, n))
        state = deserialize(blob)
        set_state(state)
        resumed = []
        for k in range(50, n):
            set_([vr["u"], vr["m_s"], vr["m_phi"]], [data["u"][k], data["s"][k], data["phi"][k]])
            slave.doStep(float(data["time"][k]), DT)
            resumed.append(get(outs))
        (slave.freeFMUState if fmi3 else slave.freeFMUstate)(state)
    finally:
        first.close()
        slave.terminate()
        slave.freeInstance()
        shutil.rmtree(slave.unzipDirectory, ignore_errors=True)
    assert np.array_equal(np.array(resumed), expected)
    untuned = Driven(fmu)
    try:   # the host's parameters came with the state: without them the run differs
        untuned.run(data, range(50))
        assert not np.allclose(untuned.run(data, range(50, n)), expected, rtol=1e-6)
    finally:
        untuned.close()


@FMI
def test_a_state_of_an_instance_not_initialized_takes_an_initialized_one_back(export_work, fmi):
    """The state saved right after instantiation, set into an initialized instance: it is
    back before initialization (doStep refused), and initializes and runs as a fresh one."""
    fmu = export_fmu(spec_for(export_work, "ekf", 1, plant=fmi), export_work / f"unresume{fmi}.fmu",
                     fmi_version=fmi)
    data = read_csv(export_work / "meas.csv")
    fresh = Driven(fmu)
    try:
        expected = fresh.run(data, range(20))
    finally:
        fresh.close()
    slave, md, fmi3 = _bare(fmu)
    drv = Driven(fmu)
    try:
        _, set_state, free_state, _, deserialize = drv.state_calls()
        blank = (slave.getFMUState if fmi3 else slave.getFMUstate)()
        blob = bytes((slave.serializeFMUState if fmi3 else slave.serializeFMUstate)(blank))
        drv.run(data, range(10))
        state = deserialize(blob)
        set_state(state)
        free_state(state)
        with pytest.raises(FMICallException):
            drv.do_step(0.0, DT)
        drv.initialize()
        again = drv.run(data, range(20))
    finally:
        drv.close()
        slave.freeInstance()
        shutil.rmtree(slave.unzipDirectory, ignore_errors=True)
    assert np.array_equal(again, expected)


# ---- (b) -------------------------------------------------------------------------------

def _initial_outputs(spec):
    """h(x0) and sqrt(diag(H P0 H^T)) at the start, by fmukf's Python model of the plant."""
    est = Estimator.from_spec(spec)
    try:
        u0 = np.zeros(est.model.nu)
        y0, H = est.model.output_jacobian(np.asarray(est.x0), u0, 0.0)
        y0 = np.asarray(est.model.output(np.asarray(est.x0), u0, 0.0))
        H = np.asarray(H)
        P0 = np.asarray(est.P0, dtype=float)
        P0 = np.diag(P0) if P0.ndim == 1 else P0
        sd = np.sqrt(np.einsum("ij,jk,ik->i", H, P0, H))
        return y0, sd, list(est.output_names)
    finally:
        est.model.close()


@FMI
@pytest.mark.parametrize("algorithm", ["ekf", "ukf-sr"])
def test_every_output_is_finite_after_initialization_and_without_measurements(export_work, fmi,
                                                                               algorithm):
    spec = spec_for(export_work, algorithm, 1, plant=fmi)
    fmu = export_fmu(spec, export_work / f"finite-{algorithm}{fmi}.fmu", fmi_version=fmi)
    y0, sd0, names = _initial_outputs(spec)
    data = read_csv(export_work / "meas.csv")
    drv = Driven(fmu)
    vr = drv.vr
    md = drv.md
    try:
        after_init = drv.get([vr[n] for n in drv.outputs])
        # nothing measured, then one output, then both
        rows = []
        for m_s, m_phi in ((np.nan, np.nan), (data["s"][1], np.nan),
                           (data["s"][2], data["phi"][2])):
            k = len(rows)
            drv.set([vr["u"], vr["m_s"], vr["m_phi"]], [data["u"][k], m_s, m_phi])
            drv.do_step(float(data["time"][k]), DT)
            rows.append(dict(zip(drv.outputs, drv.get([vr[n] for n in drv.outputs]))))
    finally:
        drv.close()
    assert np.isfinite(after_init).all(), dict(zip(drv.outputs, after_init))
    got = dict(zip(drv.outputs, after_init))
    np.testing.assert_allclose([got["x_" + n] for n in names], y0, rtol=1e-9)
    np.testing.assert_allclose([got["sd_" + n] for n in names], sd0, rtol=1e-9)
    assert (got["nis"], got["updated"]) == (0.0, 0.0)
    for row in rows:
        assert np.isfinite(list(row.values())).all(), row
    assert [r["updated"] for r in rows] == [0.0, 1.0, 2.0]
    assert rows[0]["nis"] == 0.0 and rows[1]["nis"] > 0.0 and rows[2]["nis"] > 0.0
    updated = next(v for v in md.modelVariables if v.name == "updated")
    assert updated.causality == "output" and "0: none" in updated.description


@FMI
def test_outputs_are_finite_in_initialization_mode(export_work, fmi):
    """Between entering and leaving initialization (where FMI lets a host read outputs) the
    outputs are those of the spec's initial estimate, finite."""
    fmu = export_fmu(spec_for(export_work, "ekf", 1, plant=fmi), export_work / f"initmode{fmi}.fmu",
                     fmi_version=fmi)
    slave, md, fmi3 = _bare(fmu)
    outs = [v.valueReference for v in md.modelVariables if v.causality == "output"]
    try:
        if fmi3:
            slave.enterInitializationMode(startTime=0.0)
        else:
            slave.setupExperiment(startTime=0.0)
            slave.enterInitializationMode()
        get = slave.getFloat64 if fmi3 else slave.getReal
        during = np.array(get(outs))
        slave.exitInitializationMode()
        after = np.array(get(outs))
    finally:
        slave.terminate()
        slave.freeInstance()
        shutil.rmtree(slave.unzipDirectory, ignore_errors=True)
    assert np.isfinite(during).all()
    assert np.array_equal(during, after)   # no parameter set: the same estimate


# ---- (c) -------------------------------------------------------------------------------

@FMI
def test_initial_unknowns_declare_the_parameters_they_follow(export_work, fmi):
    """x and xp of a state follow its init, its sd its P0, an output and its sd every init
    (and P0), nis and updated none; and setting a parameter moves exactly those."""
    fmu = export_fmu(spec_for(export_work, "ekf", 1, plant=fmi), export_work / f"deps{fmi}.fmu", fmi_version=fmi)
    assert validate_fmu(str(fmu)) == []
    md = read_model_description(str(fmu))
    deps = {u.variable.name: sorted(d.name for d in u.dependencies or [])
            for u in md.initialUnknowns}
    states = [v.name[len("init_"):] for v in md.modelVariables if v.name.startswith("init_")]
    inits = sorted("init_" + s for s in states)
    p0s = sorted("P0_" + s for s in states)
    assert deps["x_prismatic_s"] == ["init_prismatic_s"]
    assert deps["xp_rev_phi"] == ["init_rev_phi"]
    assert deps["sd_prismatic_s"] == ["P0_prismatic_s"]
    assert deps["x_s"] == inits
    assert deps["sd_phi"] == sorted(inits + p0s)
    assert deps["nis"] == [] and deps["updated"] == []
    assert all(u.dependencies == [] or u.dependencies is None for u in md.outputs)
    base = Driven(fmu)
    moved = Driven(fmu, {"init_prismatic_s": 0.3, "P0_prismatic_s": 0.04})
    try:
        a = dict(zip(base.outputs, base.get([base.vr[n] for n in base.outputs])))
        b = dict(zip(moved.outputs, moved.get([moved.vr[n] for n in moved.outputs])))
    finally:
        base.close()
        moved.close()
    assert (b["x_prismatic_s"], b["xp_prismatic_s"]) == (0.3, 0.3)
    assert b["sd_prismatic_s"] == pytest.approx(0.2, rel=1e-15)
    changed = sorted(n for n in a if a[n] != b[n])
    follows = sorted(n for n, d in deps.items() if {"init_prismatic_s", "P0_prismatic_s"} & set(d))
    assert changed and set(changed) <= set(follows), (changed, follows)


# ---- (d) -------------------------------------------------------------------------------

def _declared_functions(fmi: int) -> list[str]:
    """Every function of FMI ``fmi``'s standard headers (the ``...TYPE`` typedefs)."""
    import fmpy

    header = Path(fmpy.__file__).parent / "c-code" / f"fmi{fmi}FunctionTypes.h"
    return sorted(set(re.findall(rf"\b(fmi{fmi}\w+)TYPE\b", header.read_text())))


@FMI
def test_the_binary_exports_every_fmi_function_model_exchange_ones_answer_error(export_work, fmi,
                                                                               capfd):
    """fmuloader (and any loader that resolves the whole API) finds each function of the
    standard's headers; the Model Exchange ones answer an error naming themselves."""
    import fmpy

    fmu = export_fmu(spec_for(export_work, "ekf", 1, plant=fmi), export_work / f"api{fmi}.fmu", fmi_version=fmi)
    folder = fmpy.platform if fmi == 2 else fmpy.platform_tuple
    with zipfile.ZipFile(fmu) as zf:
        binary = export_work / f"api{fmi}.so"
        binary.write_bytes(zf.read(f"binaries/{folder}/api{fmi}.so"))
    lib = ctypes.CDLL(str(binary))
    names = _declared_functions(fmi)
    assert len(names) > (40 if fmi == 2 else 70)
    missing = [n for n in names if not hasattr(lib, n)]
    assert missing == []
    drv = Driven(fmu)
    try:
        component = drv.slave.component
        me = (["fmi2EnterEventMode", "fmi2EnterContinuousTimeMode"] if fmi == 2
              else ["fmi3EnterEventMode", "fmi3EnterContinuousTimeMode"])
        for name in me:
            fn = getattr(drv.slave.dll, name)
            fn.argtypes, fn.restype = [ctypes.c_void_p], ctypes.c_int
            assert fn(component) == 3   # fmi2Error / fmi3Error
            assert name in capfd.readouterr().out
        time_fn = getattr(drv.slave.dll, f"fmi{fmi}SetTime")
        time_fn.argtypes, time_fn.restype = [ctypes.c_void_p, ctypes.c_double], ctypes.c_int
        assert time_fn(component, 0.0) == 3
        # the instance still steps after them
        drv.run(read_csv(export_work / "meas.csv"), range(3))
    finally:
        drv.close()


# ---- (e) -------------------------------------------------------------------------------

def _priors(spec, data):
    """The filter's prior at t_{k+1} from the posterior at t_k (input u_k held), per row k,
    by fmukf's own filter (``Estimator.new_filter``: predict, update)."""
    est = Estimator.from_spec(spec)
    try:
        f = est.new_filter(t0=float(data["time"][0]))
        t = data["time"]
        u = np.column_stack([data[n] for n in est.model.input_names])
        y = np.column_stack([data[n] for n in est.output_names])
        f.update(y[0], u[0], float(t[0]))
        priors = []
        for k in range(1, t.shape[0]):
            priors.append(np.array(f.predict(u[k - 1], float(t[k - 1]), float(t[k])).mean))
            f.update(y[k], u[k], float(t[k]))
        return np.array(priors), list(est.state_names)
    finally:
        est.model.close()


@FMI
@pytest.mark.parametrize("algorithm", ["ekf", "ekf-sr", "ukf", "ukf-sr"])
def test_xp_is_the_filter_prior_at_the_end_of_the_step(export_work, algorithm, fmi):
    """After doStep(t_k, T), xp_<state> is the prior at t_k + T, which the next sample
    starts from: equal to fmukf's Python filter's predict to 1e-9 relative."""
    spec = spec_for(export_work, algorithm, 1, plant=fmi)
    fmu = export_fmu(spec, export_work / f"xp-{algorithm}{fmi}.fmu", fmi_version=fmi)
    data = read_csv(export_work / "meas.csv")
    priors, states = _priors(spec, data)
    drv = Driven(fmu)
    try:
        xp_refs = [drv.vr["xp_" + re.sub(r"[^A-Za-z0-9_]", "_", s)] for s in states]
        x_refs = [drv.vr["x_" + re.sub(r"[^A-Za-z0-9_]", "_", s)] for s in states]
        got, post = [], []
        for k in range(data["time"].shape[0] - 1):
            drv.step(data, k)
            got.append(drv.get(xp_refs))
            post.append(drv.get(x_refs))
    finally:
        drv.close()
    got = np.array(got)
    np.testing.assert_allclose(got, priors, rtol=1e-9, atol=1e-12)
    assert not np.allclose(got, np.array(post), rtol=1e-6)   # a prediction, not the posterior


def test_xp_inside_a_filter_period_predicts_to_the_end_of_the_step(export_work):
    """Communication steps of half a filter period (sample_factor 2): after the sample at
    t_k, xp is the prediction to t_k + T/2; after the step without a sample, to t_k + T,
    the next sample's prior; a doStep of length 0 at the next sample does no sample and
    leaves it as it was."""
    spec = spec_for(export_work, "ekf", 2)
    fmu = export_fmu(spec, export_work / "xp-half.fmu")
    data = read_csv(export_work / "meas.csv")
    est = Estimator.from_spec(spec)
    try:
        f = est.new_filter(t0=0.0)
        y = np.column_stack([data[n] for n in est.output_names])
        f.update(y[0], [data["u"][0]], 0.0)
        posterior = np.array(f.mean)
        full = np.array(f.predict([data["u"][0]], 0.0, 2 * DT).mean)
    finally:
        est.model.close()
    drv = Driven(fmu)
    try:
        names = [v.name for v in drv.md.modelVariables if v.name.startswith("xp_")]
        refs = [drv.vr[n] for n in names]
        drv.step(data, 0)
        half = drv.get(refs)
        drv.step(data, 1)
        whole = drv.get(refs)
        drv.do_step(2 * DT, 0.0)
        at_sample = drv.get(refs)
    finally:
        drv.close()
    np.testing.assert_allclose(whole, full, rtol=1e-9, atol=1e-12)
    assert not np.allclose(half, whole, rtol=1e-6) and not np.allclose(half, posterior, rtol=1e-6)
    np.testing.assert_array_equal(at_sample, whole)   # a zero step does no sample


# ---- refusals ----------------------------------------------------------------------------

def _without_fmu_state(fmu: Path, folder: Path, fmi: int) -> Path:
    """A copy of ``fmu`` declaring canGetAndSetFMUstate (FMI 3: ...FMUState) "false"."""
    attribute = "canGetAndSetFMUState" if fmi == 3 else "canGetAndSetFMUstate"
    return replace_in_description(fmu, folder / fmu.name, f'{attribute}="true"',
                                  f'{attribute}="false"', count=-1)


@pytest.mark.parametrize("fmi", [2, 3], ids=["fmi2", "fmi3"])
@pytest.mark.parametrize("name, says, not_says", [
    ("thermostat", ['numberOfEventIndicators="1"', "discrete local or output variables heater"],
     ["time event", "CompletedIntegratorStep"]),
    ("completed_step", ["CompletedIntegratorStep", "completed_steps"],
     ["numberOfEventIndicators", "time event"]),
    ("time_event", ["announces a time event"], ["numberOfEventIndicators",
                                                "CompletedIntegratorStep"]),
])
def test_a_plant_with_events_exports_and_without_fmu_state_is_refused_naming_exactly_why(
        tmp_path, name, says, not_says, fmi):
    """The plants the export once refused for their events export; declared without an FMU
    state (which every filter member starts from) they are refused, naming what makes them
    plants with events and the attribute."""
    shutil.copy(build_test_fmu(name, fmi), tmp_path / "plant.fmu")
    assert main(["init", str(tmp_path / "plant.fmu"), "-o", str(tmp_path / "f.toml"),
                 "--integrator", "rk4"], isolate=False) == 0
    assert export_fmu(tmp_path / "f.toml", tmp_path / "events.fmu", fmi_version=fmi).exists()
    (tmp_path / "stateless").mkdir()
    _without_fmu_state(tmp_path / "plant.fmu", tmp_path / "stateless", fmi)
    assert main(["init", str(tmp_path / "stateless" / "plant.fmu"), "-o",
                 str(tmp_path / "g.toml"), "--integrator", "rk4"], isolate=False) == 0
    with pytest.raises(ExportError) as refused, pytest.warns(UserWarning):
        export_fmu(tmp_path / "g.toml", tmp_path / "never.fmu", fmi_version=fmi)
    message = str(refused.value)
    for text in says:
        assert text in message, message
    for text in not_says:
        assert text not in message, message
    if name == "completed_step":
        assert ('needsCompletedIntegratorStep="true"' if fmi == 3
                else 'completedIntegratorStepNotNeeded="true"') in message
    attribute = "canGetAndSetFMUState" if fmi == 3 else "canGetAndSetFMUstate"
    assert f'declares {attribute}="false"' in message
    assert "would export" in message and "(event indicators, time events" not in message
    assert not (tmp_path / "never.fmu").exists()
