"""FMI behaviour of the generic wrappers: validation, FMU state, CS state writes, capabilities, errors."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from fmpy import read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.validation import validate_fmu

from conftest import TEST_FMU_NAMES, build_test_fmu, fmi2_status_table
from crane_reference import STATE_NAMES, crane_rhs

VERSIONS = pytest.mark.parametrize("version", [2, 3], ids=["fmi2", "fmi3"])


def provides_directional(path, interface: str) -> bool:
    """The directional-derivative flag of ``interface`` read from the XML itself.

    FMPy 0.3.32 maps FMI 3's ``providesDirectionalDerivatives`` to nothing, so
    the attribute is read directly (FMI 2 spells it without the final s).
    """
    import zipfile
    import xml.etree.ElementTree as ET

    with zipfile.ZipFile(path) as zf:
        root = ET.fromstring(zf.read("modelDescription.xml"))
    el = root.find(interface)
    name = "providesDirectionalDerivative" + ("" if root.get("fmiVersion") == "2.0" else "s")
    return el.get(name) == "true"


@VERSIONS
@pytest.mark.parametrize("name", ("crane",) + TEST_FMU_NAMES)
def test_fmpy_validation_is_clean(name, version, crane_fmu2, crane_fmu3):
    path = {2: crane_fmu2, 3: crane_fmu3}[version] if name == "crane" else build_test_fmu(name, version)
    assert validate_fmu(str(path)) == []
    md = read_model_description(str(path), validate=True)
    assert md.fmiVersion == f"{version}.0"


def test_crane_model_structure(crane_fmu):
    md = read_model_description(str(crane_fmu))
    deps = {d.variable.name: sorted(v.name for v in d.dependencies) for d in md.derivatives}
    assert deps["der(prismatic.s)"] == ["prismatic.v"]
    assert deps["der(rev.phi)"] == ["rev.w"]
    assert deps["der(revolute2.w)"] == sorted(["prismatic.v", "rev.phi", "rev.w", "revolute2.phi",
                                               "revolute2.w", "u"])
    outs = {o.variable.name: [v.name for v in o.dependencies] for o in md.outputs}
    assert outs == {"s": ["prismatic.s"], "phi": ["rev.phi"]}
    assert sorted(u.variable.name for u in md.initialUnknowns) == sorted(
        ["s", "phi"] + [f"der({n})" for n in STATE_NAMES])
    for iface in (md.modelExchange, md.coSimulation):
        assert iface.modelIdentifier == "DoublePendulumCrane"
        assert iface.canGetAndSetFMUstate and iface.canSerializeFMUstate
    assert provides_directional(crane_fmu, "ModelExchange")
    assert provides_directional(crane_fmu, "CoSimulation")


def test_crane_adjoint_is_transposed_directional(crane_fmu3, fmi_instance):
    m = fmi_instance(crane_fmu3, "ME").initialize()
    m.set_states([0.1, 0.2, -1.0, 0.3, 0.4, -0.5])
    unknowns = [f"der({n})" for n in STATE_NAMES] + ["s", "phi"]
    knowns = list(STATE_NAMES) + ["u"]
    J = np.column_stack([m.directional(unknowns, knowns, e) for e in np.eye(7)])
    uk = [m.vr[n] for n in unknowns]
    kn = [m.vr[n] for n in knowns]
    # adjoint with seed e_i over the unknowns: J^T e_i, the i-th row of J
    # (FMPy's default nSensitivity is nUnknowns; the standard's is nKnowns)
    rows = np.array([m.fmu.getAdjointDerivative(uk, kn, list(e), nSensitivity=len(kn)) for e in np.eye(8)])
    np.testing.assert_allclose(rows, J, rtol=1e-15, atol=1e-15)


@VERSIONS
def test_nominals_and_event_indicators(version, fmi_instance, crane_fmu2, crane_fmu3):
    import ctypes

    m = fmi_instance({2: crane_fmu2, 3: crane_fmu3}[version], "ME").initialize()
    nominals = (ctypes.c_double * 6)()
    m.fmu.getNominalsOfContinuousStates(nominals, 6)
    np.testing.assert_array_equal(list(nominals), np.ones(6))
    t = fmi_instance(build_test_fmu("thermostat", version), "ME", "thermo").initialize()
    assert t.nz == 1
    t.set_states([5.25])
    np.testing.assert_array_equal(t.event_indicators(), [0.75])  # T_high - T while heating


def rk4_me(m, x, t0, h, n):
    """n RK4 steps over ME calls; returns the states after each step."""
    out = []
    for i in range(n):
        t = t0 + i * h
        k1 = m.derivatives(t, x)
        k2 = m.derivatives(t + h / 2, x + h / 2 * k1)
        k3 = m.derivatives(t + h / 2, x + h / 2 * k2)
        k4 = m.derivatives(t + h, x + h * k3)
        x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        out.append(x)
    return np.array(out)


def test_me_fmu_state_round_trip_is_bit_identical(crane_fmu, fmi_instance):
    m = fmi_instance(crane_fmu, "ME").initialize()
    x = rk4_me(m, m.get_states(), 0.0, 1e-3, 50)[-1]
    m.set_time(0.05)
    m.set_states(x)
    state = m.get_fmu_state()
    data = m.serialize(state)
    first = rk4_me(m, m.get_states(), 0.05, 1e-3, 100)
    m.set_fmu_state(state)
    np.testing.assert_array_equal(m.get_states(), x)
    second = rk4_me(m, m.get_states(), 0.05, 1e-3, 100)
    np.testing.assert_array_equal(first, second)
    m.free_fmu_state(state)

    other = fmi_instance(crane_fmu, "ME", "other").initialize()
    restored = other.deserialize(data)
    other.set_fmu_state(restored)
    third = rk4_me(other, other.get_states(), 0.05, 1e-3, 100)
    np.testing.assert_array_equal(first, third)


def test_cs_fmu_state_round_trip_is_bit_identical(crane_fmu, fmi_instance):
    cs = fmi_instance(crane_fmu, "CS").initialize()
    cs.set(["u"], [3.0])
    for _ in range(10):
        cs.do_step(0.01)
    state = cs.get_fmu_state()
    data = cs.serialize(state)

    def run(inst):
        inst.time = 0.1
        rows = []
        for _ in range(20):
            inst.do_step(0.01)
            rows.append(inst.get(STATE_NAMES + ("s", "phi")))
        return np.array(rows)

    first = run(cs)
    cs.set_fmu_state(state)
    np.testing.assert_array_equal(run(cs), first)
    other = fmi_instance(crane_fmu, "CS", "other").initialize()
    other.set_fmu_state(other.deserialize(data))
    np.testing.assert_array_equal(run(other), first)


@VERSIONS
def test_fmu_state_holds_discrete_state(version, fmi_instance):
    """The thermostat's heater (a discrete variable) is part of the snapshot."""
    cs = fmi_instance(build_test_fmu("thermostat", version), "CS").initialize()
    for _ in range(50):
        cs.do_step(0.01)
    assert cs.get(["heater"])[0] == 1.0
    state = cs.get_fmu_state()
    for _ in range(50):
        cs.do_step(0.01)  # the switch-off at t = 0.637 lies in here
    assert cs.get(["heater"])[0] == 0.0
    after = cs.get(["T"])
    cs.set_fmu_state(state)
    assert cs.get(["heater"])[0] == 1.0
    cs.time = 0.5
    for _ in range(50):
        cs.do_step(0.01)
    np.testing.assert_array_equal(cs.get(["T"]), after)


def rk4_reference(x, u, h, n):
    """RK4 on the sympy crane EOM, independent of the FMU."""
    for _ in range(n):
        k1 = crane_rhs(0, x, u)
        k2 = crane_rhs(0, x + h / 2 * k1, u)
        k3 = crane_rhs(0, x + h / 2 * k2, u)
        k4 = crane_rhs(0, x + h * k3, u)
        x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return x


def test_cs_state_set_at_communication_point_is_used(crane_fmu, fmi_instance):
    cs = fmi_instance(crane_fmu, "CS").initialize()
    for _ in range(10):
        cs.do_step(0.01)
    x_new = np.array([0.3, -0.2, -1.2, 0.4, -0.3, 0.1])
    cs.set(STATE_NAMES, x_new)
    np.testing.assert_array_equal(cs.get(STATE_NAMES), x_new)
    np.testing.assert_allclose(cs.get(["s", "phi"]), [0.3, -1.2 + np.pi / 2], atol=1e-15)
    cs.set(["u"], [7.0])
    cs.do_step(0.01)
    expected = rk4_reference(x_new, 7.0, 1e-3, 10)
    np.testing.assert_allclose(cs.get(STATE_NAMES), expected, rtol=0, atol=1e-11)


@VERSIONS
def test_ignores_states_fmu_drops_state_writes(version, fmi_instance):
    path = build_test_fmu("ignores_states", version)
    md = read_model_description(str(path))
    assert md.modelExchange is None
    a = fmi_instance(path, "CS", "a").initialize()
    b = fmi_instance(path, "CS", "b").initialize()
    for inst in (a, b):
        inst.do_step(0.1)
    before = a.get(["x", "v"])
    a.set(["x", "v"], [5.0, 5.0])  # silently ignored
    np.testing.assert_array_equal(a.get(["x", "v"]), before)
    a.do_step(0.1)
    b.do_step(0.1)
    np.testing.assert_array_equal(a.get(["x", "v"]), b.get(["x", "v"]))


@VERSIONS
def test_no_states_fmu(version, fmi_instance):
    path = build_test_fmu("no_states", version)
    md = read_model_description(str(path))
    assert md.derivatives == [] and md.numberOfContinuousStates == 0
    me = fmi_instance(path, "ME").initialize()
    me.set(["u"], [3.5])
    assert me.get(["y"])[0] == 7.0
    np.testing.assert_array_equal(me.directional(["y"], ["u"], [1.0]), [2.0])
    cs = fmi_instance(path, "CS").initialize()
    cs.set(["u"], [-1.25])
    cs.do_step(0.1)
    assert cs.get(["y"])[0] == -2.5


@VERSIONS
def test_cs_only_fmu_without_fmu_state(version, fmi_instance, capsys):
    path = build_test_fmu("cs_only_no_state", version)
    md = read_model_description(str(path))
    assert md.modelExchange is None
    assert md.coSimulation.canGetAndSetFMUstate is False
    assert md.coSimulation.canSerializeFMUstate is False
    cs = fmi_instance(path, "CS").initialize()
    cs.do_step(0.1)
    with pytest.raises(FMICallException):
        cs.get_fmu_state()
    assert "get FMU state: not supported by this FMU" in capsys.readouterr().out


@VERSIONS
def test_no_directional_fmu(version, fmi_instance, capsys):
    path = build_test_fmu("no_directional", version)
    md = read_model_description(str(path))
    assert md.modelExchange is not None and md.coSimulation is not None
    assert not provides_directional(path, "ModelExchange")
    assert not provides_directional(path, "CoSimulation")
    m = fmi_instance(path, "ME").initialize()
    with pytest.raises(FMICallException):
        m.directional(["der(v)"], ["x"], [1.0])
    assert "directional derivatives are not provided by this FMU" in capsys.readouterr().out
    # the plant itself: v' = -omega^2 x - 2 zeta omega v + u
    m.set(["u"], [0.5])
    np.testing.assert_allclose(m.derivatives(0.0, [0.3, -0.2]), [-0.2, -4 * 0.3 - 2 * 0.1 * 2 * -0.2 + 0.5],
                               rtol=1e-15)


def test_setting_a_calculated_variable_is_an_error(crane_fmu, fmi_instance, capsys):
    m = fmi_instance(crane_fmu, "ME").initialize()
    with pytest.raises(FMICallException):
        m.set(["der(rev.w)"], [1.0])
    with pytest.raises(FMICallException):
        m.fmu.getReal([999]) if m.version == 2 else m.fmu.getFloat64([999])
    out = capsys.readouterr().out
    assert "der(rev.w)" in out and "calculated" in out
    assert "value reference 999 is not defined" in out


def test_cs_errors_name_the_problem(crane_fmu, fmi_instance, capsys):
    cs = fmi_instance(crane_fmu, "CS").initialize()
    with pytest.raises(FMICallException):
        cs.fmu.doStep(currentCommunicationPoint=1.0, communicationStepSize=0.01)
    assert "currentCommunicationPoint = 1 but the FMU is at t = 0" in capsys.readouterr().out
    cs.set(["cs_step"], [0.0])
    with pytest.raises(FMICallException):
        cs.do_step(0.01)
    assert "cs_step = 0 must be positive" in capsys.readouterr().out


@VERSIONS
def test_a_plant_reads_its_resources_from_the_folder_it_is_given(version, tmp_path, capfd):
    """reads_resources takes its gain k from resources/gain.txt (3.0) at instantiate, in the
    folder FMPy names (FMI 2: a percent-encoded file URI, here of a folder named with a space,
    '%' and '#'; FMI 3: the path); without the file, instantiate fails naming it."""
    import shutil

    from fmpy import extract
    from fmpy.fmi2 import FMU2Model
    from fmpy.fmi3 import FMU3Model

    path = build_test_fmu("reads_resources", version)
    md = read_model_description(str(path))
    where = extract(str(path), unzipdir=str(tmp_path / "un 50% #zipped"))
    cls = FMU2Model if version == 2 else FMU3Model
    fmu = cls(guid=md.guid, unzipDirectory=where,
              modelIdentifier=md.modelExchange.modelIdentifier, instanceName="plant")
    k = {v.name: v.valueReference for v in md.modelVariables}["k"]
    fmu.instantiate()
    assert (fmu.getReal if version == 2 else fmu.getFloat64)([k]) == [3.0]
    getattr(fmu, f"fmi{version}FreeInstance")(fmu.component)   # the library stays loaded
    (tmp_path / "un 50% #zipped" / "resources" / "gain.txt").unlink()
    with pytest.raises(Exception, match="Failed to instantiate"):
        fmu.instantiate()
    fmu.freeLibrary()
    assert (f"instantiate: cannot open the gain table {where}/resources/"
            in capfd.readouterr().out)
    shutil.rmtree(where)


def test_a_plant_reading_resources_under_a_long_folder_says_why_it_fails(tmp_path, capfd):
    """Under a folder whose path fills more than a log line of 1024 bytes, the model's
    message naming its missing gain table still ends with the reason (FMI 2 and FMI 3)."""
    from fmpy import extract
    from fmpy.fmi2 import FMU2Model
    from fmpy.fmi3 import FMU3Model

    for version, cls in ((2, FMU2Model), (3, FMU3Model)):
        path = build_test_fmu("reads_resources", version)
        md = read_model_description(str(path))
        where = extract(str(path), unzipdir=str(tmp_path.joinpath(f"v{version}",
                                                                  *["d" * 200] * 6)))
        (Path(where) / "resources" / "gain.txt").unlink()
        fmu = cls(guid=md.guid, unzipDirectory=where,
                  modelIdentifier=md.modelExchange.modelIdentifier, instanceName="plant")
        try:
            with pytest.raises(Exception, match="Failed to instantiate"):
                fmu.instantiate()
        finally:
            fmu.freeLibrary()
        line = next(line for line in capfd.readouterr().out.splitlines()
                    if "cannot open the gain table" in line)
        assert f"instantiate: cannot open the gain table {where}/resources/" in line, version
        assert line.endswith("gain.txt: No such file or directory"), (version, line[-200:])


def test_an_fmi2_plant_reading_resources_refuses_a_location_not_a_file_uri(capfd):
    from ctypes import byref

    from fmpy import extract
    from fmpy.fmi2 import FMU2Model, defaultCallbacks, fmi2False, fmi2ModelExchange

    path = build_test_fmu("reads_resources", 2)
    md = read_model_description(str(path))
    fmu = FMU2Model(guid=md.guid, unzipDirectory=extract(str(path)),
                    modelIdentifier=md.modelExchange.modelIdentifier, instanceName="plant")
    try:
        for location in ("http://example.org/resources", "file://somehost/resources",
                         "file:///a%2xb"):
            assert fmu.fmi2Instantiate(b"plant", fmi2ModelExchange, md.guid.encode(),
                                       location.encode(), byref(defaultCallbacks), fmi2False,
                                       fmi2False) is None
            assert (f"fmi2Instantiate: fmuResourceLocation {location} is not a local file URI "
                    f"(file:///path, percent-encoded)" in capfd.readouterr().out)
    finally:
        fmu.freeLibrary()


def test_fmi2_status_kinds_of_an_example_slave_answer_as_the_standard_says(fmi_instance, capfd):
    """FMI 2.0 section 4.2.3 on the Co-Simulation slave ``terminates`` (x' = 2 from 0; the
    model asks to terminate at x = 0.5, t = 0.25): fmi2LastSuccessfulTime is the time
    reached, the end of the last step or, after a step cut short with fmi2Discard, where the
    model terminated; fmi2Terminated tells whether it did; fmi2DoStepStatus and
    fmi2PendingStatus concern an asynchronous doStep, which this one never is, and every
    other pair is not defined: fmi2Discard with a message, under a log category the model
    description declares (FMI 2: logStatusDiscard and logStatusError)."""
    OK, DISCARD = 0, 2
    LAST, TERMINATED = 2, 3   # fmi2LastSuccessfulTime, fmi2Terminated
    path = build_test_fmu("terminates", 2)
    categories = [c.name for c in read_model_description(str(path)).logCategories]
    assert categories == ["logStatusDiscard", "logStatusError"]
    assert [c.name for c in read_model_description(
        str(build_test_fmu("terminates", 3))).logCategories] == ["logStatusError"]
    cs = fmi_instance(path, "CS").initialize()
    answers = [fmi2_status_table(cs.fmu)]
    cs.do_step(0.1)
    cs.do_step(0.1)
    answers.append(fmi2_status_table(cs.fmu))
    with pytest.raises(FMICallException) as info:
        cs.do_step(0.1)
    assert info.value.status == DISCARD
    answers.append(fmi2_status_table(cs.fmu))
    for answer, (last, terminated) in zip(answers, ((0.0, 0), (0.2, 0), (0.25, 1))):
        assert answer.pop(("fmi2GetRealStatus", LAST)) == (OK, pytest.approx(last, rel=1e-12))
        assert answer.pop(("fmi2GetBooleanStatus", TERMINATED)) == (OK, terminated)
        assert set(answer.values()) == {(DISCARD, None)}
    out = capfd.readouterr().out
    assert ("fmi2GetStatus(fmi2DoStepStatus): fmi2DoStep runs synchronously and never returns "
            "fmi2Pending, so there is no asynchronous step to report on") in out
    assert ("fmi2GetRealStatus(fmi2Terminated): not a status of fmi2GetRealStatus (it answers "
            "fmi2LastSuccessfulTime)") in out
    assert "fmi2GetIntegerStatus(fmi2DoStepStatus): FMI 2 defines no status for" in out
    assert "fmi2GetBooleanStatus: status kind 7 is not one of FMI 2's (0 to 3)" in out
