"""The version adapter: numpy calls on FMI 2 and 3 instances, FMU state, the error choke point."""

from __future__ import annotations

import numpy as np
import pytest
from crane_reference import X0, crane_jacobian, crane_rhs
from fmpy.fmi1 import FMICallException
from scipy.integrate import solve_ivp

from fmukf.errors import FMICallError
from fmukf.fmu import FmuArchive, FmuInstance, read_description


@pytest.fixture
def me_instance(crane_fmu):
    d = read_description(crane_fmu)
    archive = FmuArchive(crane_fmu)
    inst = FmuInstance(d, archive, "me")
    inst.setup(0.0)
    inst.exit_initialization()
    inst.event_iteration()
    inst.enter_continuous_time_mode()
    yield inst
    inst.free()
    archive.close()


def test_states_derivatives_and_directional_jacobian(me_instance):
    inst = me_instance
    np.testing.assert_array_equal(inst.get_continuous_states(), X0)
    x = X0 + np.array([0.3, -0.1, 0.2, 0.5, -0.4, 0.1])
    inst.set_time(1.5)
    vr_u = inst.description.variables["u"].value_reference
    inst.set_reals([vr_u], [4.0])
    inst.set_continuous_states(x)
    np.testing.assert_allclose(inst.get_derivatives(), crane_rhs(1.5, x, 4.0), rtol=1e-12,
                               atol=1e-12)
    A, _ = crane_jacobian(x, 4.0)
    np.testing.assert_allclose(inst.state_jacobian(), A, rtol=1e-10, atol=1e-10)
    d = inst.description
    y = inst.get_reals([v.value_reference for v in d.outputs])
    np.testing.assert_allclose(y, [x[0], x[2] + np.pi / 2], atol=1e-15)


def test_fmu_state_snapshot_and_serialization_round_trip(me_instance):
    inst = me_instance
    xa = X0 + 0.25
    inst.set_continuous_states(xa)
    snap = inst.get_fmu_state()
    blob = inst.serialize_fmu_state(snap)
    assert isinstance(blob, bytes) and len(blob) > 0
    inst.set_continuous_states(X0)
    inst.set_fmu_state(snap)
    np.testing.assert_array_equal(inst.get_continuous_states(), xa)
    inst.set_continuous_states(X0)
    restored = inst.deserialize_fmu_state(blob)
    inst.set_fmu_state(restored)
    np.testing.assert_array_equal(inst.get_continuous_states(), xa)
    inst.free_fmu_state(snap)
    inst.free_fmu_state(restored)


def test_fmi_error_carries_function_time_state_and_log(me_instance):
    inst = me_instance
    inst.set_time(0.5)
    inst.set_continuous_states(X0)
    inst.member = 3
    vr_s = inst.description.variables["s"].value_reference
    with pytest.raises(FMICallError) as err:
        inst.set_reals([vr_s], [1.0])  # an output is calculated: the FMU refuses it
    e = err.value
    assert e.function == "SetReal" or e.function == "SetFloat64"
    assert e.time == 0.5 and e.member == 3
    np.testing.assert_array_equal(e.state, X0)
    assert "cannot be set" in str(e) and "batch member 3" in str(e)
    with pytest.raises(FMICallError, match="not a state serialized"):
        inst.deserialize_fmu_state(b"\x00" * 8)


def test_cs_do_step_and_wrong_communication_point(crane_fmu):
    d = read_description(crane_fmu)
    with FmuArchive(crane_fmu) as archive:
        inst = FmuInstance(d, archive, "cs")
        inst.setup(0.0)
        inst.exit_initialization()
        states = inst.make_real_access([v.value_reference for v in d.states])
        np.testing.assert_array_equal(states.get(), X0)
        inst.do_step(0.0, 0.1)
        # the crane's own RK4 (cs_step 1 ms, u = 0) against SciPy on the sympy equations
        ref = solve_ivp(crane_rhs, (0.0, 0.1), X0, args=(0.0,), method="DOP853", rtol=1e-12,
                        atol=1e-12).y[:, -1]
        np.testing.assert_allclose(states.get(), ref, rtol=0, atol=1e-8)
        with pytest.raises(FMICallError, match=r"DoStep.*currentCommunicationPoint"):
            inst.do_step(0.5, 0.1)
        inst.free()


def test_freed_fmi2_instances_leave_fmpy_logging_intact(crane_fmu2, fmi_instance, capsys):
    """FMI 2 log messages go through FMPy's one process-wide formatting proxy: an
    fmukf instance that has been freed must not leave it pointing at freed memory,
    so a plain FMPy instance logging an error afterwards still prints it."""
    import gc

    d = read_description(crane_fmu2)
    for _ in range(3):
        inst = FmuInstance(d, FmuArchive(crane_fmu2), "me")
        del inst
        gc.collect()
    plain = fmi_instance(crane_fmu2, "ME").initialize()
    with pytest.raises(FMICallException):
        plain.set(["der(rev.w)"], [1.0])
    assert "der(rev.w)" in capsys.readouterr().out


def test_fmu_messages_reach_fmukf_after_fmpy_was_given_another_logger():
    """``fmpy.simulate_fmu(..., logger=)`` points FMPy's one process-wide formatting proxy
    at the caller's logger; an fmukf instance made afterwards still gets its FMU's own
    messages: gain_fixed logs why it refuses a fixed parameter after initialization,
    and the error names it (where the proxy stayed on the caller's logger, the error said
    'no log message')."""
    from conftest import build_test_fmu
    from fmpy import simulate_fmu

    from fmukf.models import load_fmu_model

    fmu = build_test_fmu("gain_fixed", 2)
    load_fmu_model(fmu, integrator="rk4", step=0.01).close()   # fmukf's logger in place
    simulate_fmu(str(fmu), stop_time=0.1, logger=lambda *args: None)
    with load_fmu_model(fmu, integrator="rk4", step=0.01) as plain:
        with pytest.raises(FMICallError, match="fixed parameter"):
            plain._inst.set_reals([plain.description.variables["b"].value_reference], [1.0])
