"""`fmukf simulate` is the truth generator: its defaults must be accurate on a chaotic plant.

The crane's double pendulum under a 20 N, 0.2 Hz sine for 10 s, with the input
held over each sample as simulate holds it, against SciPy's DOP853 at rtol 1e-12
on the independent sympy-derived equations of tests/crane_reference.py.
"""

from __future__ import annotations

import numpy as np
from scipy.integrate import solve_ivp

from crane_reference import STATE_NAMES, crane_rhs
from fmukf.simulate import simulate


def test_default_truth_of_the_crane_agrees_with_a_tight_reference_to_1e6(crane_fmu2):
    table = simulate(crane_fmu2, stop=10.0, sample_time=0.1,
                     inputs={"u": "sine(amplitude=20, frequency=0.2)"})
    times, u = table["time"], table["u"]
    X = np.column_stack([table[f"{n}:true"] for n in STATE_NAMES])
    x = X[0]
    reference = [x]
    for k in range(1, times.size):
        sol = solve_ivp(crane_rhs, (times[k - 1], times[k]), x, args=(u[k - 1],),
                        method="DOP853", rtol=1e-12, atol=1e-12)
        x = sol.y[:, -1]
        reference.append(x)
    error = np.abs(X - np.array(reference)).max(axis=0)
    assert np.all(error < 1e-6), dict(zip(STATE_NAMES, error))
    # the plant really is sensitive: the old default (rtol 1e-8) missed by more than 1e-6
    loose = simulate(crane_fmu2, stop=10.0, sample_time=0.1, rtol=1e-8, atol=1e-10,
                     inputs={"u": "sine(amplitude=20, frequency=0.2)"})
    X_loose = np.column_stack([loose[f"{n}:true"] for n in STATE_NAMES])
    assert np.abs(X_loose - np.array(reference)).max() > 1e-6
