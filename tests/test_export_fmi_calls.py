"""The exported estimator FMU answers the FMI calls as the standard says: its FMU state
saved, serialized and restored to bit-identical outputs (and refused when it is another's),
the status kinds, NULL arguments, two instances in one process, reset."""

import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
import tomlkit
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave
from fmpy.fmi3 import FMU3Slave

from conftest import fmi2_status_table
from fmukf.export import export_fmu
from fmukf.io import read_csv
from export_setup import DT, FMI, Driven, estimating_spec_for, spec_for, write_measurements


@pytest.fixture(scope="module")
def long_data(export_work):
    """10 s of measurements (the same inputs and missing rows as meas.csv, longer)."""
    write_measurements(export_work, 10.0, "long.csv")
    return read_csv(export_work / "long.csv")


@FMI
def test_fmu_state_round_trip_is_bit_identical(export_work, long_data, fmi):
    """Save at t = 5 s, run to 10 s, restore (the state itself and its serialized bytes), run
    again: the same outputs to the bit."""
    fmu = export_fmu(spec_for(export_work, "ekf", 1, plant=fmi), export_work / f"crane_ekf{fmi}.fmu",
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
def test_a_serialized_state_of_another_size_or_header_is_refused(export_work, capfd, fmi):
    """Deserialize takes exactly the bytes serialize wrote: a state one double short or
    long, or with a damaged header (not this estimator's version or dimensions), is an FMI
    error with a message; the intact bytes still restore."""
    from fmpy.fmi1 import FMICallException

    fmu = export_fmu(spec_for(export_work, "ekf", 1, plant=fmi), export_work / f"crane_ekf{fmi}.fmu",
                     fmi_version=fmi)
    data = read_csv(export_work / "meas.csv")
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


def test_a_state_of_an_estimator_of_other_dimensions_is_refused(export_work, capfd):
    """An FMU state got from one estimator (6 states) set into one that also estimates a
    parameter (7 states): an FMI error naming both, not a read past the smaller state."""
    from fmpy.fmi1 import FMICallException

    small = Driven(export_fmu(spec_for(export_work, "ekf", 1), export_work / "crane_ekf2.fmu"))
    large = Driven(export_fmu(estimating_spec_for(export_work, "ekf"), export_work / "estimating-ekf-2.fmu"))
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
def test_non_finite_input_or_time_is_an_fmi_error_naming_the_time(export_work, capfd, fmi):
    """A NaN input (the force) is not carried into silent NaN estimates, an infinite
    measurement neither, a NaN communication time does not loop: each an FMI error."""
    from fmpy.fmi1 import FMICallException

    fmu = export_fmu(spec_for(export_work, "ekf", 1, plant=fmi), export_work / f"crane_ekf{fmi}.fmu",
                     fmi_version=fmi)
    data = read_csv(export_work / "meas.csv")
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


def test_fmi2_status_kinds_answer_as_the_standard_says(export_work, capfd):
    """FMI 2.0 section 4.2.3: fmi2LastSuccessfulTime (fmi2GetRealStatus) is the end of the last
    communication step done, also after a failed one; fmi2Terminated (fmi2GetBooleanStatus) is
    fmi2False, the slave never asks to terminate; fmi2DoStepStatus and fmi2PendingStatus
    concern an asynchronous doStep that returned fmi2Pending, which this synchronous one never
    does, so the slave cannot give them: fmi2Discard, as for a kind a function does not answer
    and for a kind FMI 2 does not define; each fmi2Discard comes with a message."""
    from fmpy.fmi1 import FMICallException
    from fmpy.fmi2 import fmi2LastSuccessfulTime, fmi2Terminated

    OK, DISCARD = 0, 2
    fmu = export_fmu(spec_for(export_work, "ekf", 1), export_work / "crane_ekf2.fmu")
    data = read_csv(export_work / "meas.csv")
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


def test_fmi2_instance_keeps_its_own_copy_of_the_callback_functions(export_work, capfd):
    """fmi2Instantiate's callback struct may be gone after the call (an importer's stack
    variable): the instance logs through its copy, so a message still reaches the logger
    after the importer's struct is zeroed."""
    from ctypes import byref, c_int, memset, sizeof

    from fmpy.fmi2 import defaultCallbacks, fmi2CallbackFunctions, fmi2CoSimulation, fmi2False

    from conftest import fmi2_status

    fmu = export_fmu(spec_for(export_work, "ekf", 1), export_work / "crane_ekf2.fmu")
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


def test_fmi3_do_step_tells_the_last_successful_time_also_after_a_failed_step(export_work):
    """fmi3DoStep's output arguments (FMI 3 has no fmi2Get*Status): no event handling, no
    termination, no early return, and lastSuccessfulTime = t + h after a step done; after a
    failed step (a non-finite input, a step that jumps over a sample) the end of the last
    step done, not the failed step's t."""
    from ctypes import byref

    from fmpy.fmi1 import FMICallException
    from fmpy.fmi3 import fmi3Boolean, fmi3Float64

    fmu = export_fmu(spec_for(export_work, "ekf", 1, plant=3), export_work / "crane_ekf3.fmu", fmi_version=3)
    data = read_csv(export_work / "meas.csv")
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
def test_a_null_instance_or_array_is_an_fmi_error_not_a_crash(export_work, tmp_path, fmi):
    """Every API function given a NULL instance answers fmiError (there is no logger to tell
    why); freeing NULL does nothing; a NULL value-reference or value array with a nonzero
    count, or a NULL pointer to write a state or size to, is fmiError with a message naming
    the function, and NULL arrays with a count of 0 are fine. Run in a child process, where
    the old unguarded functions' segfault is a failed run, not a dead test session."""
    import json
    import sys

    fmu = export_fmu(spec_for(export_work, "ekf", 1, plant=fmi), export_work / f"crane_ekf{fmi}.fmu",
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
def test_two_instances_in_one_process_run_independently(export_work, fmi):
    """Two instances of one unzipped FMU (one estimator library, one nested plant library)
    stepped in turn on different data: each gives what it gives alone."""
    fmu = export_fmu(spec_for(export_work, "ukf", 2, plant=fmi), export_work / f"twice{fmi}.fmu", fmi_version=fmi)
    data = read_csv(export_work / "meas.csv")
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
def test_reset_returns_to_the_state_after_instantiate(export_work, fmi):
    """reset + initialization + rerun: bit-identical to the first run; parameters set before
    a reset are back at the spec's values after it."""
    fmu = export_fmu(spec_for(export_work, "ukf", 2, plant=fmi), export_work / f"reset{fmi}.fmu", fmi_version=fmi)
    data = read_csv(export_work / "meas.csv")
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
            float(tomlkit.parse((export_work / "base2.toml").read_text())["outputs"]["s"]["R"]), 0.1]
        drv.initialize()
        untuned = drv.run(data, rows)
    finally:
        drv.close()
    assert np.array_equal(first, again, equal_nan=True)
    assert not np.allclose(tuned, first, rtol=1e-6)
    assert np.array_equal(untuned, first, equal_nan=True)
