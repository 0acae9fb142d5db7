"""``fmukf tune`` from its defaults, on the README's quick start and on a 2-state FMI 3 plant.

* Crane: the README's ``init`` spec (UKF, 20 ms) and its quick-start data (the same
  ``simulate`` command: 10 s, s and phi measured with sd 0.005, no process noise).
  ``fmukf tune`` with no ``--tune`` ends with the tuned filter's mean NIS (its own run,
  recomputed here) inside the two-sided 95 % chi-square bounds, and a log-likelihood
  within 1 of the best of 5 searches from random starts (each entry 10^U(-2, 2) times
  the spec's). ``--tune R`` from R = 0.01 and 100 times the truth (0.005^2) recovers R
  within 10 % and within 2 % of the realized noise's mean square (the maximum-likelihood
  R of an exact model, P0's start-up aside): the spec's Q there is the data's own, 0,
  since the maximum-likelihood R is conditional on Q (with ``init``'s Q of 2e-6 per
  period, noise the data do not have, both starts end at the same R, 0.86 R*).
* Oscillator (tests/fmus/oscillator, FMI 3, x' = v, v' = -omega^2 x - 2 zeta omega v + u,
  y = x): 20 s at 20 ms with process noise on v and noise on y; the same two checks.
* A search that ends without raising the log-likelihood fails, says so and writes
  nothing; ``--tune R`` takes the measured outputs only; messages name the caller's own
  spelling (``--tune`` or ``tune=``).
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import chi2

import fmukf
from conftest import build_test_fmu
from fmukf.cli import main
from fmukf.errors import DataError, SpecError
from fmukf.estimator import Estimator
from fmukf.io import read_csv, write_csv
from fmukf.simulate import simulate
from fmukf.spec import FilterSpec

R_TRUE = 0.005 ** 2
RANDOM_STARTS = 5


@pytest.fixture(scope="module")
def quick_start(tmp_path_factory):
    """The README's ``init`` and ``simulate`` commands, run in a fresh folder."""
    d = tmp_path_factory.mktemp("quick_start")
    assert main(["init", "fmukf:examples/double_pendulum", "-o", str(d / "filter.toml"),
                 "--sample-time", "0.02"], isolate=False) == 0
    assert main(["simulate", "fmukf:examples/double_pendulum", "--stop", "10",
                 "--sample-time", "0.02", "--input", "u=sine(amplitude=5, frequency=0.5)",
                 "--noise", "s=0.005", "--noise", "phi=0.005", "--seed", "1",
                 "-o", str(d / "measurements.csv")], isolate=False) == 0
    return d


@pytest.fixture(scope="module")
def oscillator(tmp_path_factory):
    """The oscillator's ``init`` spec (UKF, 20 ms) and 20 s of its data."""
    d = tmp_path_factory.mktemp("oscillator")
    fmu = build_test_fmu("oscillator", 3)
    FilterSpec.from_fmu(fmu, sample_time=0.02).save(d / "filter.toml")
    data = simulate(fmu, stop=20.0, sample_time=0.02, seed=3, noise={"y": 0.01},
                    inputs={"u": "sine(amplitude=2, frequency=0.3)"}, process_noise={"v": 0.02})
    write_csv(d / "measurements.csv", data)
    return d


def _mean_nis_and_bounds(spec: FilterSpec, data) -> tuple[float, float, float]:
    """The spec's own filter over ``data``: mean NIS and its two-sided 95 % bounds."""
    est = Estimator(spec)
    try:
        run = est.run(data).result
    finally:
        est.model.close()
    ok = np.isfinite(run.nis)
    n, dof = int(ok.sum()), int(run.nis_dof[ok].sum())
    return float(run.nis[ok].mean()), chi2.ppf(0.025, dof) / n, chi2.ppf(0.975, dof) / n


def _random_start(spec: FilterSpec, rng) -> FilterSpec:
    spec = spec.with_states(**{n: {"Q": spec.state(n).Q * 10 ** rng.uniform(-2, 2)}
                               for n in spec.state_names})
    return spec.with_outputs(**{n: {"R": spec.output(n).R * 10 ** rng.uniform(-2, 2)}
                                for n in spec.output_names})


def _gateless_log_likelihood(spec: FilterSpec, data) -> float:
    """The log-likelihood the search maximizes: the spec's filter with the gate off."""
    est = Estimator(spec.with_outputs(**{n: {"gate": False} for n in spec.output_names}))
    try:
        return est.run(data).result.log_likelihood
    finally:
        est.model.close()


def _defaults_reach_the_best_maximum(folder, capsys, seed: int) -> FilterSpec:
    """``fmukf tune`` with no ``--tune``: the tuned spec, after checking its consistency
    and its log-likelihood against the best of the random starts."""
    data = read_csv(folder / "measurements.csv")
    spec = FilterSpec.load(folder / "filter.toml")
    nis, lo, hi = _mean_nis_and_bounds(spec, data)
    assert not lo < nis < hi, (nis, lo, hi)          # init's noise does not fit the data
    capsys.readouterr()
    assert main(["tune", str(folder / "filter.toml"), str(folder / "measurements.csv"),
                 "-o", str(folder / "tuned.toml")], isolate=False) == 0
    out = capsys.readouterr().out
    assert "search: converged after" in out, out
    tuned = FilterSpec.load(folder / "tuned.toml")
    nis, lo, hi = _mean_nis_and_bounds(tuned, data)
    assert lo < nis < hi, (nis, lo, hi, out)
    rng = np.random.default_rng(seed)
    best = max(fmukf.tune(_random_start(spec, rng), data).log_likelihood_after
               for _ in range(RANDOM_STARTS))
    ll = _gateless_log_likelihood(tuned, data)
    assert ll > best - 1.0, (ll, best)
    return tuned


def test_crane_defaults_end_consistent_at_the_best_maximum(quick_start, capsys):
    tuned = _defaults_reach_the_best_maximum(quick_start, capsys, seed=1)
    for name in ("s", "phi"):   # the data's noise, from init's 1e-4 and 3.05e-6
        assert tuned.output(name).R == pytest.approx(R_TRUE, rel=0.1)
    assert all(tuned.state(n).Q == 0.0 for n in tuned.state_names)   # none was simulated
    # tuned again from its defaults (Q = 0 is kept, R tuned): nothing left to gain
    with pytest.raises(DataError, match=r"the start values are already its maximum over "
                                        r"R:s, R:phi"):
        fmukf.tune(tuned, read_csv(quick_start / "measurements.csv"))


def test_oscillator_defaults_end_consistent_at_the_best_maximum(oscillator, capsys):
    tuned = _defaults_reach_the_best_maximum(oscillator, capsys, seed=2)
    assert tuned.output("y").R == pytest.approx(0.01 ** 2, rel=0.1)
    assert tuned.state("x").Q == 0.0            # no noise on x was simulated
    assert tuned.state("v").Q > 0.0


@pytest.mark.parametrize("factor", [0.01, 100.0])
def test_tune_r_recovers_the_crane_noise(quick_start, factor):
    data = read_csv(quick_start / "measurements.csv")
    spec = FilterSpec.load(quick_start / "filter.toml")
    exact = spec.with_states(**{n: {"Q": 0.0} for n in spec.state_names})   # the data's Q
    res = fmukf.tune(exact.with_outputs(s={"R": factor * R_TRUE}, phi={"R": factor * R_TRUE}),
                     data, "R")
    assert [str(e) for e in res.entries] == ["R:s", "R:phi"]
    for name in ("s", "phi"):
        realized = float(np.mean((data[name] - data[f"{name}:true"]) ** 2))
        assert res.after[f"R:{name}"] == pytest.approx(R_TRUE, rel=0.1), res.after
        assert res.after[f"R:{name}"] == pytest.approx(realized, rel=0.02), (res.after,
                                                                             realized)
    # from init's Q (noise the data do not have) the search still meets one optimum
    # from both sides
    other = fmukf.tune(spec.with_outputs(s={"R": factor * R_TRUE}, phi={"R": factor * R_TRUE}),
                       data, "R")
    reference = fmukf.tune(spec, data, "R")
    for key in ("R:s", "R:phi"):
        assert other.after[key] == pytest.approx(reference.after[key], rel=0.005)


@pytest.mark.parametrize("factor", [0.01, 100.0])
def test_tune_r_recovers_the_oscillator_noise(oscillator, factor):
    data = read_csv(oscillator / "measurements.csv")
    spec = FilterSpec.load(oscillator / "filter.toml")
    exact = spec.with_states(x={"Q": 0.0}, v={"Q": 0.02 ** 2})   # the data's Q
    res = fmukf.tune(exact.with_outputs(y={"R": factor * 0.01 ** 2}), data, "R")
    realized = float(np.mean((data["y"] - data["y:true"]) ** 2))
    assert res.after["R:y"] == pytest.approx(0.01 ** 2, rel=0.1)
    assert res.after["R:y"] == pytest.approx(realized, rel=0.02)


def test_a_search_without_gain_fails_and_writes_nothing(quick_start, capsys):
    tuned = quick_start / "tuned_r.toml"
    assert main(["tune", str(quick_start / "filter.toml"), str(quick_start / "measurements.csv"),
                 "-o", str(tuned), "--tune", "R"], isolate=False) == 0
    capsys.readouterr()
    again = quick_start / "again.toml"
    assert main(["tune", str(tuned), str(quick_start / "measurements.csv"), "-o", str(again),
                 "--tune", "R"], isolate=False) == 1
    err = capsys.readouterr().err
    assert "did not raise the log-likelihood" in err and "the start values are already its " \
        "maximum over R:s, R:phi" in err and "the spec is left as it is" in err, err
    assert not again.exists()
    data = read_csv(quick_start / "measurements.csv")
    with pytest.raises(DataError, match=r"the budget of 3 filter runs ran out first; raise "
                                        r"max_evaluations"):
        fmukf.tune(quick_start / "filter.toml", data, "R", max_evaluations=3)


def test_tune_r_means_the_measured_outputs(quick_start, capsys):
    data = read_csv(quick_start / "measurements.csv")
    spec = FilterSpec.load(quick_start / "filter.toml")
    unmeasured = spec.with_outputs(phi={"column": None})
    res = fmukf.tune(unmeasured, data, "R")
    assert [str(e) for e in res.entries] == ["R:s"]
    assert res.spec.output("phi").R == spec.output("phi").R
    with pytest.raises(SpecError, match=r"^tune='R:phi': output 'phi' is not measured "
                                        r"\(column = \"\" in \[outputs\.phi\]\)"):
        fmukf.tune(unmeasured, data, "R:phi")
    # a column that holds no value: left out of R, refused where named
    blank = dict(data, phi=np.full_like(data["phi"], np.nan))
    res = fmukf.tune(spec, blank, "R")
    assert [str(e) for e in res.entries] == ["R:s"]
    with pytest.raises(DataError, match=r"tune='R:phi': column 'phi' \(output 'phi'\) holds "
                                        r"no finite value.*leave it out of the tune argument"):
        fmukf.tune(spec, blank, "R,R:phi")
    unmeasured.save(quick_start / "unmeasured.toml")
    capsys.readouterr()
    assert main(["tune", str(quick_start / "unmeasured.toml"),
                 str(quick_start / "measurements.csv"), "-o", str(quick_start / "x.toml"),
                 "--tune", "R:phi"], isolate=False) == 1
    assert "error: --tune R:phi: output 'phi' is not measured" in capsys.readouterr().err


def test_messages_name_the_callers_spelling(quick_start, capsys):
    data = read_csv(quick_start / "measurements.csv")
    # the README's Python line runs: rev.w, which the data hold no process noise on, gets 0
    res = fmukf.tune(str(quick_start / "filter.toml"), data, "R,Q:rev.w")
    assert res.after["Q:rev.w"] == 0.0 and "Q:rev.w" in res.constant
    with pytest.raises(SpecError, match=r"^tune='Q:nope': 'nope' is not a state of the "
                                        r"spec; valid states: prismatic.s"):
        fmukf.tune(quick_start / "filter.toml", data, "Q:nope")
    capsys.readouterr()
    assert main(["tune", str(quick_start / "filter.toml"), str(quick_start / "measurements.csv"),
                 "-o", str(quick_start / "bad.toml"), "--tune", "Q:nope"], isolate=False) == 1
    assert "error: --tune Q:nope: 'nope' is not a state" in capsys.readouterr().err
    # an entry the data cannot see: the flat refusal names the argument as each caller spells it
    fmu = build_test_fmu("unobserved_state", 3)
    sim = simulate(fmu, stop=3.0, sample_time=0.1, inputs={"u": "sine(amplitude=1, "
                                                            "frequency=0.3)"},
                   noise={"y": 0.01}, process_noise={"v": 0.02}, seed=1)
    spec = FilterSpec.from_fmu(fmu, sample_time=0.1)
    with pytest.raises(DataError, match=r"flat in Q:z .*leave it out of the tune argument"):
        fmukf.tune(spec, sim, "Q:v,Q:z")
    spec.save(quick_start / "unobserved.toml")
    write_csv(quick_start / "unobserved.csv", sim)
    assert main(["tune", str(quick_start / "unobserved.toml"), str(quick_start / "unobserved.csv"),
                 "-o", str(quick_start / "u.toml"), "--tune", "Q:v,Q:z"], isolate=False) == 1
    err = capsys.readouterr().err
    assert "flat in Q:z" in err and "leave it out of --tune)" in err, err
    assert not (quick_start / "u.toml").exists()


def test_an_entry_on_the_search_bound_says_so(quick_start, capsys):
    """A noise-free measurement: its R goes down to the search's bound, 8 decades below its
    start, where the likelihood no longer falls; that is said, not called a convergence
    of R, nor refused as unidentifiable (a hundredfold of the start moves it)."""
    data = read_csv(quick_start / "measurements.csv")
    data = dict(data, phi=data["phi:true"])
    res = fmukf.tune(quick_start / "filter.toml", data, "R")
    assert res.at_bound == {"R:phi": "lower"}, res.after
    assert res.after["R:phi"] == pytest.approx(1e-8 * 3.05e-6)
    write_csv(quick_start / "noise_free.csv", data)
    capsys.readouterr()
    assert main(["tune", str(quick_start / "filter.toml"), str(quick_start / "noise_free.csv"),
                 "-o", str(quick_start / "nf.toml"), "--tune", "R"], isolate=False) == 0
    assert "R:phi  3.05e-06 -> 3.05e-14  (on the search's lower bound, 1e-8 times the start: " \
        "the likelihood does not fall below it)" in capsys.readouterr().out
