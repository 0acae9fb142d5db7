"""The anti-sway example: LQR on the crane FMU's linearization, fed by the Estimator."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "crane_antisway.py"


@pytest.fixture(scope="module")
def example():
    spec = importlib.util.spec_from_file_location("crane_antisway", EXAMPLE)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_closed_loop_moves_1_m_and_kills_the_sway(example, tmp_path):
    m = example.main(tmp_path / "out")
    # the trolley reaches its set point ...
    assert m["final_position_error"] < 0.05, m
    # ... and after 10 s the load swings less than 10 % as much as without anti-sway control
    assert m["sway_amplitude_uncontrolled"] > 0.1, m  # the comparison really swings
    assert m["sway_ratio"] < 0.1, m
    # the controller ran on estimates that track the truth
    assert m["estimation_rmse_after_settling"] < 0.2, m
    png = Path(m["plot"])
    assert png.parent == tmp_path / "out"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_lqr_design_on_the_fmu_linearization_is_stable(example):
    from fmukf.examples import double_pendulum
    from fmukf.models import load_fmu_model

    model = load_fmu_model(double_pendulum(), integrator="rk4", step=example.SAMPLE_TIME / 10)
    x_eq = example.hanging_equilibrium(model)
    F, G = example.linearize(model, x_eq, example.SAMPLE_TIME)
    # the undamped crane is marginally stable: its discrete poles lie on the unit circle
    assert np.max(np.abs(np.linalg.eigvals(F))) == pytest.approx(1.0, abs=1e-3)
    names = model.state_names
    Q = np.diag([example.ANTI_SWAY_WEIGHTS[n] for n in names])
    K = example.lqr(F, G, Q, np.array([[example.FORCE_WEIGHT]]))
    assert np.max(np.abs(np.linalg.eigvals(F - G @ K))) < 0.99
    # K is the minimiser of the Riccati cost: J(K) = x0' P x0 is below that of a perturbed gain
    import scipy.linalg

    def cost(gain):
        Acl = F - G @ gain
        Qk = Q + gain.T * example.FORCE_WEIGHT @ gain
        return np.trace(scipy.linalg.solve_discrete_lyapunov(Acl.T, Qk))

    assert cost(K) < cost(1.05 * K) and cost(K) < cost(0.95 * K)
