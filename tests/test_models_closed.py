"""A model or instance used after ``close()`` / ``free()`` raises a clear error.

Before, a call on a closed FMU model reached the freed FMU instance through the
kept C function bindings (the compiled core, the inputs' accessor) and crashed the
process with SIGSEGV; now every entry point raises ``FMUError("... is closed ...")``.
"""

from __future__ import annotations

import os

import numpy as np
import pytest

from fmukf.errors import FMUError
from fmukf.filters import make_filter
from fmukf.fmu import FmuArchive, FmuInstance, read_description
from fmukf.models import load_fmu_model

CLOSED = r"is closed \(its FMU instance was freed\); load the model again to use it"


@pytest.mark.parametrize("mode", ["me", "cs", "cs-set-states"])
def test_every_call_on_a_closed_model_raises_is_closed(crane_fmu, mode, filter_path):
    model = load_fmu_model(crane_fmu, mode=mode, **({"step": 0.005} if mode != "me" else {}))
    x = model.initial_state
    flt = make_filter("ukf", model, x, np.full(6, 1e-4), np.full(6, 1e-6), np.full(2, 2.5e-5)) \
        if mode != "cs" else None
    x1 = model.propagate(x, [0.0], 0.0, 0.01)
    if flt is not None:
        flt.step(0.0, 0.01, [0.0], model.output(x1, [0.0], 0.01), [0.0])
    calls = model.n_fmu_calls
    model.close()
    model.close()  # idempotent
    assert model.n_fmu_calls >= calls  # still readable (the frees of saved states count)
    attempts = [lambda: model.propagate(x1, [0.0], 0.01, 0.02),
                lambda: model.propagate(np.tile(x1, (3, 1)), [0.0], 0.01, 0.02),
                lambda: model.output(x1, [0.0], 0.01),
                lambda: model.propagate_jacobian(x1, [0.0], 0.01, 0.02),
                lambda: model.output_jacobian(x1, [0.0], 0.01)]
    if flt is not None:  # the filter holds the compiled core bound to the freed instance
        attempts.append(lambda: flt.step(0.01, 0.02, [0.0], [0.0, 0.0], [0.0]))
    for attempt in attempts:
        with pytest.raises(FMUError, match=rf"^{crane_fmu.name} {CLOSED}$"):
            attempt()


def test_a_freed_instance_refuses_its_calls(crane_fmu):
    d = read_description(crane_fmu)
    with FmuArchive(crane_fmu) as archive:
        inst = FmuInstance(d, archive, "me")
        inst.setup(0.0)
        inst.exit_initialization()
        access = inst.make_real_access([v.value_reference for v in d.outputs])
        y = access.get()
        assert y.shape == (2,)
        inst.free()
        inst.free()
        for attempt in [inst.get_continuous_states, inst.get_derivatives, access.get,
                        lambda: access.set(y), lambda: inst.set_time(1.0),
                        lambda: inst.derivatives_batch(np.zeros((2, 6)), np.zeros((2, 6))),
                        inst.enter_event_mode, inst.get_fmu_state,
                        lambda: inst.make_real_access([0])]:
            with pytest.raises(FMUError, match=CLOSED):
                attempt()


def test_a_closed_isolated_model_says_it_is_closed_and_writes_nowhere(tmp_path):
    """After ``close()`` an isolated model's pipe is closed and its descriptor number free
    for the next file the process opens: a call must raise "is closed" without writing
    its request token to that number (which would land in the new file)."""
    from fmukf.examples import double_pendulum

    model = load_fmu_model(double_pendulum(), integrator="rk4", step=0.01, isolate=True)
    x = np.array([0.0, 0.0, -1.39, 0.0, 0.17, 0.0])
    assert model.propagate(x, [0.0], 0.0, 0.02).shape == (6,)
    fd = model._fd
    model.close()
    model.close()  # idempotent
    target = tmp_path / "opened-after-close.bin"
    reused = os.open(target, os.O_WRONLY | os.O_CREAT, 0o600)
    try:
        for attempt in [lambda: model.propagate(x, [0.0], 0.02, 0.04),
                        lambda: model.output(x, [0.0], 0.02),
                        lambda: model.propagate_jacobian(x, [0.0], 0.02, 0.04),
                        lambda: model.call(len, [1, 2])]:
            with pytest.raises(FMUError, match=r"^DoublePendulumCrane-\S+\.fmu is closed "
                                               r"\(its worker process was stopped\); load "
                                               r"the model again to use it$"):
                attempt()
    finally:
        os.close(reused)
    assert reused != fd or target.read_bytes() == b""
    assert target.read_bytes() == b""
