"""The crane's directional derivatives by column (``partials_by_column``) equal the full partials.

A unit seed makes the generic wrapper evaluate one column of the partials
(``model_partials_column``: one 3x3 solve); a seed with two nonzero entries takes
the full ``model_partials``. Linearity: ``J (e_i + 2 e_j) = J e_i + 2 J e_j`` must
hold to rounding, and the columns must match finite differences of the
derivatives.
"""

from ctypes import c_double

import numpy as np
import pytest

from fmukf.models import load_fmu_model


@pytest.fixture(scope="module", params=[2, 3], ids=["fmi2", "fmi3"])
def crane(request, crane_fmu2, crane_fmu3):
    model = load_fmu_model(crane_fmu2 if request.param == 2 else crane_fmu3)
    yield model
    model.close()


def _sens(inst, seed):
    n = inst.nx
    s = (c_double * n)(*seed)
    out = (c_double * n)()
    if inst.fmi3:
        inst._call("fmi3GetDirectionalDerivative", inst._component, inst._deriv_vrs, n,
                   inst._state_vrs, n, s, n, out, n)
    else:
        inst._call("fmi2GetDirectionalDerivative", inst._component, inst._deriv_vrs, n,
                   inst._state_vrs, n, s, out)
    return np.array(out[:])


def test_column_evaluation_equals_the_full_partials(crane):
    inst = crane._inst
    x = np.array([0.3, -0.2, np.deg2rad(-70), 0.4, np.deg2rad(15), -0.3])
    inst.set_time(0.0)
    inst.set_continuous_states(x)
    J = inst.state_jacobian()                          # unit seeds: column by column
    eye = np.eye(6)
    for i in range(6):
        j = (i + 1) % 6
        full = _sens(inst, eye[i] + 2.0 * eye[j])     # two nonzeros: the full partials
        np.testing.assert_allclose(full, J[:, i] + 2.0 * J[:, j], rtol=1e-14, atol=1e-14)
    # against central differences of the derivatives
    h = 1e-6
    for i in range(6):
        d = []
        for s in (1, -1):
            inst.set_continuous_states(x + s * h * eye[i])
            d.append(inst.get_derivatives())
        np.testing.assert_allclose(J[:, i], (d[0] - d[1]) / (2 * h), rtol=1e-6, atol=1e-8)
