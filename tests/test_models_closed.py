"""A model or instance used after ``close()`` / ``free()`` raises a clear error.

Before, a call on a closed FMU model reached the freed FMU instance through the
kept C function bindings (the compiled core, the inputs' accessor) and crashed the
process with SIGSEGV; now every entry point raises ``FMUError("... is closed ...")``.
"""

from __future__ import annotations

import numpy as np
import pytest

from fmukf.errors import FMUError
from fmukf.filters import make_filter
from fmukf.fmu import FmuArchive, FmuInstance, load_fmu_model, read_description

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
