"""CompletedIntegratorStep in the Model Exchange plant: step events, counters, the flag.

The test FMU ``completed_step`` integrates ``x' = 1``; its CompletedIntegratorStep
asks for an event iteration at the first completed step with ``x >= 0.5``, which
resets ``x := 0``. With a fixed step the reset therefore happens at the first
grid time ``t_r = k / n >= 0.5 - x0`` (``n`` sub-steps on ``[0, 1]``), and
``x(1) = 1 - t_r`` when no second reset follows. The FMU counts its resets and
its CompletedIntegratorStep calls (outputs ``reset_count``,
``completed_step_count``).
"""

from __future__ import annotations

import math
import re

import numpy as np
import pytest
from conftest import build_test_fmu, replace_in_description
from crane_reference import X0

from fmukf.errors import FMUError
from fmukf.fmu import read_description
from fmukf.models import load_fmu_model
from fmukf.integrators import Cvode, substeps

VERSIONS = pytest.mark.parametrize("fmi_version", [2, 3], ids=["fmi2", "fmi3"])


def _reset_time(h: float, x0: float, t0: float = 0.0, t1: float = 1.0) -> float | None:
    """First time ``t0 + k (t1 - t0) / n`` of the sub-step grid with ``x0 + k (t1 - t0) / n >= 1/2``.

    ``n = ceil((t1 - t0) / h)`` as in :func:`fmukf.integrators.substeps`; ``None``
    if the grid ends before. The ``1e-9`` absorbs rounding where a grid point
    hits ``x = 1/2`` exactly (the FMU tests ``x >= 1/2 - 1e-10``).
    """
    n = math.ceil((t1 - t0) / h - 1e-9)
    k = math.ceil((0.5 - x0) * n / (t1 - t0) - 1e-9)
    return t0 + k * (t1 - t0) / n if k <= n else None


def _closed_form(h: float, x0: float, t1: float = 1.0) -> tuple[float, list[float]]:
    """``(x(t1), reset times)``: each reset restarts the grid at the reset time with x = 0."""
    t, x, resets = 0.0, x0, []
    while (t_r := _reset_time(h, x, t, t1)) is not None:
        t, x = t_r, 0.0
        resets.append(t_r)
        if t_r >= t1:
            break
    return x + (t1 - t), resets


def _spy_completed_steps(model, monkeypatch) -> list[float]:
    """Record the time of every CompletedIntegratorStep call the plant makes."""
    inst = model._inst
    real = inst.completed_integrator_step
    times: list[float] = []

    def spy(no_set_fmu_state_prior: bool = True):
        # the plant restores snapshots, so it must not promise the opposite
        assert no_set_fmu_state_prior is (model._snapshot is None)
        times.append(inst.time)
        return real(no_set_fmu_state_prior)

    monkeypatch.setattr(inst, "completed_integrator_step", spy)
    return times


@VERSIONS
def test_flag_is_read_for_both_versions(fmi_version, crane_fmu2, crane_fmu3):
    assert read_description(build_test_fmu("completed_step", fmi_version)) \
        .me_capabilities.needs_completed_integrator_step
    for name in ("thermostat", "bouncing_ball"):
        d = read_description(build_test_fmu(name, fmi_version))
        assert not d.me_capabilities.needs_completed_integrator_step
        assert not d.cs_capabilities.needs_completed_integrator_step
    crane = {2: crane_fmu2, 3: crane_fmu3}[fmi_version]
    assert not read_description(crane).capabilities.needs_completed_integrator_step


@pytest.mark.parametrize("fmi_version, attribute, needs", [
    (2, "", True),                    # FMI 2 default: the call is needed
    (2, ' completedIntegratorStepNotNeeded="true"', False),
    (2, ' completedIntegratorStepNotNeeded="0"', True),
    (3, "", False),                   # FMI 3 default: not needed
    (3, ' needsCompletedIntegratorStep="1"', True),
])
def test_flag_defaults_of_the_standard(fmi_version, attribute, needs, tmp_path):
    name = "completedIntegratorStepNotNeeded" if fmi_version == 2 else \
        "needsCompletedIntegratorStep"
    value = "false" if fmi_version == 2 else "true"
    path = replace_in_description(build_test_fmu("completed_step", fmi_version), tmp_path / "m.fmu",
                           f' {name}="{value}"', attribute)
    assert read_description(path).me_capabilities.needs_completed_integrator_step is needs


@VERSIONS
@pytest.mark.parametrize("integrator, h", [("rk4", 0.04), ("euler", 1 / 7), ("radau5", 0.045)])
def test_fixed_step_reset_at_the_first_grid_time_past_the_threshold(fmi_version, integrator, h,
                                                                    monkeypatch):
    path = build_test_fmu("completed_step", fmi_version)
    model = load_fmu_model(path, integrator=integrator, step=h)
    assert model.needs_completed_integrator_step
    calls = _spy_completed_steps(model, monkeypatch)
    x_end, (t_r,) = _closed_form(h, 0.0)
    x1 = model.advance([0.0], None, 0.0, 1.0)
    assert x1[0] == pytest.approx(x_end, abs=1e-12) and x_end == pytest.approx(1.0 - t_r)
    assert len(model.last_event_times) == 1
    assert model.last_event_times[0] == pytest.approx(t_r, abs=1e-14)
    # one call per sub-step: [0, t_r] and [t_r, 1] each on their own grid
    n_steps = len(substeps(0.0, t_r, h)) - 1 + len(substeps(t_r, 1.0, h)) - 1
    assert len(calls) == n_steps == math.ceil(1 / h - 1e-9)
    np.testing.assert_allclose(calls, np.concatenate([substeps(0.0, t_r, h)[1:],
                                                      substeps(t_r, 1.0, h)[1:]]),
                               rtol=0, atol=1e-15)
    # the FMU's own counters (its state after advance): one reset, n_steps calls
    y = model.output(x1, None, 1.0)
    assert y[1] == 1.0 and y[2] == n_steps


@VERSIONS
def test_batch_members_reset_independently(fmi_version):
    h = 0.04
    model = load_fmu_model(build_test_fmu("completed_step", fmi_version), step=h)
    x0 = np.array([[0.0], [0.3], [0.45], [0.1]])
    restores = model.n_state_restores
    batch = model.propagate(x0, None, 0.0, 1.0)
    assert model.n_state_restores - restores == len(x0)
    expected = [_closed_form(h, x) for (x,) in x0]
    assert [len(r) for _, r in expected] == [1, 2, 2, 2]
    np.testing.assert_allclose(batch[:, 0], [x for x, _ in expected], rtol=0, atol=1e-12)
    single = []
    for x, (_, resets) in zip(x0, expected):
        single.append(model.propagate(x, None, 0.0, 1.0))
        np.testing.assert_allclose(model.last_event_times, resets, rtol=0, atol=1e-14)
    assert np.array_equal(batch, np.array(single))
    # an event iteration at the end of an interval: x reaches 0.5 exactly at t1 = 0.5
    np.testing.assert_allclose(model.propagate([0.0], None, 0.0, 0.5), [0.0], atol=1e-15)
    assert model.last_event_times == pytest.approx((0.5,), abs=1e-15)


@VERSIONS
def test_cvode_resets_within_one_step_of_the_threshold(fmi_version, monkeypatch):
    model = load_fmu_model(build_test_fmu("completed_step", fmi_version), integrator="cvode",
                           rtol=1e-10, atol=1e-12)
    calls = _spy_completed_steps(model, monkeypatch)
    x1 = model.propagate([0.0], None, 0.0, 1.0)
    (t_r,) = model.last_event_times
    i = calls.index(t_r)
    assert calls[i - 1] < 0.5 <= t_r      # the first completed step at or past x = 0.5
    assert x1[0] == pytest.approx(1.0 - t_r, abs=1e-9)
    bounded = load_fmu_model(build_test_fmu("completed_step", fmi_version),
                             integrator=Cvode(rtol=1e-10, atol=1e-12, max_step=0.01))
    bounded.propagate([0.0], None, 0.0, 1.0)
    assert 0.5 <= bounded.last_event_times[0] <= 0.5 + 0.01 + 1e-12


@VERSIONS
def test_termination_from_completed_step_names_time_and_state(fmi_version):
    """With max_resets = 1 the second crossing (x = 0.52 at t = 1.04, h = 0.04) terminates."""
    model = load_fmu_model(build_test_fmu("completed_step", fmi_version), step=0.04,
                           parameters={"max_resets": 1.0})
    with pytest.raises(FMUError, match=r"CompletedStep.*terminate the simulation in "
                                       r"CompletedIntegratorStep at t = ") as err:
        model.propagate([0.0], None, 0.0, 1.2)
    m = re.search(r"at t = (\S+) \(state \[(\S+)\]\)", str(err.value))
    assert float(m.group(1)) == pytest.approx(1.04, abs=1e-14)
    assert float(m.group(2)) == pytest.approx(0.52, abs=1e-14)


@VERSIONS
def test_fmus_that_do_not_need_it_are_never_called(fmi_version, monkeypatch):
    # no discrete state: the batched path (one integrate call for all members)
    oscillator = load_fmu_model(build_test_fmu("no_directional", fmi_version), step=1e-2)
    # discrete state: member by member, with events
    thermostat = load_fmu_model(build_test_fmu("thermostat", fmi_version), step=1e-2)
    for model, X in ((oscillator, np.array([[1.0, -0.5], [0.2, 0.3]])),
                     (thermostat, np.array([[2.0], [5.9], [7.0]]))):
        assert not model.needs_completed_integrator_step
        calls = _spy_completed_steps(model, monkeypatch)
        model.propagate(X, np.zeros(model.nu), 0.0, 2.0)
        assert calls == []


def test_crane_batch_path_is_the_integrator_on_the_batch(crane_fmu):
    """Without the need, one integrate call over the whole batch, no per-step hook."""
    from fmukf.integrators import ClassicRK4

    model = load_fmu_model(crane_fmu, step=1e-3)
    rng = np.random.default_rng(3)
    X = X0 + 0.05 * rng.standard_normal((4, 6))
    batch = model.propagate(X, [1.5], 0.0, 0.2)
    model._u_access.set(np.array([1.5]))
    direct = ClassicRK4(step=1e-3).integrate(model._rhs, 0.0, 0.2, X).X
    assert np.array_equal(batch, direct)


@VERSIONS
def test_co_simulation_resets_on_its_internal_grid(fmi_version, fmi_instance):
    """In Co-Simulation the FMU calls its own hook after each internal RK4 step (cs_step)."""
    cs = fmi_instance(build_test_fmu("completed_step", fmi_version), "CS")
    cs.initialize(values={"cs_step": 0.04})
    cs.do_step(1.0)
    x, resets, calls = cs.get(["x", "reset_count", "completed_step_count"])
    assert x == pytest.approx(1.0 - _reset_time(0.04, 0.0), abs=1e-12)
    assert resets == 1 and calls == 25
