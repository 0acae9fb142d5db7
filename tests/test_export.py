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
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave
from fmpy.fmi3 import FMU3Slave
from fmpy.validation import validate_fmu

from conftest import build_test_fmu, fmi2_status_table
from fmukf.cli import main
from fmukf.estimator import Estimator
from fmukf.export import ExportError, export_fmu
from fmukf.fmu.probe import FmuCapabilityWarning
from fmukf.io import read_csv, write_csv

DT = 0.01
ALGORITHMS = ("ekf", "ekf-sr", "ukf", "ukf-sr")
FMI = pytest.mark.parametrize("fmi", [2, 3], ids=["fmi2", "fmi3"])


def _measurements(d, stop: float, name: str) -> None:
    assert main(["simulate", str(d / "crane.fmu"), "--stop", str(stop), "--sample-time", str(DT),
                 "--input", "u=prbs(amplitude=5, period=0.5, seed=2, order=5)",
                 "--noise", "s=0.005", "--noise", "phi=0.005", "--seed", "3",
                 "-o", str(d / name)], isolate=False) == 0
    data = read_csv(d / name)
    data["phi"][[5, 17]] = np.nan
    data["s"][9] = np.nan
    write_csv(d / name, data)


@pytest.fixture(scope="module")
def work(tmp_path_factory, crane_fmu2, crane_fmu3):
    """crane.fmu (FMI 2) and crane3.fmu (FMI 3), a spec of each (base2.toml, base3.toml),
    1 s of measured s and phi (phi missing in rows 5 and 17, s in row 9)."""
    d = tmp_path_factory.mktemp("export")
    shutil.copy(crane_fmu2, d / "crane.fmu")
    shutil.copy(crane_fmu3, d / "crane3.fmu")
    _measurements(d, 1.0, "meas.csv")
    for plant, fmu in ((2, "crane.fmu"), (3, "crane3.fmu")):
        assert main(["init", str(d / fmu), "-o", str(d / f"base{plant}.toml"), "--sample-time",
                     str(DT), "--integrator", "rk4", "--step", "0.005"], isolate=False) == 0
    return d


def _spec(work, algorithm: str, factor: int, plant: int = 2, **integrator) -> str:
    doc = tomlkit.parse((work / f"base{plant}.toml").read_text())
    doc["filter"]["algorithm"] = algorithm
    doc["filter"]["sample_factor"] = factor
    doc["states"]["prismatic.s"]["init"] = 0.1  # a wrong initial guess the filter corrects
    for k, v in integrator.items():
        doc["integrator"][k] = v
    path = work / f"{algorithm}-{factor}-p{plant}-{'-'.join(map(str, integrator.values()))}.toml"
    path.write_text(tomlkit.dumps(doc))
    return str(path)


class Driven:
    """The exported FMU (FMI 2 or 3) in FMPy, one doStep per data row (the host's clock)."""

    def __init__(self, fmu, parameters=None, unzipdir=None):
        self.md = read_model_description(fmu)
        self.fmi3 = self.md.fmiVersion.startswith("3")
        self.vr = {v.name: v.valueReference for v in self.md.modelVariables}
        self.dir = extract(fmu, unzipdir=None if unzipdir is None else str(unzipdir))
        cls = FMU3Slave if self.fmi3 else FMU2Slave
        self.slave = cls(guid=self.md.guid, unzipDirectory=self.dir,
                         modelIdentifier=self.md.coSimulation.modelIdentifier,
                         instanceName="estimator")
        self.slave.instantiate()
        self.initialize(parameters)
        self.outputs = [v.name for v in self.md.modelVariables if v.causality == "output"]

    def initialize(self, parameters=None):
        s = self.slave
        if self.fmi3:
            s.enterInitializationMode(startTime=0.0)
        else:
            s.setupExperiment(startTime=0.0)
            s.enterInitializationMode()
        for name, value in (parameters or {}).items():
            self.set([self.vr[name]], [value])
        s.exitInitializationMode()

    def set(self, refs, values):
        (self.slave.setFloat64 if self.fmi3 else self.slave.setReal)(refs, values)

    def get(self, refs):
        return np.array((self.slave.getFloat64 if self.fmi3 else self.slave.getReal)(refs))

    def do_step(self, t, h):
        self.slave.doStep(t, h)

    def step(self, data, k):
        vr = self.vr
        self.set([vr["u"], vr["m_s"], vr["m_phi"]], [data["u"][k], data["s"][k], data["phi"][k]])
        self.do_step(float(data["time"][k]), DT)
        return self.get([vr[n] for n in self.outputs])

    def run(self, data, rows):
        return np.array([self.step(data, k) for k in rows])

    def state_calls(self):
        """(get, set, free, serialize, deserialize) of the FMU state."""
        s = self.slave
        if self.fmi3:
            return (s.getFMUState, s.setFMUState, s.freeFMUState, s.serializeFMUState,
                    s.deserializeFMUState)
        return (s.getFMUstate, s.setFMUstate, s.freeFMUstate, s.serializeFMUstate,
                s.deSerializeFMUstate)

    def close(self):
        self.slave.terminate()
        self.slave.freeInstance()
        shutil.rmtree(self.dir, ignore_errors=True)


def _reference(spec, data):
    """Columns of ``fmukf run`` in the order of the exported FMU's first outputs (the
    posterior: x, sd, y, sd y, nis; the FMU's nis is 0 where ``fmukf run``'s is NaN, no
    update), per filter row."""
    est = Estimator.from_spec(spec)
    try:
        table = est.run(data).to_table()
    finally:
        est.model.close()
    states = list(est.state_names)
    outputs = list(est.output_names)
    cols = states + [n + ":sd" for n in states] + outputs + [n + ":sd" for n in outputs] + ["nis"]
    ref = np.column_stack([table[c] for c in cols])
    ref[:, -1] = np.nan_to_num(ref[:, -1], nan=0.0)
    return ref


@pytest.mark.parametrize("plant", [2, 3], ids=["plant2", "plant3"])
@FMI
@pytest.mark.parametrize("factor", [1, 2])
@pytest.mark.parametrize("algorithm", ALGORITHMS)
def test_exported_fmu_equals_fmukf_run(work, algorithm, factor, fmi, plant):
    """Every pairing: an FMI 2 or FMI 3 estimator nesting an FMI 2 or FMI 3 plant."""
    spec = _spec(work, algorithm, factor, plant)
    fmu = export_fmu(spec, work / f"{algorithm}{factor}-{fmi}-{plant}.fmu", fmi_version=fmi)
    data = read_csv(work / "meas.csv")
    ref = _reference(spec, data)
    drv = Driven(fmu)
    try:
        got = np.array([drv.step(data, k) for k in range(data["time"].shape[0])])
    finally:
        drv.close()
    got = got[::factor, :ref.shape[1]]   # the posterior of the last filter sample
    assert got.shape == ref.shape
    np.testing.assert_allclose(got, ref, rtol=1e-9, atol=1e-300)
    # the filter did work: it moved the estimate of the wrong initial guess
    assert abs(got[-1, 0] - 0.1) > 1e-3


@FMI
def test_exported_fmu_validates_and_links_no_python(work, fmi):
    import fmpy

    fmu = export_fmu(_spec(work, "ukf", 1), work / f"crane_ukf{fmi}.fmu", fmi_version=fmi)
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
        binary = work / f"estimator{fmi}.so"
        binary.write_bytes(zf.read(f"binaries/{folder}/crane_ukf{fmi}.so"))
    readelf = shutil.which("readelf")
    if readelf is None:
        pytest.skip("readelf not installed")
    dynamic = subprocess.run([readelf, "-d", str(binary)], capture_output=True, text=True,
                             check=True).stdout
    needed = [line.split("[")[1].rstrip("]") for line in dynamic.splitlines() if "NEEDED" in line]
    assert needed and not any("python" in n for n in needed), needed


@pytest.fixture(scope="module")
def long_data(work):
    """10 s of measurements (the same inputs and missing rows as meas.csv, longer)."""
    _measurements(work, 10.0, "long.csv")
    return read_csv(work / "long.csv")


@FMI
def test_fmu_state_round_trip_is_bit_identical(work, long_data, fmi):
    """Save at t = 5 s, run to 10 s, restore (the state itself and its serialized bytes), run
    again: the same outputs to the bit."""
    fmu = export_fmu(_spec(work, "ekf", 1, plant=fmi), work / f"crane_ekf{fmi}.fmu",
                     fmi_version=fmi)
    data = long_data
    drv = Driven(fmu)
    get_state, set_state, free_state, serialize, deserialize = drv.state_calls()
    try:
        n = data["time"].shape[0]
        half = int(np.searchsorted(data["time"], 5.0 - 1e-9))
        drv.run(data, range(half))
        saved = get_state()
        blob = serialize(saved)
        first = drv.run(data, range(half, n))
        set_state(saved)
        again = drv.run(data, range(half, n))
        restored = deserialize(blob)
        set_state(restored)
        third = drv.run(data, range(half, n))
        free_state(saved)
        free_state(restored)
    finally:
        drv.close()
    assert data["time"][half] == pytest.approx(5.0) and data["time"][-1] == pytest.approx(10.0)
    assert np.array_equal(first, again, equal_nan=True)
    assert np.array_equal(first, third, equal_nan=True)
    assert np.isfinite(first[-1, :-1]).all()


@FMI
def test_a_serialized_state_of_another_size_or_header_is_refused(work, capfd, fmi):
    """Deserialize takes exactly the bytes serialize wrote: a state one double short or
    long, or with a damaged header (not this estimator's version or dimensions), is an FMI
    error with a message; the intact bytes still restore."""
    from fmpy.fmi1 import FMICallException

    fmu = export_fmu(_spec(work, "ekf", 1, plant=fmi), work / f"crane_ekf{fmi}.fmu",
                     fmi_version=fmi)
    data = read_csv(work / "meas.csv")
    drv = Driven(fmu)
    get_state, set_state, free_state, serialize, deserialize = drv.state_calls()
    try:
        first = drv.run(data, range(10))
        saved = get_state()
        blob = bytes(serialize(saved))
        free_state(saved)
        header = np.frombuffer(blob[:40], dtype=np.float64).copy()
        other = header.copy()
        other[2] += 1.0      # a state of an estimator with one more state
        for bad, size in ((blob[:-8], len(blob) - 8), (blob + bytes(8), len(blob) + 8)):
            with pytest.raises(FMICallException):
                deserialize(bad)
            assert (f"a serialized FMU state of this estimator has {len(blob)} bytes, got "
                    f"{size}") in capfd.readouterr().out
        with pytest.raises(FMICallException):
            deserialize(other.tobytes() + blob[40:])
        assert "the serialized FMU state is not one of this estimator" in capfd.readouterr().out
        restored = deserialize(blob)
        set_state(restored)
        free_state(restored)
        again = drv.get([drv.vr[n] for n in drv.outputs])
    finally:
        drv.close()
    assert header[:2].tolist() == [1179473227.0, 3.0]
    np.testing.assert_array_equal(again, first[-1])


def test_a_state_of_an_estimator_of_other_dimensions_is_refused(work, capfd):
    """An FMU state got from one estimator (6 states) set into one that also estimates a
    parameter (7 states): an FMI error naming both, not a read past the smaller state."""
    from fmpy.fmi1 import FMICallException

    small = Driven(export_fmu(_spec(work, "ekf", 1), work / "crane_ekf2.fmu"))
    large = Driven(export_fmu(_estimating_spec(work, "ekf"), work / "estimating-ekf-2.fmu"))
    try:
        state = small.slave.getFMUstate()
        with pytest.raises(FMICallException, match="fmi2SetFMUstate"):
            large.slave.setFMUstate(state)
        small.slave.freeFMUstate(state)
    finally:
        small.close()
        large.close()
    assert ("setting the FMU state: the FMU state is of an estimator with 6 states, 1 inputs "
            "and 2 outputs, this one has 7, 1, 2") in capfd.readouterr().out


@FMI
def test_non_finite_input_or_time_is_an_fmi_error_naming_the_time(work, capfd, fmi):
    """A NaN input (the force) is not carried into silent NaN estimates, an infinite
    measurement neither, a NaN communication time does not loop: each an FMI error."""
    from fmpy.fmi1 import FMICallException

    fmu = export_fmu(_spec(work, "ekf", 1, plant=fmi), work / f"crane_ekf{fmi}.fmu",
                     fmi_version=fmi)
    data = read_csv(work / "meas.csv")
    for values, t, message in (
            ([np.nan, 0.0, 0.0], 0.0, "t = 0: input 0 (value reference 0) is nan: it must be "
                                      "finite"),
            ([0.0, np.inf, 0.0], 0.0, "t = 0: measurement 0 (value reference 1) is inf"),
            ([0.0, 0.0, 0.0], np.nan, "at t = nan with step 0.01: both must be finite")):
        drv = Driven(fmu)
        try:
            drv.run(data, range(3))
            drv.set([drv.vr["u"], drv.vr["m_s"], drv.vr["m_phi"]], values)
            with pytest.raises(FMICallException, match="DoStep"):
                drv.do_step(float(data["time"][3]) if t == 0.0 else t, DT)
        finally:
            drv.close()
        assert message.replace("t = 0:", f"t = {data['time'][3]:.15g}:") in capfd.readouterr().out


def test_fmi2_status_kinds_answer_as_the_standard_says(work, capfd):
    """FMI 2.0 section 4.2.3: fmi2LastSuccessfulTime (fmi2GetRealStatus) is the end of the last
    communication step done, also after a failed one; fmi2Terminated (fmi2GetBooleanStatus) is
    fmi2False, the slave never asks to terminate; fmi2DoStepStatus and fmi2PendingStatus
    concern an asynchronous doStep that returned fmi2Pending, which this synchronous one never
    does, so the slave cannot give them: fmi2Discard, as for a kind a function does not answer
    and for a kind FMI 2 does not define; each fmi2Discard comes with a message."""
    from fmpy.fmi1 import FMICallException
    from fmpy.fmi2 import fmi2LastSuccessfulTime, fmi2Terminated

    OK, DISCARD = 0, 2
    fmu = export_fmu(_spec(work, "ekf", 1), work / "crane_ekf2.fmu")
    data = read_csv(work / "meas.csv")
    drv = Driven(fmu)
    s = drv.slave
    try:
        answers = []
        for rows in (range(0), range(3)):
            drv.run(data, rows)
            answers.append(fmi2_status_table(s))
        end = float(data["time"][2]) + DT      # the end of the third step, t + h
        drv.set([drv.vr["u"]], [np.nan])       # a non-finite input: the next step fails
        with pytest.raises(FMICallException, match="fmi2DoStep"):
            drv.do_step(float(data["time"][3]), DT)
        drv.set([drv.vr["u"]], [0.0])          # a step that jumps over the sample at `end`
        with pytest.raises(FMICallException, match="fmi2DoStep"):
            drv.do_step(end + DT / 2, DT)
        answers.append(fmi2_status_table(s))
    finally:
        drv.close()
    for answer, last in zip(answers, (0.0, end, end)):   # before a step, after 3, after failures
        given = {("fmi2GetRealStatus", fmi2LastSuccessfulTime): (OK, last),
                 ("fmi2GetBooleanStatus", fmi2Terminated): (OK, 0)}   # 0: fmi2False
        for key, got in answer.items():
            assert got == given.get(key, (DISCARD, None)), key
    out = capfd.readouterr().out
    assert ("fmi2GetStatus(fmi2DoStepStatus): fmi2DoStep runs synchronously and never returns "
            "fmi2Pending, so there is no asynchronous step to report on") in out
    assert "fmi2GetStringStatus(fmi2PendingStatus): fmi2DoStep runs synchronously" in out
    assert ("fmi2GetRealStatus(fmi2Terminated): not a status of fmi2GetRealStatus (it answers "
            "fmi2LastSuccessfulTime)") in out
    assert ("fmi2GetIntegerStatus(fmi2LastSuccessfulTime): FMI 2 defines no status for "
            "fmi2GetIntegerStatus") in out
    assert "fmi2GetBooleanStatus: status kind 7 is not one of FMI 2's (0 to 3)" in out


def test_fmi2_instance_keeps_its_own_copy_of_the_callback_functions(work, capfd):
    """fmi2Instantiate's callback struct may be gone after the call (an importer's stack
    variable): the instance logs through its copy, so a message still reaches the logger
    after the importer's struct is zeroed."""
    from ctypes import byref, c_int, memset, sizeof

    from fmpy.fmi2 import defaultCallbacks, fmi2CallbackFunctions, fmi2CoSimulation, fmi2False

    from conftest import fmi2_status

    fmu = export_fmu(_spec(work, "ekf", 1), work / "crane_ekf2.fmu")
    md = read_model_description(str(fmu))
    slave = FMU2Slave(guid=md.guid, unzipDirectory=extract(str(fmu)),
                      modelIdentifier=md.coSimulation.modelIdentifier, instanceName="estimator")
    callbacks = fmi2CallbackFunctions()
    callbacks.logger = defaultCallbacks.logger
    callbacks.allocateMemory = defaultCallbacks.allocateMemory
    callbacks.freeMemory = defaultCallbacks.freeMemory
    try:
        slave.component = slave.fmi2Instantiate(b"estimator", fmi2CoSimulation, md.guid.encode(),
                                                Path(slave.unzipDirectory, "resources").as_uri()
                                                .encode(), byref(callbacks), fmi2False, fmi2False)
        assert slave.component is not None, capfd.readouterr().out
        memset(byref(callbacks), 0, sizeof(callbacks))
        assert fmi2_status(slave, "fmi2GetStatus", 0, c_int)[0] == 2   # fmi2Discard
        slave.fmi2FreeInstance(slave.component)
    finally:
        slave.freeLibrary()
        shutil.rmtree(slave.unzipDirectory, ignore_errors=True)
    assert "fmi2GetStatus(fmi2DoStepStatus): fmi2DoStep runs synchronously" in capfd.readouterr().out


def test_fmi3_do_step_tells_the_last_successful_time_also_after_a_failed_step(work):
    """fmi3DoStep's output arguments (FMI 3 has no fmi2Get*Status): no event handling, no
    termination, no early return, and lastSuccessfulTime = t + h after a step done; after a
    failed step (a non-finite input, a step that jumps over a sample) the end of the last
    step done, not the failed step's t."""
    from ctypes import byref

    from fmpy.fmi1 import FMICallException
    from fmpy.fmi3 import fmi3Boolean, fmi3Float64

    fmu = export_fmu(_spec(work, "ekf", 1, plant=3), work / "crane_ekf3.fmu", fmi_version=3)
    data = read_csv(work / "meas.csv")
    drv = Driven(fmu)
    s = drv.slave
    t = [float(v) for v in data["time"][:4]]

    def failed_step(t, h):
        flags, last = [fmi3Boolean(True) for _ in range(3)], fmi3Float64(-1.0)
        with pytest.raises(FMICallException, match="fmi3DoStep"):
            s.fmi3DoStep(s.component, t, h, fmi3Boolean(True), *map(byref, flags), byref(last))
        return last.value

    try:
        for k in range(3):
            drv.set([drv.vr["u"], drv.vr["m_s"], drv.vr["m_phi"]],
                    [data["u"][k], data["s"][k], data["phi"][k]])
            assert s.doStep(t[k], DT) == (False, False, False, t[k] + DT)
        drv.set([drv.vr["u"]], [np.nan])
        after_nan = failed_step(t[3], 2 * DT)
        drv.set([drv.vr["u"]], [0.0])
        after_jump = failed_step(t[2] + 1.5 * DT, DT)
        time_variable = drv.get([drv.vr["time"]])[0]
    finally:
        drv.close()
    assert after_nan == after_jump == time_variable == t[2] + DT


NULL_SCRIPT = r"""
import json, sys
from ctypes import byref, c_bool, c_double, c_int32, c_size_t, c_uint, c_void_p
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave
from fmpy.fmi3 import FMU3Slave

fmu, fmi = sys.argv[1], int(sys.argv[2])
md = read_model_description(fmu)
slave = (FMU3Slave if fmi == 3 else FMU2Slave)(
    guid=md.guid, unzipDirectory=extract(fmu), instanceName="estimator",
    modelIdentifier=md.coSimulation.modelIdentifier)
slave.instantiate()
raw, c = slave._functions, slave.component   # the library's functions, no status check
vr, v, i, state, size = (c_uint * 1)(0), (c_double * 1)(), (c_int32 * 1)(), c_void_p(), c_size_t()
flag, last = c_int32(), c_double()
if fmi == 2:
    without = {"fmi2SetupExperiment": (0, 0.0, 0.0, 0, 1.0), "fmi2EnterInitializationMode": (),
               "fmi2ExitInitializationMode": (), "fmi2DoStep": (0.0, 0.01, 1),
               "fmi2GetReal": (vr, 1, v), "fmi2SetReal": (vr, 1, v),
               "fmi2GetInteger": (vr, 1, i), "fmi2SetDebugLogging": (1, 0, None),
               "fmi2GetFMUstate": (byref(state),), "fmi2GetRealStatus": (2, byref(last)),
               "fmi2CancelStep": (), "fmi2Reset": (), "fmi2Terminate": ()}
    arrays = {"fmi2GetReal": (None, 1, v), "fmi2SetReal": (vr, 1, None),
              "fmi2GetFMUstate": (None,), "fmi2SerializedFMUstateSize": (state, None)}
    empty = ("fmi2GetReal", (None, 0, None))
else:
    b = [c_bool() for _ in range(3)]
    without = {"fmi3EnterInitializationMode": (0, 0.0, 0.0, 0, 0.0),
               "fmi3ExitInitializationMode": (),
               "fmi3DoStep": (0.0, 0.01, 1, *map(byref, b), byref(last)),
               "fmi3GetFloat64": (vr, 1, v, 1), "fmi3SetFloat64": (vr, 1, v, 1),
               "fmi3GetInt32": (vr, 1, i, 1), "fmi3SetDebugLogging": (1, 0, None),
               "fmi3GetFMUState": (byref(state),), "fmi3EnterEventMode": (),
               "fmi3Reset": (), "fmi3Terminate": ()}
    arrays = {"fmi3GetFloat64": (None, 1, v, 1), "fmi3SetFloat64": (vr, 1, None, 1),
              "fmi3GetFMUState": (None,), "fmi3SerializedFMUStateSize": (state, None)}
    empty = ("fmi3GetFloat64", (None, 0, None, 0))
got = {"null instance": {f: raw[f](None, *args) for f, args in without.items()},
       "null array": {f: raw[f](c, *args) for f, args in arrays.items()},
       "empty": raw[empty[0]](c, *empty[1])}
raw["fmi%dFreeInstance" % fmi](None)      # a no-op
slave.freeInstance()
print("RESULT " + json.dumps(got))
"""


@FMI
def test_a_null_instance_or_array_is_an_fmi_error_not_a_crash(work, tmp_path, fmi):
    """Every API function given a NULL instance answers fmiError (there is no logger to tell
    why); freeing NULL does nothing; a NULL value-reference or value array with a nonzero
    count, or a NULL pointer to write a state or size to, is fmiError with a message naming
    the function, and NULL arrays with a count of 0 are fine. Run in a child process, where
    the old unguarded functions' segfault is a failed run, not a dead test session."""
    import json
    import sys

    fmu = export_fmu(_spec(work, "ekf", 1, plant=fmi), work / f"crane_ekf{fmi}.fmu",
                     fmi_version=fmi)
    (tmp_path / "null.py").write_text(NULL_SCRIPT)
    proc = subprocess.run([sys.executable, str(tmp_path / "null.py"), str(fmu), str(fmi)],
                          capture_output=True, text=True, cwd=tmp_path, timeout=60)
    assert proc.returncode == 0, (proc.returncode, proc.stdout[-2000:], proc.stderr[-2000:])
    got = json.loads(proc.stdout.split("RESULT ")[-1])
    ERROR = 3
    assert got["null instance"] == dict.fromkeys(got["null instance"], ERROR)
    assert len(got["null instance"]) >= 11
    assert got["null array"] == dict.fromkeys(got["null array"], ERROR)
    assert got["empty"] == 0
    p = f"fmi{fmi}"
    for message in (f"{p}GetReal: the value-reference array is NULL with 1 values"
                    if fmi == 2 else f"{p}GetFloat64: the value-reference array is NULL with 1 "
                                     f"values",
                    f"{p}SetReal: the value array is NULL with 1 values"
                    if fmi == 2 else f"{p}SetFloat64: the value array is NULL with 1 values",
                    f"{p}GetFMU{'s' if fmi == 2 else 'S'}tate: the FMU state pointer is NULL",
                    f"{p}SerializedFMU{'s' if fmi == 2 else 'S'}tateSize: the size pointer is "
                    f"NULL"):
        assert message in proc.stdout, proc.stdout[-2000:]


@FMI
def test_two_instances_in_one_process_run_independently(work, fmi):
    """Two instances of one unzipped FMU (one estimator library, one nested plant library)
    stepped in turn on different data: each gives what it gives alone."""
    fmu = export_fmu(_spec(work, "ukf", 2, plant=fmi), work / f"twice{fmi}.fmu", fmi_version=fmi)
    data = read_csv(work / "meas.csv")
    other = {k: v.copy() for k, v in data.items()}
    other["u"] = -other["u"]
    rows = range(data["time"].shape[0])
    alone = Driven(fmu)
    try:
        ref_a, ref_b = alone.run(data, rows), None
    finally:
        alone.close()
    alone = Driven(fmu)
    try:
        ref_b = alone.run(other, rows)
    finally:
        alone.close()
    a, b = Driven(fmu), Driven(fmu)
    b.slave.freeInstance()    # b again, on a's unzipped folder: the same libraries
    cls = FMU3Slave if a.fmi3 else FMU2Slave
    shutil.rmtree(b.dir, ignore_errors=True)
    b.dir = a.dir
    b.slave = cls(guid=a.md.guid, unzipDirectory=a.dir,
                  modelIdentifier=a.md.coSimulation.modelIdentifier, instanceName="second")
    b.slave.instantiate()
    b.initialize()
    try:
        got_a, got_b = [], []
        for k in rows:
            got_a.append(a.step(data, k))
            got_b.append(b.step(other, k))
            if k == 0 and fmi == 2:   # the end of that step, not the next sample (0.02 s)
                from fmpy.fmi2 import fmi2LastSuccessfulTime
                assert a.slave.getRealStatus(fmi2LastSuccessfulTime) == pytest.approx(DT)
    finally:
        b.slave.terminate()
        b.slave.freeInstance()
        a.close()
    assert not np.allclose(ref_a, ref_b)
    assert np.array_equal(np.array(got_a), ref_a, equal_nan=True)
    assert np.array_equal(np.array(got_b), ref_b, equal_nan=True)


@FMI
def test_reset_returns_to_the_state_after_instantiate(work, fmi):
    """reset + initialization + rerun: bit-identical to the first run; parameters set before
    a reset are back at the spec's values after it."""
    fmu = export_fmu(_spec(work, "ukf", 2, plant=fmi), work / f"reset{fmi}.fmu", fmi_version=fmi)
    data = read_csv(work / "meas.csv")
    rows = range(data["time"].shape[0])
    drv = Driven(fmu)
    try:
        first = drv.run(data, rows)
        if fmi == 3:   # the independent variable: the end of the last communication step
            assert drv.get([drv.vr["time"]])[0] == pytest.approx(data["time"][-1] + DT)
        else:          # fmi2GetRealStatus(fmi2LastSuccessfulTime), the same
            from fmpy.fmi2 import fmi2LastSuccessfulTime
            assert drv.slave.getRealStatus(fmi2LastSuccessfulTime) == pytest.approx(
                data["time"][-1] + DT)
        drv.slave.reset()
        drv.initialize()
        again = drv.run(data, rows)
        drv.slave.reset()
        drv.initialize({"R_s": 4e-4, "init_prismatic_s": -0.05})
        tuned = drv.run(data, rows)
        drv.slave.reset()
        assert drv.get([drv.vr["R_s"], drv.vr["init_prismatic_s"]]).tolist() == [
            float(tomlkit.parse((work / "base2.toml").read_text())["outputs"]["s"]["R"]), 0.1]
        drv.initialize()
        untuned = drv.run(data, rows)
    finally:
        drv.close()
    assert np.array_equal(first, again, equal_nan=True)
    assert not np.allclose(tuned, first, rtol=1e-6)
    assert np.array_equal(untuned, first, equal_nan=True)


def test_cvode_integrator_is_refused(work):
    spec = _spec(work, "ukf", 1, method="cvode")
    with pytest.raises(ExportError, match="cvode.*fixed-step explicit Runge-Kutta"):
        export_fmu(spec, work / "never.fmu")
    assert not (work / "never.fmu").exists()


def test_implicit_integrator_is_refused(work):
    with pytest.raises(ExportError, match="'radau5' is not in the C core"):
        export_fmu(_spec(work, "ukf", 1, method="radau5"), work / "never.fmu")


def test_co_simulation_plant_is_refused(work):
    doc = tomlkit.parse((work / "base2.toml").read_text())
    doc["fmu"]["mode"] = "cs"
    doc["integrator"]["method"] = "fmu"
    (work / "cs.toml").write_text(tomlkit.dumps(doc))
    with pytest.raises(ExportError, match="runs the plant in Model Exchange.*mode = 'cs'"):
        export_fmu(work / "cs.toml", work / "never.fmu")


def test_plant_without_binary_for_the_platform_is_refused(work):
    with zipfile.ZipFile(work / "crane.fmu") as src, \
            zipfile.ZipFile(work / "nobinary.fmu", "w") as dst:
        for item in src.infolist():
            if not item.filename.startswith("binaries/"):
                dst.writestr(item, src.read(item))
    doc = tomlkit.parse((work / "base2.toml").read_text())
    doc["fmu"]["path"] = "nobinary.fmu"
    (work / "nobinary.toml").write_text(tomlkit.dumps(doc))
    with pytest.raises(ExportError, match=r"no binary binaries/linux64/DoublePendulumCrane\.so"):
        export_fmu(work / "nobinary.toml", work / "never.fmu")


def _plant_with_log_category(work, plant: int) -> Path:
    """A spec on a copy of the crane plant (FMI ``plant``) whose model description declares
    two more log categories, ``logPlantSteps`` and ``log plant 50%`` (a name filter.cfg must
    escape), and again one the estimator declares too."""
    name = "crane.fmu" if plant == 2 else "crane3.fmu"
    with zipfile.ZipFile(work / name) as src, \
            zipfile.ZipFile(work / f"categories{plant}.fmu", "w") as dst:
        for item in src.infolist():
            data = src.read(item)
            if item.filename == "modelDescription.xml":
                text = data.decode()
                assert text.count("<LogCategories>") == 1
                data = text.replace("<LogCategories>", '<LogCategories>\n    <Category '
                                    'name="logPlantSteps" description="steps of the plant"/>\n'
                                    '    <Category name="logStatusError"/>\n'
                                    '    <Category name="log plant 50%"/>').encode()
            dst.writestr(item, data)
    doc = tomlkit.parse((work / f"base{plant}.toml").read_text())
    doc["fmu"]["path"] = f"categories{plant}.fmu"
    spec = work / f"categories{plant}.toml"
    spec.write_text(tomlkit.dumps(doc))
    return spec


@FMI
def test_the_plant_s_log_categories_are_declared_too_without_duplicates(work, fmi):
    """The estimator passes the plant's messages on under the plant's categories: its model
    description declares its own (logStatusDiscard, logStatusError) and then every category
    the plant declares that is not among them, once; FMPy's validation passes, and the FMU
    runs."""
    from fmpy import read_model_description as read

    spec = _plant_with_log_category(work, fmi)
    plant = [c.name for c in read(str(work / f"categories{fmi}.fmu")).logCategories]
    assert "logPlantSteps" in plant and plant.count("logStatusError") == 2
    fmu = export_fmu(spec, work / f"categories_ukf{fmi}.fmu", fmi_version=fmi)
    assert validate_fmu(str(fmu)) == []
    declared = [c.name for c in read(str(fmu)).logCategories]
    assert declared == ["logStatusDiscard", "logStatusError", "logPlantSteps", "log plant 50%"]
    assert {c.name: c.description for c in read(str(fmu)).logCategories}["logPlantSteps"] == \
        "steps of the plant"
    drv = Driven(fmu)
    try:
        assert np.isfinite(drv.run(read_csv(work / "meas.csv"), range(3))[:, :-1]).all()
    finally:
        drv.close()


def _fmpy_logger():
    """Callbacks holding FMPy's own FMI 2 logger: FMPy's message-formatting proxy
    (``fmpy.logging.addLoggerProxy``) forwards to the last logger it was given, in the whole
    process, so a test that gives it its own gives it this one back."""
    from fmpy.fmi2 import fmi2CallbackFunctions, fmi2CallbackLoggerTYPE, printLogMessage

    callbacks = fmi2CallbackFunctions()
    callbacks.logger = fmi2CallbackLoggerTYPE(printLogMessage)
    return callbacks


_FMPY_LOGGER = _fmpy_logger()


@FMI
def test_set_debug_logging_logs_only_the_categories_named(work, fmi):
    """fmiSetDebugLogging with categories and on logs only those (the plant's declared ones
    among the names it takes), with categories and off no longer those, with none all again;
    a name the model description does not declare is fmiError with a message naming it, and
    changes nothing. Messages collected by a logger callback of the host's."""
    from ctypes import byref, c_int

    from fmpy.fmi1 import FMICallException

    fmu = export_fmu(_plant_with_log_category(work, fmi), work / f"categories_ukf{fmi}.fmu",
                     fmi_version=fmi)
    md = read_model_description(str(fmu))
    slave = (FMU3Slave if fmi == 3 else FMU2Slave)(
        guid=md.guid, unzipDirectory=extract(str(fmu)), instanceName="estimator",
        modelIdentifier=md.coSimulation.modelIdentifier)
    got = []
    if fmi == 2:
        from fmpy.fmi2 import (defaultCallbacks, fmi2CallbackFunctions,
                               fmi2CallbackLoggerTYPE)
        from fmpy.logging import addLoggerProxy

        callbacks = fmi2CallbackFunctions()
        callbacks.logger = fmi2CallbackLoggerTYPE(
            lambda env, name, status, category, message: got.append(
                (category.decode(), message.decode())))
        callbacks.allocateMemory = defaultCallbacks.allocateMemory
        callbacks.freeMemory = defaultCallbacks.freeMemory
        addLoggerProxy(byref(callbacks))   # formats the message's arguments
        slave.instantiate(callbacks=callbacks)
    else:
        slave.instantiate(logMessage=lambda env, status, category, message: got.append(
            (category.decode(), message.decode())))
    raw = slave._functions

    def logged():
        """The categories of an error's message (and in FMI 2 a discard's) that came."""
        got.clear()
        if fmi == 2:
            assert raw["fmi2CancelStep"](slave.component) == 3
            assert raw["fmi2GetStatus"](slave.component, 0, byref(c_int())) == 2
        else:
            assert raw["fmi3EnterEventMode"](slave.component) == 3
        return [category for category, _ in got]

    both = ["logStatusError", "logStatusDiscard"] if fmi == 2 else ["logStatusError"]
    try:
        seen = [logged()]
        slave.setDebugLogging(True, ["logPlantSteps", "log plant 50%"])
        seen.append(logged())
        slave.setDebugLogging(True, ["logStatusError"])
        seen.append(logged())
        slave.setDebugLogging(False, ["logStatusError"])
        seen.append(logged())
        slave.setDebugLogging(True, [])
        seen.append(logged())
        got.clear()
        with pytest.raises(FMICallException, match="SetDebugLogging"):
            slave.setDebugLogging(True, ["logPlantSteps", "logNoSuch"])
        refused = list(got)
        seen.append(logged())
    finally:
        slave.freeInstance()
        slave.freeLibrary()
        shutil.rmtree(slave.unzipDirectory, ignore_errors=True)
        if fmi == 2:   # the proxy forwards to one logger per process: FMPy's again
            from fmpy.logging import addLoggerProxy
            addLoggerProxy(byref(_FMPY_LOGGER))
    assert seen == [both, [], ["logStatusError"], [], both, both]
    assert refused == [("logStatusError", f"fmi{fmi}SetDebugLogging: log category 'logNoSuch' "
                                          f"is not one the model description declares")]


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


def test_cli_export_both_fmi_versions_and_a_refusal(work, capsys):
    spec = _spec(work, "ukf-sr", 1)
    assert main(["export", spec, "-o", str(work / "cli.fmu")], isolate=False) == 0
    assert read_model_description(str(work / "cli.fmu")).fmiVersion == "2.0"
    assert "wrote" in capsys.readouterr().out
    assert main(["export", spec, "-o", str(work / "cli3.fmu"), "--fmi-version", "3"],
                isolate=False) == 0
    assert read_model_description(str(work / "cli3.fmu")).fmiVersion == "3.0"
    assert "FMI 3.0 Co-Simulation" in capsys.readouterr().out
    with pytest.raises(ExportError, match="--fmi-version 4: .*use --fmi-version 2 or 3"):
        export_fmu(spec, work / "never.fmu", fmi_version=4)
    assert not (work / "never.fmu").exists()


SANITIZING = "-fsanitize=address" in __import__("os").environ.get("CFLAGS", "")


@pytest.fixture(scope="module")
def c_host(tmp_path_factory):
    """tests/export_host/host.c built with the C compiler here (under tests/sanitize.sh with
    its CFLAGS, so that the host's runs check leaks)."""
    import os

    import fmpy

    cc = shutil.which("cc") or shutil.which("gcc")
    if cc is None:
        pytest.skip("no C compiler")
    host = tmp_path_factory.mktemp("host") / "host"
    here = Path(__file__).parent / "export_host"
    flags = os.environ["CFLAGS"].split() if SANITIZING else ["-O2"]
    subprocess.run([cc, *flags, "-o", str(host), str(here / "host.c"),
                    f"-I{Path(fmpy.__file__).parent / 'c-code'}", "-ldl"], check=True)
    return host


def _run_c_host(c_host, fmu, tmp_path, fmi, rows, *extra, check=True):
    """The C host over the unzipped ``fmu``: rows (time, u, m_s, m_phi) in, the outputs
    back (n rows x outputs), with the completed process; under the sanitizers with leak
    detection."""
    import os

    import fmpy

    md = read_model_description(str(fmu))
    nout = sum(v.causality == "output" for v in md.modelVariables)
    unzipped = Path(extract(str(fmu), unzipdir=str(tmp_path / "unzipped")))
    rows.astype("<f8").tofile(tmp_path / "rows.bin")
    folder = fmpy.platform if fmi == 2 else fmpy.platform_tuple
    binary = (unzipped / "binaries" / folder
              / f"{md.coSimulation.modelIdentifier}{fmpy.sharedLibraryExtension}")
    # FMI 2 takes the resources as a URI, FMI 3 as a path ending in a separator
    resources = (unzipped / "resources").as_uri() if fmi == 2 else f"{unzipped / 'resources'}/"
    env = dict(os.environ)
    if SANITIZING:
        env["ASAN_OPTIONS"] = "detect_leaks=1:halt_on_error=1"
    proc = subprocess.run([str(c_host), str(fmi), str(binary), resources, md.guid, "3",
                           str(nout), repr(DT), str(tmp_path / "rows.bin"),
                           str(tmp_path / "out.bin"), *extra],
                          capture_output=True, text=True, env=env, timeout=60)
    assert "LeakSanitizer" not in proc.stderr, proc.stderr[-3000:]
    if check:
        assert proc.returncode == 0, proc.stderr[-2000:]
    return np.fromfile(tmp_path / "out.bin", dtype="<f8").reshape(-1, nout), proc


@FMI
def test_plain_c_host_reproduces_fmpy_bit_for_bit(work, tmp_path, c_host, fmi):
    """A C program built here loads the binary with dlopen: the same outputs as FMPy."""
    fmu = export_fmu(_spec(work, "ukf", 2), work / f"host_ukf{fmi}.fmu", fmi_version=fmi)
    data = read_csv(work / "meas.csv")
    drv = Driven(fmu)
    try:
        by_fmpy = drv.run(data, range(data["time"].shape[0]))
    finally:
        drv.close()
    rows = np.column_stack([data["time"], data["u"], data["s"], data["phi"]])
    by_c, _ = _run_c_host(c_host, fmu, tmp_path, fmi, rows)
    assert np.array_equal(by_c, by_fmpy, equal_nan=True)


def test_plain_c_host_refuses_variable_counts_out_of_its_arrays(c_host, tmp_path):
    """A negative input count (which made the row read take 0 doubles, forever) or an output
    count outside 1 to 256 is a usage error naming both counts, before the binary is opened."""
    for nin, nout in (("-1", "5"), ("3", "0"), ("65", "5"), ("3", "257")):
        proc = subprocess.run([str(c_host), "2", str(tmp_path / "none.so"), "file:///r", "g",
                               nin, nout, "0.01", "in.bin", "out.bin"],
                              capture_output=True, text=True, timeout=30)
        assert proc.returncode == 2
        assert (f"<n inputs> must be 0 to 64 and <n outputs> 1 to 256, got {nin} and {nout}"
                in proc.stderr), proc.stderr


@FMI
def test_plain_c_host_frees_the_first_instance_when_the_second_fails(work, tmp_path, c_host,
                                                                     fmi):
    """The second instance given a wrong token: its instantiate fails, the host exits 3 after
    freeing the first (under tests/sanitize.sh the leak check of the host's run says so)."""
    fmu = export_fmu(_spec(work, "ukf", 2), work / f"host_ukf{fmi}.fmu", fmi_version=fmi)
    wrong = "{00000000-0000-0000-0000-000000000000}"
    out, proc = _run_c_host(c_host, fmu, tmp_path, fmi, np.zeros((1, 4)), wrong, check=False)
    assert proc.returncode == 3, proc.stderr[-2000:]
    assert f"instantiate: the token {wrong} is not this FMU's" in proc.stderr
    assert out.size == 0


FMIPP_MISSING = ("FMI++ (fmipp) is not installed: its PyPI sdist builds only with swig, Boost "
                 "and SUNDIALS 3 (Debian has 6.4), or patched to build without SUNDIALS "
                 "(docs/export.md, 'A second importer')")


def test_second_importer_fmipp_agrees_with_fmukf_run_and_fmpy(work, tmp_path):
    """FMI++'s Python interface, an importer independent of FMPy (its own C++ loader, name
    look-ups and FMI 2 calls), steps the FMI 2 export over the same rows: ``fmukf run``'s
    estimates to 1e-9, and FMPy's outputs bit for bit when FMPy is given FMI++'s clock."""
    try:
        import fmipp
    except ImportError:
        pytest.skip(FMIPP_MISSING)
    spec = _spec(work, "ukf-sr", 2)
    fmu = export_fmu(spec, work / "fmipp_ukf.fmu")
    data = read_csv(work / "meas.csv")
    n = data["time"].shape[0]
    (tmp_path / "x").mkdir()
    uri = fmipp.extractFMU(str(fmu), str(tmp_path / "x"))
    slave = fmipp.FMUCoSimulationV2(uri, "fmipp_ukf", False, 1e-9)
    assert slave.instantiate("estimator", 0.0, False, False) == 0   # fmi2OK
    assert slave.initialize(0.0, False, 0.0) == 0
    outputs = [v.name for v in read_model_description(str(fmu)).modelVariables
               if v.causality == "output"]
    by_fmipp = np.empty((n, len(outputs)))
    for k in range(n):
        slave.setRealValue("u", float(data["u"][k]))
        slave.setRealValue("m_s", float(data["s"][k]))
        slave.setRealValue("m_phi", float(data["phi"][k]))
        assert slave.doStep(float(data["time"][k]), DT, True) == 0
        by_fmipp[k] = [slave.getRealValue(name) for name in outputs]
    # no slave.terminate(): FMI++ 2.1 frees the instance there and again when deleted
    del slave
    ref = _reference(spec, data)
    np.testing.assert_allclose(by_fmipp[::2, :ref.shape[1]], ref, rtol=1e-9, atol=1e-300)
    # FMI++ passes its own clock to fmi2DoStep (the sum of the step sizes), not the caller's
    drv = Driven(fmu)
    try:
        t, by_fmpy = 0.0, np.empty_like(by_fmipp)
        for k in range(n):
            drv.set([drv.vr["u"], drv.vr["m_s"], drv.vr["m_phi"]],
                    [data["u"][k], data["s"][k], data["phi"][k]])
            drv.do_step(t, DT)
            t += DT
            by_fmpy[k] = drv.get([drv.vr[name] for name in outputs])
    finally:
        drv.close()
    assert np.array_equal(by_fmipp, by_fmpy, equal_nan=True)


@FMI
def test_numerical_failure_is_fmi_error_with_a_logged_reason(tmp_path, capfd, fmi):
    """RK4 at 1 ms on an eigenvalue of -1e5 blows up: doStep answers Error, the logger (FMI 2's
    logger, FMI 3's logMessage) says why."""
    from fmpy.fmi1 import FMICallException

    shutil.copy(build_test_fmu("stiff_linear", fmi), tmp_path / "plant.fmu")
    assert main(["init", str(tmp_path / "plant.fmu"), "-o", str(tmp_path / "f.toml"),
                 "--integrator", "rk4", "--step", "0.001", "--algorithm", "ekf"],
                isolate=False) == 0
    drv = Driven(export_fmu(tmp_path / "f.toml", tmp_path / "stiff.fmu", fmi_version=fmi))
    try:
        with pytest.raises(FMICallException, match=f"fmi{fmi}DoStep"):
            for k in range(100):
                drv.slave.doStep(k * 0.01, 0.01)
    finally:
        drv.slave.freeInstance()
        shutil.rmtree(drv.dir, ignore_errors=True)
    assert ("[ERROR] t = 0.03: the covariance lost positive definiteness or the state became "
            "non-finite") in capfd.readouterr().out


FRESH_SCRIPT = """
import sys
import numpy as np
try:
    import fmukf
except ImportError:
    pass
else:
    sys.exit("fmukf is importable here")
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave
from fmpy.fmi3 import FMU3Slave
fmu, rows, out, dt = sys.argv[1], np.load(sys.argv[2]), sys.argv[3], float(sys.argv[4])
md = read_model_description(fmu)
fmi3 = md.fmiVersion.startswith("3")
s = (FMU3Slave if fmi3 else FMU2Slave)(guid=md.guid, unzipDirectory=extract(fmu),
    modelIdentifier=md.coSimulation.modelIdentifier, instanceName="fresh")
s.instantiate()
if fmi3:
    s.enterInitializationMode(startTime=0.0)
else:
    s.setupExperiment(startTime=0.0)
    s.enterInitializationMode()
s.exitInitializationMode()
outs = [v.valueReference for v in md.modelVariables if v.causality == "output"]
set_, get = (s.setFloat64, s.getFloat64) if fmi3 else (s.setReal, s.getReal)
got = []
for row in rows:
    set_([0, 1, 2], list(row[1:]))
    s.doStep(float(row[0]), dt)
    got.append(get(outs))
np.save(out, np.array(got))
"""


@FMI
def test_runs_in_a_python_without_fmukf(work, tmp_path, fmi):
    """Only FMPy (and its dependencies) on the path, no site-packages processing: fmukf is
    not importable there, and the FMU gives the outputs it gives here."""
    import os
    import sys

    import fmpy

    fmu = export_fmu(_spec(work, "ekf-sr", 1, plant=fmi), work / f"fresh{fmi}.fmu",
                     fmi_version=fmi)
    data = read_csv(work / "meas.csv")
    rows = np.column_stack([data["time"], data["u"], data["s"], data["phi"]])
    np.save(tmp_path / "rows.npy", rows)
    drv = Driven(fmu)
    try:
        here = np.array([drv.step(data, k) for k in range(rows.shape[0])])
    finally:
        drv.close()
    site = str(Path(fmpy.__file__).parents[1])
    env = {k: v for k, v in os.environ.items() if not k.startswith("PYTHON")}
    env["PYTHONPATH"] = site
    (tmp_path / "fresh.py").write_text(FRESH_SCRIPT)
    proc = subprocess.run([sys.executable, "-S", str(tmp_path / "fresh.py"), str(fmu),
                           str(tmp_path / "rows.npy"), str(tmp_path / "out.npy"), repr(DT)],
                          capture_output=True, text=True, env=env, cwd=tmp_path, timeout=120)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert np.array_equal(np.load(tmp_path / "out.npy"), here, equal_nan=True)


@FMI
def test_closed_loop_of_three_fmus_moves_the_trolley_and_kills_the_sway(tmp_path, fmi):
    """FMPy steps the crane (its own Co-Simulation), the exported EKF and the LQR of
    examples/crane_antisway.py as a host-side gain on the estimator's outputs only; crane
    and estimator both FMI 2 or both FMI 3."""
    import importlib.util
    from pathlib import Path

    from fmukf.examples import double_pendulum
    from fmukf.models import load_fmu_model
    from fmukf.spec import FilterSpec

    where = Path(__file__).resolve().parents[1] / "examples" / "crane_antisway.py"
    loader = importlib.util.spec_from_file_location("crane_antisway", where)
    ex = importlib.util.module_from_spec(loader)
    loader.loader.exec_module(ex)
    dt = ex.SAMPLE_TIME
    shutil.copy(double_pendulum(fmi), tmp_path / "crane.fmu")
    spec = FilterSpec.from_fmu(tmp_path / "crane.fmu", algorithm="ekf", sample_time=dt)
    spec = spec.with_outputs(**{n: {"R": sd ** 2} for n, sd in ex.NOISE_SD.items()})
    spec.save(tmp_path / "ekf.toml")
    estimator = export_fmu(tmp_path / "ekf.toml", tmp_path / "crane_ekf.fmu", fmi_version=fmi)
    model = load_fmu_model(tmp_path / "crane.fmu", integrator="rk4", step=dt / 10,
                           parameters=dict(spec.parameters))
    names = model.state_names
    x_eq = ex.hanging_equilibrium(model)
    F, G = ex.linearize(model, x_eq, dt)
    model.close()
    x_ref = x_eq.copy()
    x_ref[names.index("prismatic.s")] = ex.TARGET
    Rc = np.array([[ex.FORCE_WEIGHT]])
    K = ex.lqr(F, G, np.diag([ex.ANTI_SWAY_WEIGHTS[n] for n in names]), Rc)
    trolley = np.array([names.index("prismatic.s"), names.index("prismatic.v")])
    K_trolley = ex.lqr(F[np.ix_(trolley, trolley)], G[trolley],
                       np.diag([ex.SERVO_WEIGHTS[names[i]] for i in trolley]), Rc)
    lengths = ex._link_lengths(spec)

    def run(gain, feedback):
        plant = Driven(tmp_path / "crane.fmu", dict(zip(names, x_eq)))   # at rest, hanging down
        est = Driven(estimator)
        x_hat_refs = [est.vr["x_" + n.replace(".", "_")] for n in names]
        rng = np.random.default_rng(1)
        x_hat = est.get(x_hat_refs)
        n = int(round(ex.DURATION / dt)) + 1
        sway, s_true = np.empty(n), np.empty(n)
        for k in range(n):
            t = k * dt
            y = plant.get([plant.vr["s"], plant.vr["phi"]])
            y += [ex.NOISE_SD["s"] * rng.standard_normal(), ex.NOISE_SD["phi"] * rng.standard_normal()]
            # the estimate of the previous sample: the host reads it after that doStep
            u = float(-(gain @ (x_hat - x_ref)[feedback])[0])
            plant.set([plant.vr["u"]], [u])
            est.set([est.vr["u"], est.vr["m_s"], est.vr["m_phi"]], [u, y[0], y[1]])
            x = plant.get([plant.vr[n] for n in names])
            sway[k], s_true[k] = ex.load_offset(x, names, lengths), x[0]
            est.do_step(t, dt)
            plant.do_step(t, dt)
            x_hat = est.get(x_hat_refs)
        plant.close()
        est.close()
        return sway, s_true

    late = np.arange(int(round(ex.DURATION / dt)) + 1) * dt >= ex.SETTLE_TIME
    sway, s_true = run(K, np.arange(len(names)))
    sway_plain, _ = run(K_trolley, trolley)
    assert abs(s_true[-1] - ex.TARGET) < 0.05
    assert np.abs(sway_plain[late]).max() > 0.1         # the comparison really swings
    assert np.abs(sway[late]).max() < 0.1 * np.abs(sway_plain[late]).max()


TUNED = {"init_prismatic_s": -0.05, "Q_prismatic_v": 1e-4, "P0_rev_phi": 0.05, "R_s": 4e-4}


@FMI
@pytest.mark.parametrize("algorithm", ["ekf", "ukf-sr"])
def test_parameters_set_by_the_host_act_as_the_edited_spec(work, algorithm, fmi):
    """init / Q / P0 / R are FMI parameters: set before initialization, the FMU computes
    what ``fmukf run`` computes on the spec with those values."""
    fmu = export_fmu(_spec(work, algorithm, 1), work / f"tuned-{algorithm}-{fmi}.fmu",
                     fmi_version=fmi)
    md = read_model_description(str(fmu))
    names = {v.name: v for v in md.modelVariables}
    assert names["R_s"].causality == "parameter" and names["R_s"].variability == "fixed"
    assert names["Q_prismatic_v"].description.endswith("prismatic.v")
    doc = tomlkit.parse(Path(_spec(work, algorithm, 1)).read_text())
    doc["states"]["prismatic.s"]["init"] = TUNED["init_prismatic_s"]
    doc["states"]["prismatic.v"]["Q"] = TUNED["Q_prismatic_v"]
    doc["states"]["rev.phi"]["P0"] = TUNED["P0_rev_phi"]
    doc["outputs"]["s"]["R"] = TUNED["R_s"]
    edited = work / f"tuned-{algorithm}-{fmi}.toml"
    edited.write_text(tomlkit.dumps(doc))
    data = read_csv(work / "meas.csv")
    ref = _reference(str(edited), data)
    drv = Driven(fmu, TUNED)
    try:
        got = np.array([drv.step(data, k) for k in range(data["time"].shape[0])])
    finally:
        drv.close()
    got = got[:, :ref.shape[1]]
    np.testing.assert_allclose(got, ref, rtol=1e-9, atol=1e-300)
    untuned = _reference(_spec(work, algorithm, 1), data)
    assert not np.allclose(got, untuned, rtol=1e-6)   # the parameters did change the filter


@FMI
def test_a_non_positive_variance_parameter_is_an_fmi_error(work, capfd, fmi):
    from fmpy.fmi1 import FMICallException

    fmu = export_fmu(_spec(work, "ekf", 1), work / f"bad-parameter{fmi}.fmu", fmi_version=fmi)
    with pytest.raises(FMICallException, match=f"fmi{fmi}ExitInitializationMode"):
        Driven(fmu, {"R_s": -1.0})
    vr = read_model_description(str(fmu)).modelVariables
    ref = next(v.valueReference for v in vr if v.name == "R_s")
    assert (f"parameter R[0] (value reference {ref}) = -1: must be a positive number"
            in capfd.readouterr().out)


def test_isolated_spec_exports(work):
    doc = tomlkit.parse((work / "base2.toml").read_text())
    doc["fmu"]["isolate"] = True
    (work / "isolated.toml").write_text(tomlkit.dumps(doc))
    assert validate_fmu(str(export_fmu(work / "isolated.toml", work / "isolated.fmu"))) == []


@FMI
def test_a_damaged_filter_cfg_fails_instantiate_with_a_message(work, capfd, fmi):
    fmu = export_fmu(_spec(work, "ukf", 1), work / f"damaged{fmi}.fmu", fmi_version=fmi)
    with zipfile.ZipFile(fmu) as src, zipfile.ZipFile(work / f"no-Qs{fmi}.fmu", "w") as dst:
        for item in src.infolist():
            data = src.read(item)
            if item.filename == "resources/filter.cfg":
                data = b"".join(line for line in data.splitlines(keepends=True)
                                if not line.startswith(b"Qs "))
            dst.writestr(item, data)
    with pytest.raises(Exception, match="Failed to instantiate"):
        Driven(work / f"no-Qs{fmi}.fmu")
    assert "item Qs is missing (needs 36 numbers)" in capfd.readouterr().out


def _damaged(work, name: str, edit) -> Path:
    """The UKF FMU (FMI 2) with filter.cfg's lines replaced by edit(lines)."""
    fmu = export_fmu(_spec(work, "ukf", 1), work / "damage-base.fmu")
    out = work / f"{name}.fmu"
    with zipfile.ZipFile(fmu) as src, zipfile.ZipFile(out, "w") as dst:
        for item in src.infolist():
            data = src.read(item)
            if item.filename == "resources/filter.cfg":
                data = b"".join(edit(data.splitlines(keepends=True)))
            dst.writestr(item, data)
    return out


def _with(lines, key: bytes, new: bytes):
    return [new if line.startswith(key + b" ") else line for line in lines]


def test_a_filter_cfg_line_of_any_length_is_read_whole(work):
    """Q's line padded past 2 MiB (a large filter's matrices make such lines): read whole,
    the same outputs as the FMU as exported."""
    data = read_csv(work / "meas.csv")
    padded = _damaged(work, "padded", lambda ls: [
        line.replace(b" ", b" " * (1 << 21), 1) if line.startswith(b"Q ") else line for line in ls])
    outs = []
    for fmu in (work / "damage-base.fmu", padded):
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
def test_a_malformed_filter_cfg_fails_instantiate_naming_the_line_or_item(work, capfd, name,
                                                                            edit, message):
    with pytest.raises(Exception, match="Failed to instantiate"):
        Driven(_damaged(work, name, edit))
    assert message in capfd.readouterr().out


@FMI
def test_a_wrong_instantiation_token_fails_instantiate_with_a_message(work, capfd, fmi):
    fmu = export_fmu(_spec(work, "ekf", 1), work / f"token{fmi}.fmu", fmi_version=fmi)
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


def test_fmi2_resource_location_takes_local_file_uris_and_refuses_others(work, tmp_path, capfd):
    """fmuResourceLocation is a URI (FMI 2.0 section 2.1.5): file:///path, file:/path and
    file://localhost/path, percent escapes decoded (the folder's name holds a space, %20),
    instantiate; another host, another scheme, a relative path, a query or a bad escape fail
    instantiate with a message naming the URI (not a misread folder); a plain path (no
    scheme) is taken as a path."""
    from urllib.parse import quote

    fmu = export_fmu(_spec(work, "ekf", 1), work / "crane_ekf2.fmu")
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


def test_fmi2_resource_location_edge_cases_fail_instantiate_saying_why(work, tmp_path, capfd):
    """The edges of the URI parse: an escape cut off at the end ('%', '%4'), '%' before a
    non-hex digit, %00 (an embedded NUL), 'file:' alone and 'file://' with an empty path fail
    instantiate with the reason; a location far longer than the 4095 characters a folder may
    take (and than one log message) is named abbreviated, so the reason stays in the message."""
    fmu = export_fmu(_spec(work, "ekf", 1), work / "crane_ekf2.fmu")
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


def test_a_message_naming_a_long_folder_keeps_its_reason(work, tmp_path, capfd):
    """Under a folder whose path fills more than a log line of 1024 bytes, a message that
    names the file first still says what is wrong: an item given twice in filter.cfg, and
    a filter.cfg missing (why it cannot be opened)."""
    fmu = export_fmu(_spec(work, "ekf", 1), work / "crane_ekf2.fmu")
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


def test_fmi3_resource_path_is_a_path_not_decoded(work, tmp_path):
    """FMI 3 passes resourcePath as a file path: a folder whose name holds '%20' is that
    folder, not one with a space."""
    fmu = export_fmu(_spec(work, "ekf", 1), work / "crane_ekf-fmi3-literal.fmu", fmi_version=3)
    md = read_model_description(str(fmu))
    where = extract(str(fmu), unzipdir=str(tmp_path / "un%20zipped"))
    slave = FMU3Slave(guid=md.guid, unzipDirectory=where,
                      modelIdentifier=md.coSimulation.modelIdentifier, instanceName="estimator")
    slave.instantiate()
    slave.freeInstance()
    assert not (tmp_path / "un zipped").exists()


def _estimating_spec(work, algorithm: str, fmi_plant: int = 2) -> str:
    """The spec of ``_spec`` estimating m_load (true 20 kg) from 15 kg, min = 1."""
    doc = tomlkit.parse(Path(_spec(work, algorithm, 1, fmi_plant)).read_text())
    entry = tomlkit.table()
    entry.update({"init": 15.0, "P0": 25.0, "Q": 1e-4, "min": 1.0})
    doc.setdefault("parameters", tomlkit.table())["m_load"] = entry
    path = work / f"estimating-{algorithm}-p{fmi_plant}.toml"
    path.write_text(tomlkit.dumps(doc))
    return str(path)


@FMI
@pytest.mark.parametrize("algorithm", ALGORITHMS)
def test_exported_fmu_estimates_parameters_as_fmukf_run(work, algorithm, fmi):
    """An estimated parameter is a state of the exported filter: x_m_load / sd_m_load in
    kg equal ``fmukf run``'s m_load / m_load:sd, and the rest of the run with it."""
    spec = _estimating_spec(work, algorithm, fmi)
    fmu = export_fmu(spec, work / f"estimating-{algorithm}-{fmi}.fmu", fmi_version=fmi)
    names = {v.name: v for v in read_model_description(str(fmu)).modelVariables}
    assert names["x_m_load"].description == "estimate of parameter m_load"
    assert (names["P0_m_load"].causality, names["P0_m_load"].start) == ("parameter", "25.0")
    data = read_csv(work / "meas.csv")
    ref = _reference(spec, data)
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


def test_estimated_parameter_init_p0_q_set_by_the_host(work):
    """init_m_load, P0_m_load, Q_m_load are physical, as in the spec: set by the host,
    the FMU runs what ``fmukf run`` runs on the edited spec."""
    spec = _estimating_spec(work, "ukf")
    fmu = export_fmu(spec, work / "estimating-tuned.fmu", fmi_version=2)
    doc = tomlkit.parse(Path(spec).read_text())
    doc["parameters"]["m_load"].update({"init": 18.0, "P0": 9.0, "Q": 0.0})
    edited = work / "estimating-tuned.toml"
    edited.write_text(tomlkit.dumps(doc))
    data = read_csv(work / "meas.csv")
    ref = _reference(str(edited), data)
    drv = Driven(fmu, {"init_m_load": 18.0, "P0_m_load": 9.0, "Q_m_load": 0.0})
    try:
        got = np.array([drv.step(data, k) for k in range(data["time"].shape[0])])
    finally:
        drv.close()
    got = got[:, :ref.shape[1]]
    np.testing.assert_allclose(got, ref, rtol=1e-9, atol=1e-300)
    assert not np.allclose(got, _reference(spec, data), rtol=1e-6)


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


@FMI
def test_the_exported_gate_recovers_a_lost_track_as_fmukf_run_does(work, fmi):
    """s measured with noise of sd 0.3 by a filter that assumes R tiny: the gate rejects
    runs of samples; after gate_limit = 5 in a row the output is taken ungated, in the
    exported FMU as in fmukf run (same estimates, so the same samples gated)."""
    import warnings

    doc = tomlkit.parse(Path(_spec(work, "ukf", 1)).read_text())
    doc["filter"]["options"]["gate_limit"] = 5
    spec = work / f"gate-recovery-{fmi}.toml"
    spec.write_text(tomlkit.dumps(doc))
    data = {k: np.array(v, copy=True) for k, v in read_csv(work / "meas.csv").items()}
    data["s"] += np.random.default_rng(7).normal(0.0, 0.3, data["s"].shape)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        ref = _reference(str(spec), data)
    assert any("5 samples in a row" in str(w.message) for w in caught)
    drv = Driven(export_fmu(str(spec), work / f"gate-recovery-{fmi}.fmu", fmi_version=fmi))
    try:
        got = np.array([drv.step(data, k) for k in range(data["time"].shape[0])])
    finally:
        drv.close()
    np.testing.assert_allclose(got[:, :ref.shape[1]], ref, rtol=1e-9, atol=1e-300)
