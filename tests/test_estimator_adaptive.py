"""Unscented filters on an adaptive integrator (CVODE): the sigma-point spread matters.

CVODE integrating member by member picks its own steps for every sigma point, so each
propagated point carries integration noise of the order of the tolerances; the
sigma-point weights (about 1 / (n alpha^2), 1.7e5 for the crane's n = 6 at the
default alpha = 1e-3) amplify it into the mean and covariance. CVODE's default,
the batch as one system, gives all sigma points the same steps, so the error is a
smooth function of the state and cancels in the weighted sums like RK4's.
Reference: the same filter on RK4 with a 1 ms step.
"""

from __future__ import annotations

import shutil
import warnings
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from fmukf.estimator import Estimator
from fmukf.simulate import simulate
from fmukf.spec import ADAPTIVE_ALPHA, FilterSpec

DT = 0.02


@pytest.fixture(scope="module")
def crane(tmp_path_factory) -> Path:
    from fmukf.examples import double_pendulum

    return Path(shutil.copy(double_pendulum(), tmp_path_factory.mktemp("crane") / "crane.fmu"))


@pytest.fixture(scope="module")
def data(crane):
    return simulate(crane, stop=1.0, sample_time=DT, seed=1, noise={"s": 0.005, "phi": 0.005},
                    inputs={"u": "prbs(amplitude=5, period=0.5, seed=2, order=5)"})


def test_generated_cvode_spec_widens_the_sigma_points(crane, tmp_path):
    spec = FilterSpec.from_fmu(crane, algorithm="ukf", sample_time=DT, integrator="cvode")
    assert spec.options == {"alpha": ADAPTIVE_ALPHA}
    text = spec.to_toml(tmp_path)
    assert f"alpha = {ADAPTIVE_ALPHA}" in text and "with cvode use alpha >= 0.1" in text
    assert FilterSpec.from_toml(text, base_dir=tmp_path).options == {"alpha": ADAPTIVE_ALPHA}
    for algorithm, integrator in (("ukf", "rk4"), ("ekf", "cvode"), ("ukf-sr", "radau5")):
        assert FilterSpec.from_fmu(crane, algorithm=algorithm, sample_time=DT,
                                   integrator=integrator).options == {}
    assert FilterSpec.from_fmu(crane, algorithm="ukf-sr", sample_time=DT,
                               integrator="cvode").options == {"alpha": ADAPTIVE_ALPHA}


def run(spec, data, alpha, **integrator):
    spec = replace(spec, options={"alpha": alpha}, integrator=replace(spec.integrator,
                                                                      **integrator))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        result = Estimator(spec).run(data).result
    return result, [w for w in caught if "alpha" in str(w.message)]


@pytest.mark.parametrize("batch", ["members", "joint"])
def test_default_alpha_on_cvode_is_distorted_and_warned_about(crane, data, batch, monkeypatch):
    """alpha = 0.5: mean within 1 % of a sd of the RK4 reference, sd within 0.5 %.
    alpha = 1e-3, member by member: errors of more than 5 % of a sd (observed 0.2-0.7
    sd); as one system: within 1 % again (observed 0.03 %). Either way a warning names
    the key and the remedy (a spec cannot tell which path a batch will take: FMUs with
    events go member by member). Runs without a warning on the fixed-step reference."""
    from fmukf.integrators import Cvode

    monkeypatch.setitem(Cvode.__init__.__kwdefaults__, "batch", batch)
    cvode = FilterSpec.from_fmu(crane, algorithm="ukf", sample_time=DT, integrator="cvode")
    reference = {"method": "rk4", "step": 1e-3, "rtol": None, "atol": None}
    for alpha in (ADAPTIVE_ALPHA, 1e-3):
        ref, ref_warnings = run(cvode, data, alpha, **reference)
        assert ref_warnings == []
        got, got_warnings = run(cvode, data, alpha)
        mean_error = np.max(np.abs(got.means - ref.means) / ref.stds)
        sd_error = np.max(np.abs(got.stds / ref.stds - 1.0))
        if alpha == ADAPTIVE_ALPHA or batch == "joint":
            assert mean_error < 0.01 and sd_error < 0.005, (mean_error, sd_error)
        else:
            assert mean_error > 0.05, mean_error
        if alpha == ADAPTIVE_ALPHA:
            assert got_warnings == []
        else:
            assert len(got_warnings) == 1
            message = str(got_warnings[0].message)
            assert "[filter.options] alpha = 0.001 with the adaptive integrator 'cvode'" \
                in message and "set alpha = 0.5" in message
