"""Noise tuning by maximum likelihood on real FMUs.

* Crane (only s and phi measured): data simulated with known process noise Q* on
  prismatic.v and rev.w and sensor noise R*; tuning R:s, R:phi, Q:prismatic.v and
  Q:rev.w from Q = 100 Q*, R = 0.01 R* recovers each R within 20 % and each Q within a
  factor of 2, and the tuned filter's mean NIS lies inside its 95 % chi-square bounds.
  (300 samples, seed 2; seeds 1 and 3 recover R within 5 % and Q within 0.54 to 1.51.)
* A plant with a state no output sees (tests/fmus/unobserved_state): its Q is
  reported as unidentifiable, by name, and nothing is returned.
"""

import numpy as np
import pytest

from conftest import build_test_fmu
from fmukf.errors import DataError, SpecError
from fmukf.examples import double_pendulum
from fmukf.simulate import simulate
from fmukf.spec import FilterSpec
from fmukf.tuning import parse_tune, tune

DT = 0.05
Q_SD = {"prismatic.v": 0.03, "rev.w": 0.03}      # per sample
R_SD = {"s": 0.005, "phi": 0.005}


@pytest.fixture(scope="module")
def crane_problem():
    fmu = double_pendulum()
    data = simulate(fmu, stop=15.0, sample_time=DT,
                    inputs={"u": "sine(amplitude=5, frequency=0.3)"}, noise=R_SD,
                    process_noise=Q_SD, seed=2, integrator="rk4", step=DT)
    base = FilterSpec.from_fmu(fmu, algorithm="ekf", sample_time=DT, integrator="rk4", step=DT)
    spec = base.with_states(**{n: {"Q": 100 * Q_SD[n] ** 2 if n in Q_SD else 1e-10}
                               for n in base.state_names})
    spec = spec.with_outputs(**{n: {"R": 0.01 * R_SD[n] ** 2} for n in R_SD})
    return spec, data


def test_tune_recovers_crane_noise(crane_problem):
    spec, data = crane_problem
    res = tune(spec, data, "R,Q:prismatic.v,Q:rev.w")
    assert [str(e) for e in res.entries] == ["R:s", "R:phi", "Q:prismatic.v", "Q:rev.w"]
    for name, sd in R_SD.items():
        assert res.after[f"R:{name}"] == pytest.approx(sd ** 2, rel=0.2)
        assert res.spec.output(name).R == res.after[f"R:{name}"]
    for name, sd in Q_SD.items():
        assert 0.5 < res.after[f"Q:{name}"] / sd ** 2 < 2.0, res.after
        assert res.spec.state(name).Q == res.after[f"Q:{name}"]
    assert res.spec.state("rev.phi").Q == spec.state("rev.phi").Q       # untouched
    assert res.log_likelihood_after > res.log_likelihood_before
    lo, hi = res.nis_bounds
    assert lo < res.mean_nis_after < hi, (res.mean_nis_after, res.nis_bounds)
    assert not lo < res.mean_nis_before < hi


def test_tune_reports_an_unidentifiable_entry():
    fmu = build_test_fmu("unobserved_state", 2)
    data = simulate(fmu, stop=5.0, sample_time=0.1, inputs={"u": "sine(amplitude=1, frequency=0.3)"},
                    noise={"y": 0.01}, process_noise={"v": 0.02}, seed=1,
                    integrator="rk4", step=0.05)
    spec = FilterSpec.from_fmu(fmu, algorithm="ekf", sample_time=0.1, integrator="rk4",
                               step=0.05)
    with pytest.raises(DataError, match=r"flat in Q:z \(") as info:
        tune(spec, data, "Q:v,Q:z")
    assert "Q:v" not in str(info.value)


def test_parse_tune_names_and_refusals(crane_problem):
    spec, _ = crane_problem
    assert [str(e) for e in parse_tune("R", spec)] == ["R:s", "R:phi"]
    assert len(parse_tune(None, spec)) == 8
    assert [str(e) for e in parse_tune(["R:s", "Q:rev.w,R:s"], spec)] == ["R:s", "Q:rev.w"]
    with pytest.raises(ValueError, match="'rev.x' is not a state of the spec; valid states: "
                                         "prismatic.s"):
        parse_tune("Q:rev.x", spec)
    with pytest.raises(ValueError, match="entries are Q, R"):
        parse_tune("P0", spec)
    from dataclasses import replace

    from fmukf.spec import ParameterSpec

    fixed = {k: v for k, v in spec.parameters.items() if k != "m_load"}
    estimating = replace(spec, parameters=fixed,
                         estimated=(ParameterSpec("m_load", init=15.0, P0=25.0),))
    assert len(parse_tune(None, estimating)) == 8   # Q of the states, R of the outputs
    with pytest.raises(ValueError, match=r"'m_load' is not a state of the spec; valid states: "
                                         r".*revolute2\.w \('m_load' is an estimated parameter: "
                                         r"tune does not tune its Q; edit Q in "
                                         r"\[parameters\.m_load\]\)$"):
        parse_tune("Q:m_load", estimating)


def test_tune_refuses_a_zero_start_value(crane_problem):
    spec, data = crane_problem
    spec = spec.with_states(**{"rev.w": {"Q": 0.0}})
    with pytest.raises(SpecError, match=r"Q of 'rev.w' is 0.0; tuning starts from a positive "
                                        r"value"):
        tune(spec, data, "Q:rev.w")
