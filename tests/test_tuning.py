"""Noise tuning by maximum likelihood on real FMUs.

* Crane (only s and phi measured): data simulated with known process noise Q* on
  prismatic.v and rev.w and sensor noise R*; tuning R:s, R:phi, Q:prismatic.v and
  Q:rev.w from Q = 100 Q*, R = 0.01 R* recovers each R within 20 % and each Q within a
  factor of 2, and the tuned filter's mean NIS lies inside its 95 % chi-square bounds.
  (300 samples, seed 2; seeds 1 and 3 recover R within 5 % and Q within 0.53 to 1.51.)
* A plant with a state no output sees (tests/fmus/unobserved_state): its Q is
  reported as unidentifiable, by name, and nothing is returned.
* An estimated parameter's random walk (``Q:m_load``), on 20 s of crane data whose
  m_load (20 kg at the start) follows a random walk of variance q* = 0.01 kg^2 per
  period (simulated as the filter's own augmented model, no transform, so the physical
  Q is q*), tuned from 30 q*: q* lies inside the likelihood-ratio 95 % interval of the
  tuned value (log-likelihood within chi2(1, 0.95) / 2 = 1.92 of the optimum), and the
  tuned value within a factor of 2 of q* (seeds 1 to 11: 0.65 to 1.80 q*; seed 9 here:
  0.99, and q* / 10 is 47 below the optimum).
  On the same data with a constant m_load the likelihood is largest at Q = 0: the entry
  is written as 0 and reported as constant (boundary test, fmukf.tuning), and the file
  differs from the spec only in that key.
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
    assert [str(e) for e in parse_tune("Q:m_load,R:s", estimating)] == ["Q:m_load", "R:s"]
    with pytest.raises(ValueError, match=r"'m_trolley' is not a state of the spec; valid "
                                         r"states: .*revolute2\.w; estimated parameters: "
                                         r"m_load$"):
        parse_tune("Q:m_trolley", estimating)


def test_tune_refuses_a_zero_start_value(crane_problem):
    spec, data = crane_problem
    spec = spec.with_states(**{"rev.w": {"Q": 0.0}})
    with pytest.raises(SpecError, match=r"Q of 'rev.w' is 0.0; tuning starts from a positive "
                                        r"value"):
        tune(spec, data, "Q:rev.w")


RW_Q, RW_SEED = 0.01, 9     # kg^2 per filter period


def _walk_problem(tmp_path, q):
    """20 s of crane data with m_load walking at variance ``q`` per period (0: constant),
    and a saved spec estimating it (true start, P0 = 4, Q = 30 q* to start)."""
    from fmukf.models import load_fmu_model
    from fmukf.models.parameters import ParameterAugmentedModel, ParameterTransform

    fmu = double_pendulum(2)
    base = FilterSpec.from_fmu(fmu, algorithm="ekf", sample_time=DT, integrator="rk4", step=DT,
                               estimate=("m_load",))
    plant = load_fmu_model(fmu, integrator="rk4", step=DT, parameters={"m_load": 20.0})
    with ParameterAugmentedModel(plant, ["m_load"], [ParameterTransform()]) as truth:
        x0 = [base.state(n).init for n in plant.state_names] + [20.0]
        data = simulate(truth, stop=20.0, sample_time=DT,
                        inputs={"u": "sine(amplitude=5, frequency=0.3)"}, noise=R_SD,
                        process_noise={"m_load": np.sqrt(q)} if q else None, seed=RW_SEED, x0=x0)
    spec = (base.with_estimated(m_load={"init": 20.0, "P0": 4.0, "Q": 30 * RW_Q})
            .with_outputs(**{n: {"R": R_SD[n] ** 2} for n in R_SD})
            .with_states(**{n: {"Q": 1e-10} for n in base.state_names}))
    spec.save(tmp_path / "filter.toml")
    return FilterSpec.load(tmp_path / "filter.toml"), data


def _gateless_log_likelihood(spec, data, q):
    from fmukf.estimator import Estimator

    spec = spec.with_estimated(m_load={"Q": q}).with_outputs(
        **{n: {"gate": False} for n in spec.output_names})
    est = Estimator(spec)
    try:
        return est.run(data).result.log_likelihood
    finally:
        est.model.close()


def test_tune_recovers_a_parameters_random_walk(tmp_path):
    spec, data = _walk_problem(tmp_path, RW_Q)
    assert np.ptp(data["m_load:true"]) > 1.0                  # it walked (kg)
    res = tune(spec, data, "Q:m_load")
    q = res.after["Q:m_load"]
    assert res.spec.estimated_parameter("m_load").Q == q and not res.constant
    assert 0.5 < q / RW_Q < 2.0, q
    # q* inside the likelihood-ratio 95 % interval around the optimum
    assert res.objective - _gateless_log_likelihood(spec, data, RW_Q) < 0.5 * 3.841458820694124
    assert res.objective - _gateless_log_likelihood(spec, data, RW_Q / 10) > 0.5 * 3.841458820694124
    assert res.log_likelihood_after > res.log_likelihood_before


def test_tune_writes_zero_for_a_constant_parameter(tmp_path, capsys):
    from fmukf.cli import main
    from fmukf.io import write_csv
    from fmukf.tuning import BOUNDARY_LOG_LIKELIHOOD

    spec, data = _walk_problem(tmp_path, 0.0)
    res = tune(spec, data, "Q:m_load")
    assert res.after == {"Q:m_load": 0.0}
    assert 0.0 <= res.constant["Q:m_load"] < BOUNDARY_LOG_LIKELIHOOD
    assert res.optimum["Q:m_load"] < 1e-3 * RW_Q          # the search went down (or to 0)
    # the command line: Q = 0 written into [parameters.m_load], nothing else of the file
    # changed, and said why
    write_csv(tmp_path / "data.csv", data)
    capsys.readouterr()
    assert main(["tune", str(tmp_path / "filter.toml"), str(tmp_path / "data.csv"), "-o",
                 str(tmp_path / "tuned.toml"), "--tune", "Q:m_load"], isolate=False) == 0
    out = capsys.readouterr().out
    assert "Q:m_load  0.3 -> 0  (no drift seen: a constant parameter; " in out, out
    gain = res.constant["Q:m_load"]
    assert (f"the best Q > 0 beats Q = 0 by {gain:.2g}" if gain else
            "the likelihood is largest at Q = 0") in out, out
    before = (tmp_path / "filter.toml").read_text().splitlines()
    after = (tmp_path / "tuned.toml").read_text().splitlines()
    changed = [(a, b) for a, b in zip(before, after) if a != b]
    assert len(before) == len(after) and len(changed) == 1, changed
    assert changed[0][0].startswith("Q = 0.3") and changed[0][1].startswith("Q = 0.0"), changed
    assert FilterSpec.load(tmp_path / "tuned.toml").estimated_parameter("m_load").Q == 0.0


def test_tune_refuses_a_parameter_starting_at_zero_q(crane_problem):
    from dataclasses import replace

    from fmukf.spec import ParameterSpec

    spec, data = crane_problem
    fixed = {k: v for k, v in spec.parameters.items() if k != "m_load"}
    spec = replace(spec, parameters=fixed, estimated=(ParameterSpec("m_load", 15.0, 25.0),))
    with pytest.raises(SpecError, match=r"^spec: \[parameters\.m_load\] Q = 0\.0: tuning "
                                        r"Q:m_load searches in log space and starts from a "
                                        r"positive random-walk variance; give a rough guess "
                                        r"there, e\.g\. Q = 0\.0025 \(its P0 / 1e4"):
        tune(spec, data, "Q:m_load")
