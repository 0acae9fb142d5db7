"""Co-Simulation FMUs as plants: FMU state + doStep, and the opt-in written-states mode."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
import scipy.linalg
from conftest import build_test_fmu
from crane_reference import X0

from fmukf.errors import FMUError
from fmukf.models import load_fmu_model
from fmukf.models.fmu_cs import FmuCSModel

DT = 0.1


def _u(k: int) -> float:
    return 20.0 * np.sin(0.7 * k * DT) * np.exp(-0.1 * k * DT)


def _simulate(model, x0, n: int = 100, batch: int = 1) -> np.ndarray:
    """Chain ``n`` samples; with ``batch > 1`` each step also carries perturbed members."""
    x = np.asarray(x0, dtype=float)
    out = [x]
    for k in range(n):
        if batch > 1:
            X = x + 1e-3 * np.arange(batch)[:, None]
            x = model.propagate(X, [_u(k)], k * DT, (k + 1) * DT)[0]
        else:
            x = model.propagate(x, [_u(k)], k * DT, (k + 1) * DT)
        out.append(x)
    return np.array(out)


def test_cs_with_fmu_state_and_written_states_match_me(crane_fmu):
    me = _simulate(load_fmu_model(crane_fmu, mode="me", step=1e-3), X0)
    cs = load_fmu_model(crane_fmu, mode="cs")
    assert isinstance(cs, FmuCSModel) and not cs.write_states
    traj_cs = _simulate(cs, cs.initial_state)
    # the crane's own CS solver is RK4 with its cs_step (1e-3 by default), as the ME run
    assert np.abs(traj_cs - me).max() < 1e-9
    assert cs.n_state_restores == 100
    written = load_fmu_model(crane_fmu, mode="cs-set-states")
    traj_w = _simulate(written, X0, batch=3)  # perturbed members must not disturb member 0
    assert np.abs(traj_w - me).max() < 1e-9
    y = written.output(traj_w[-1], [0.0], 10.0)
    np.testing.assert_allclose(y, [traj_w[-1, 0], traj_w[-1, 2] + np.pi / 2], atol=1e-14)


def test_cs_batch_equals_member_by_member_with_written_states(crane_fmu2):
    model = load_fmu_model(crane_fmu2, mode="cs-set-states")
    X = X0 + 0.05 * np.random.default_rng(3).standard_normal((5, 6))
    batch = model.propagate(X, [1.0], 0.0, 0.3)
    single = np.array([model.propagate(x, [1.0], 0.0, 0.3) for x in X])
    assert np.array_equal(batch, single)
    me = load_fmu_model(crane_fmu2, step=1e-3).propagate(X, [1.0], 0.0, 0.3)
    assert np.abs(batch - me).max() < 1e-10


def test_cs_fmu_state_mode_refuses_states_it_did_not_produce(crane_fmu2):
    model = load_fmu_model(crane_fmu2, mode="cs")
    with pytest.raises(FMUError, match=r"cannot be set to x = .*cs-set-states"):
        model.propagate(X0 + 0.01, [0.0], 0.0, 0.1)


@pytest.mark.parametrize("fmi_version", [2, 3])
def test_cs_only_fmu_closed_form(fmi_version):
    """Damped oscillator, written states, against expm of the linear system."""
    path = build_test_fmu("ignores_states", fmi_version)
    model = load_fmu_model(path, mode="cs")  # FMU state: states it produced itself
    A = np.array([[0.0, 1.0], [-4.0, -0.4]])
    x = model.initial_state
    for k in range(10):
        x = model.propagate(x, [0.0], 0.1 * k, 0.1 * (k + 1))
    np.testing.assert_allclose(x, scipy.linalg.expm(A * 1.0) @ [1.0, 0.0], rtol=0, atol=1e-8)


@pytest.mark.parametrize("fmi_version", [2, 3])
def test_fmu_ignoring_written_states_is_named(fmi_version):
    model = load_fmu_model(build_test_fmu("ignores_states", fmi_version), mode="cs-set-states")
    with pytest.raises(FMUError) as err:
        model.propagate([0.3, -0.2], [0.0], 0.0, 0.1)
    msg = str(err.value)
    assert "ignored the states written" in msg
    assert "x (wrote 0.3, read back 1.0)" in msg and "v (wrote -0.2, read back 0.0)" in msg


@pytest.mark.parametrize("fmi_version", [2, 3])
def test_cs_only_without_fmu_state_is_rejected(fmi_version):
    path = build_test_fmu("cs_only_no_state", fmi_version)
    with pytest.raises(FMUError, match=r"without a working FMU state.*cs-set-states"):
        load_fmu_model(path, mode="cs-set-states")
    # plain Co-Simulation continues its own trajectory (simulation), but cannot be moved
    with load_fmu_model(path) as model:
        x1 = model.propagate(model.initial_state, [0.0], 0.0, 0.1)
        model.propagate(x1, [0.0], 0.1, 0.2)
        with pytest.raises(FMUError, match="only states it produced itself can be continued"):
            model.propagate(x1 + 0.01, [0.0], 0.2, 0.3)
    with pytest.raises(FMUError, match="does not provide Model Exchange"):
        load_fmu_model(path, mode="me")


def test_cs_mode_warns_about_an_ignored_integrator(crane_fmu2):
    with pytest.warns(UserWarning, match="own solver"):
        load_fmu_model(crane_fmu2, mode="cs", integrator="rk4")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        load_fmu_model(crane_fmu2, mode="cs", integrator="fmu")


@pytest.mark.parametrize("fmi_version", [2, 3])
def test_termination_inside_a_step_is_an_error_not_a_short_step(fmi_version):
    """x' = 2 from 0 terminates at x = 0.5, t = 0.25: a doStep over it must fail, naming
    the termination, instead of returning the state at 0.25 as if it were at t1."""
    model = load_fmu_model(build_test_fmu("terminates", fmi_version), mode="cs")
    x = model.propagate(model.initial_state, None, 0.0, 0.2)
    np.testing.assert_allclose(x, [0.4], rtol=0, atol=1e-14)
    with pytest.raises(FMUError, match=r"terminat.*at t = 0\.25"):
        model.propagate(x, None, 0.2, 0.3)
