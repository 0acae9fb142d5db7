"""Declared and working: optional capabilities are probed at load and fall back with one notice.

Each test FMU claims something it does not do (tests/fmus/<name>/plant.toml); the
numbers come from closed forms of the damped oscillator
``x' = v, v' = -omega^2 x - 2 zeta omega v + u`` (omega = 2, zeta = 0.1) and of the
thermostat's phases, never from the FMU under test.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest
import scipy.linalg

from conftest import build_test_fmu
from fmukf.errors import FMUError
from fmukf.fmu.probe import FmuCapabilityWarning
from fmukf.models import load_fmu_model
from fmukf.simulate import simulate

A_OSC = np.array([[0.0, 1.0], [-4.0, -0.4]])
B_OSC = np.array([0.0, 1.0])


def _load(name: str, fmi_version: int, **kwargs):
    """``(model, [capability warnings])`` for the test FMU ``name``."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        model = load_fmu_model(build_test_fmu(name, fmi_version), **kwargs)
    return model, [str(w.message) for w in caught if w.category is FmuCapabilityWarning]


def _oscillator_step(x, u, t):
    """Exact ``x(t)`` of the oscillator from ``x`` with ``u`` held (augmented expm)."""
    M = np.zeros((3, 3))
    M[:2, :2], M[:2, 2] = A_OSC, B_OSC
    E = scipy.linalg.expm(M * t)
    return E[:2, :2] @ x + E[:2, 2] * u


@pytest.mark.parametrize("fmi_version", [2, 3])
@pytest.mark.parametrize("name, why", [
    ("directional_error", r"GetDirectionalDerivative returned status 3 \(Error\)"),
    ("directional_wrong", r"GetDirectionalDerivative disagrees with finite differences"),
])
@pytest.mark.parametrize("integrator", ["rk4", "radau5", "cvode"])
def test_broken_directional_derivatives_fall_back_to_finite_differences(fmi_version, name, why,
                                                                        integrator):
    options = dict(step=1e-3) if integrator != "cvode" else dict(rtol=1e-10, atol=1e-12)
    model, notes = _load(name, fmi_version, integrator=integrator, **options)
    assert len(notes) == 1, notes
    assert f"fmi{fmi_version}GetDirectionalDerivative" in notes[0]
    import re
    assert re.search(why, notes[0]) and "finite differences" in notes[0]
    # what fmukf does about it, and whether the user must act
    assert notes[0].endswith("fmukf does not use them and takes every Jacobian (integrator, "
                             "Newton, EKF sensitivities, outputs) by finite differences "
                             "instead, which costs more FMU calls, not accuracy: nothing to "
                             "do, unless you can fix the FMU's directional derivatives")
    assert not model.uses_directional_derivatives
    x, u = np.array([1.0, -0.5]), 0.3
    x1 = model.propagate(x, [u], 0.0, 0.5)       # CVODE / Newton without the FMU's Jacobian
    np.testing.assert_allclose(x1, _oscillator_step(x, u, 0.5), rtol=0, atol=1e-7)
    _, F = model.propagate_jacobian(x, [u], 0.0, 0.5)
    np.testing.assert_allclose(F, scipy.linalg.expm(A_OSC * 0.5), rtol=0, atol=1e-6)
    _, H = model.output_jacobian(x, [u], 0.0)
    np.testing.assert_allclose(H, [[1.0, 0.0]], atol=1e-8)   # the wrong FMU claims [2, 0]
    model.close()


def test_working_directional_derivatives_pass_the_probe(crane_fmu):
    model, notes = _load("no_directional", 2)   # a control: declares none, so no notice
    assert notes == [] and not model.uses_directional_derivatives
    with warnings.catch_warnings():
        warnings.simplefilter("error", FmuCapabilityWarning)
        crane = load_fmu_model(crane_fmu, integrator="cvode")
    assert crane.uses_directional_derivatives


def _thermostat_truth(t: np.ndarray) -> np.ndarray:
    """Heating from 4.5 K towards P/k = 10 K until T_high = 6 K, then cooling towards 0."""
    P, k, T0, T_high = 5.0, 0.5, 4.5, 6.0
    t_off = -np.log((T_high - P / k) / (T0 - P / k)) / k
    heating = P / k + (T0 - P / k) * np.exp(-k * t)
    cooling = T_high * np.exp(-k * (t - t_off))
    return np.where(t <= t_off, heating, cooling)


@pytest.mark.parametrize("fmi_version", [2, 3])
@pytest.mark.parametrize("name, declared", [("state_error", True), ("no_fmu_state", False)])
def test_fmu_state_declared_but_failing_or_absent(fmi_version, name, declared):
    model, notes = _load(name, fmi_version, step=1e-3)
    assert len(notes) == 1, notes          # one line per load, saying why and what is lost
    state_call = "fmi3GetFMUState" if fmi_version == 3 else "fmi2GetFMUstate"
    assert (f"canGetAndSetFMUstate is declared but {state_call} returned status 3"
            in notes[0]) is declared
    assert "cannot be restored per sigma point or follow the filter's estimate" in notes[0]
    assert not model.has_working_fmu_state
    model.close()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FmuCapabilityWarning)
        table = simulate(build_test_fmu(name, fmi_version), stop=2.0, sample_time=0.05)
    np.testing.assert_allclose(table["T:true"], _thermostat_truth(table["time"]), rtol=0,
                               atol=1e-6)


@pytest.mark.parametrize("fmi_version", [2, 3])
def test_cs_only_without_fmu_state_simulates_but_refuses_a_filter(fmi_version):
    path = build_test_fmu("cs_only_no_state", fmi_version)
    table = simulate(path, stop=1.0, sample_time=0.1, inputs={"u": 0.5})
    x = np.array([1.0, 0.0])
    for k in range(1, table["time"].size):
        x = _oscillator_step(x, 0.5, 0.1)
        np.testing.assert_allclose([table["x:true"][k], table["v:true"][k]], x, atol=1e-9)
    with pytest.raises(FMUError) as err:
        load_fmu_model(path, mode="cs-set-states")
    msg = str(err.value)
    assert "Co-Simulation without a working FMU state (canGetAndSetFMUstate is false)" in msg
    assert "mode='me'" in msg and "canGetAndSetFMUstate=\"true\"" in msg
    assert "mode='cs-set-states'" in msg


@pytest.mark.parametrize("fmi_version", [2, 3])
def test_failing_completed_integrator_step_is_dropped_with_one_notice(fmi_version):
    """The ramp x' = rate = 1 of tests/fmus/completed_step resets to 0 at the first completed
    step with x >= 0.5; with CompletedIntegratorStep failing there is no step event, so
    x(t) = t, and the notice comes once."""
    model, notes = _load("completed_step_error", fmi_version, step=0.01)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        x1 = model.propagate([0.0], None, 0.0, 1.0)
        x2 = model.propagate(x1, None, 1.0, 1.5)
    notes += [str(w.message) for w in caught if w.category is FmuCapabilityWarning]
    assert len(notes) == 1 and "CompletedIntegratorStep is declared as needed but" in notes[0]
    np.testing.assert_allclose([x1[0], x2[0]], [1.0, 1.5], rtol=0, atol=1e-12)
    model.close()
