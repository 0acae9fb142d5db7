"""The Estimator block on the crane FMU: online == offline, sample factor, NEES, data errors."""

from __future__ import annotations

import shutil
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import scipy.linalg
from scipy import stats

from fmukf import DataError, SpecError
from fmukf.estimator import Estimator
from fmukf.models import load_fmu_model
from fmukf.spec import FilterSpec, InputSpec

DT = 0.02
NOISE_SD = {"s": 0.01, "phi": 0.01}
WRONG_START = {"prismatic.s": 0.1, "rev.phi": 0.05}
"""Offsets of the initial estimate from the true initial state."""


@pytest.fixture(scope="module")
def crane(tmp_path_factory) -> Path:
    from fmukf.examples import double_pendulum

    folder = tmp_path_factory.mktemp("crane")
    return Path(shutil.copy(double_pendulum(), folder / "crane.fmu"))


@pytest.fixture(scope="module")
def spec(crane) -> FilterSpec:
    spec = FilterSpec.from_fmu(crane, algorithm="ekf", sample_time=DT)
    spec = spec.with_outputs(**{n: {"R": sd ** 2} for n, sd in NOISE_SD.items()})
    return spec.with_states(**{n: {"init": spec.state(n).init + d}
                               for n, d in WRONG_START.items()})


def simulate(crane: Path, spec: FilterSpec, n: int, seed: int = 0,
             x0: np.ndarray | None = None) -> dict[str, np.ndarray]:
    """Truth from the plant FMU (a separate instance) driven by a sine force plus process
    noise of the spec's covariance Q after every sample, and s and phi measured with noise
    of the spec's R: the filter's assumptions hold exactly, up to linearization."""
    plant = load_fmu_model(crane, integrator="rk4", step=DT / 10)
    rng = np.random.default_rng(seed)
    q_sd = np.sqrt([s.Q for s in spec.states])
    t = np.arange(n) * DT
    u = 2.0 * np.sin(2 * np.pi * 0.4 * t)
    if x0 is None:
        x0 = np.array([s.init - WRONG_START.get(s.name, 0.0) for s in spec.states])
    x = x0
    X, Y = np.empty((n, plant.nx)), np.empty((n, plant.ny))
    for k in range(n):
        X[k] = x
        Y[k] = plant.output(x, [u[k]], t[k])
        if k + 1 < n:
            x = plant.propagate(x, [u[k]], t[k], t[k + 1]) + q_sd * rng.standard_normal(plant.nx)
    data = {"time": t, "u": u}
    for j, name in enumerate(plant.output_names):
        data[name] = Y[:, j] + NOISE_SD[name] * rng.standard_normal(n)
        data[f"{name}:true"] = Y[:, j]
    for i, name in enumerate(plant.state_names):
        data[f"{name}:true"] = X[:, i]
    return data


@pytest.fixture(scope="module")
def data(crane, spec) -> dict[str, np.ndarray]:
    return simulate(crane, spec, 150)


@pytest.fixture(scope="module")
def estimator(spec) -> Estimator:
    return Estimator.from_spec(spec)


@pytest.fixture(scope="module")
def offline(estimator, data):
    return estimator.run(data)


def test_step_online_equals_run_offline(estimator, data, offline):
    table = offline.to_table()
    estimator.reset()
    means, sds, innovations = [], [], []
    for k in range(len(data["time"])):
        est = estimator.step(data["time"][k], {"u": data["u"][k]},
                             {"s": data["s"][k], "phi": data["phi"][k]})
        means.append(est.mean)
        sds.append(est.std)
        innovations.append(estimator.last_update.innovation)
    means, sds, innovations = map(np.array, (means, sds, innovations))
    for i, name in enumerate(estimator.state_names):
        np.testing.assert_allclose(means[:, i], table[name], rtol=0, atol=1e-12)
        np.testing.assert_allclose(sds[:, i], table[f"{name}:sd"], rtol=0, atol=1e-12)
    for j, name in enumerate(estimator.output_names):
        np.testing.assert_allclose(innovations[:, j], table[f"{name}:innovation"], rtol=0,
                                   atol=1e-12)


def test_control_loop_form_equals_passing_the_input(estimator, data, offline):
    """``step(t, y=y)`` then ``set_input(u)`` is the same filter as ``step(t, u, y)``."""
    table = offline.to_table()
    estimator.reset()
    for k in range(len(data["time"])):
        y = np.array([data["s"][k], data["phi"][k]])
        est = estimator.step(data["time"][k], u=[data["u"][k]] if k == 0 else None, y=y)
        estimator.set_input([data["u"][k]])
        np.testing.assert_allclose(est.mean, [table[n][k] for n in estimator.state_names],
                                   rtol=0, atol=1e-12)


def test_sample_factor_uses_every_fth_row(spec, data):
    est2 = Estimator.from_spec(replace(spec, sample_factor=2))
    run2 = est2.run(data).to_table()
    every_2nd = {k: v[::2] for k, v in data.items()}
    run1 = Estimator.from_spec(replace(spec, sample_time=2 * DT)).run(every_2nd).to_table()
    assert list(run2) == list(run1)
    for name in run1:
        np.testing.assert_array_equal(run2[name], run1[name], err_msg=name)

    # online: only every 2nd call runs the filter; the calls between return the last estimate
    est2.reset()
    got = []
    for k in range(len(data["time"])):
        e = est2.step(data["time"][k], [data["u"][k]], [data["s"][k], data["phi"][k]])
        got.append(e.mean)
    got = np.array(got)
    for i, name in enumerate(est2.state_names):
        np.testing.assert_allclose(got[::2, i], run1[name], rtol=0, atol=1e-12)
        np.testing.assert_array_equal(got[1::2, i], got[::2, i][:len(got[1::2])])


def test_nees_column_and_consistency(offline, data, estimator):
    table = offline.to_table()
    run = offline.result
    truth = np.column_stack([data[f"{n}:true"] for n in estimator.state_names])
    err = truth - run.means
    reference = np.array([e @ scipy.linalg.solve(P, e, assume_a="pos")
                          for e, P in zip(err, run.covs)])
    np.testing.assert_allclose(table["nees"], reference, rtol=1e-9)


    summary = offline.summary()
    assert summary["samples"] == len(data["time"])
    t = table["time"]
    after = t >= t[0] + 0.2 * (t[-1] - t[0])         # the default settling: 20 % of the run
    K = int(after.sum())
    # means after settling, against chi2(K dof) / K: NEES over the 6 states with truth
    assert summary["mean_nees"] == pytest.approx(np.mean(table["nees"][after]), rel=1e-12)
    assert summary["nees_dof"] == 6 and summary["nees_samples"] == K
    assert (summary["nees_low"], summary["nees_high"]) == pytest.approx(
        tuple(stats.chi2.ppf([0.025, 0.975], 6 * K) / K), rel=1e-12)
    np.testing.assert_array_equal(table["nees_dof"], 6.0)
    assert summary["nis_dof"] == 2 and summary["nis_samples"] == K
    assert summary["mean_nis"] == pytest.approx(np.mean(table["nis"][after]), rel=1e-12)
    assert (summary["nis_low"], summary["nis_high"]) == pytest.approx(
        tuple(stats.chi2.ppf([0.025, 0.975], 2 * K) / K), rel=1e-12)
    assert summary["log_likelihood"] == pytest.approx(float(np.sum(run.log_likelihoods)))
    lo, hi = stats.chi2.ppf([0.025, 0.975], 2)
    inside = (table["nis"][after] >= lo) & (table["nis"][after] <= hi)
    assert summary["nis_in_95"] == pytest.approx(np.mean(inside))
    err = table["rev.w"][after] - data["rev.w:true"][after]
    assert summary["settle_time"] == pytest.approx(0.2 * (t[-1] - t[0]))
    assert summary["rmse:rev.w"] == pytest.approx(np.sqrt(np.mean(err ** 2)))
    late = offline.summary(settle_time=0.5 * (t[-1] - t[0]))
    err = table["rev.w"][t >= t[0] + late["settle_time"]] - data["rev.w:true"][
        t >= t[0] + late["settle_time"]]
    assert late["rmse:rev.w"] == pytest.approx(np.sqrt(np.mean(err ** 2)))
    assert summary["gated"] == 0 and "gated_rows" not in summary


def test_filter_is_consistent_by_nees_and_nis(crane, spec):
    """Monte Carlo check (Bar-Shalom, Li & Kirubarajan 2001, sec. 5.4): N runs whose true
    initial state is drawn from N(init, P0) and whose process and measurement noise have the
    spec's Q and R. At each time the run-averaged NEES ~ chi2(N nx) / N; its mean over time
    has no larger spread, so it must lie in that distribution's 99 % interval. Innovations of
    a consistent filter are white, so the NIS averaged over all N K samples ~ chi2(N K ny) /
    (N K). P0 is small enough for the EKF's linearization to hold over the first steps."""
    small = spec.with_states(**{s.name: {"P0": s.P0 / 100} for s in spec.states})
    est = Estimator.from_spec(small)
    N, K = 8, 50
    nees, nis = [], []
    for seed in range(N):
        rng = np.random.default_rng(100 + seed)
        x0 = est.x0 + np.sqrt(est.P0) * rng.standard_normal(est.x0.shape[0])
        table = est.run(simulate(crane, small, K, seed=100 + seed, x0=x0)).to_table()
        nees.append(table["nees"])
        nis.append(table["nis"])
    nx, ny = len(est.state_names), len(est.output_names)
    lo, hi = stats.chi2.ppf([0.005, 0.995], N * nx) / N
    mean_nees = float(np.mean(nees))
    assert lo < mean_nees < hi, (lo, mean_nees, hi)
    lo, hi = stats.chi2.ppf([0.005, 0.995], N * K * ny) / (N * K)
    mean_nis = float(np.mean(nis))
    assert lo < mean_nis < hi, (lo, mean_nis, hi)


def test_estimates_converge_from_the_wrong_start(offline, data, estimator):
    """With R the true noise variance, the estimate of s ends within a few noise sd of the truth
    and the 3 sd band covers the true states after settling."""
    table = offline.to_table()
    late = table["time"] >= 1.0
    for name in estimator.state_names:
        err = table[name][late] - data[f"{name}:true"][late]
        inside = np.mean(np.abs(err) <= 3 * table[f"{name}:sd"][late])
        assert inside > 0.9, (name, inside)
    rmse_s = np.sqrt(np.mean((table["prismatic.s"][late] - data["prismatic.s:true"][late]) ** 2))
    assert rmse_s < NOISE_SD["s"], rmse_s
    first_error = abs(table["prismatic.s"][0] - data["prismatic.s:true"][0])
    assert first_error < WRONG_START["prismatic.s"]


def test_first_predict_equals_a_hand_made_first_row(estimator, data, offline):
    """``first="predict"`` takes the spec's initial estimate one filter period before the
    first row, predicts to it and updates: what a prepended row at t0 - T with nothing
    measured gave, bit for bit (the first row on the Python path, the rest in the compiled
    core), and not what the default gives. After a gap the restarted filter does the
    same: each segment equals a run over it alone."""
    run = estimator.run(data, first="predict")
    padded = {k: np.concatenate([[np.nan if k in NOISE_SD else v[0]], v])
              for k, v in data.items()}
    padded["time"][0] = data["time"][0] - DT
    ref = estimator.run(padded).to_table()
    for key, column in run.to_table().items():
        np.testing.assert_array_equal(column, ref[key][1:], err_msg=key)
    assert np.max(np.abs(run.result.means[0] - offline.result.means[0])) > 1e-4
    gap = {k: np.array(v, copy=True) for k, v in data.items()}
    gap["time"][75:] += 1000 * DT
    both = estimator.run(gap, allow_gaps=True, first="predict").result.means
    for part in (slice(0, 75), slice(75, None)):
        alone = estimator.run({k: v[part] for k, v in gap.items()}, first="predict")
        np.testing.assert_array_equal(both[part], alone.result.means)


def test_nees_needs_every_true_state(estimator, data):
    partial = {k: v for k, v in data.items() if k != "rev.w:true"}
    table = estimator.run(partial).to_table()
    assert "nees" not in table
    assert {"time", "nis", "s", "phi", "s:innovation", "rev.phi:sd"} <= set(table)


def test_unmeasured_outputs_and_constant_inputs(spec, data, estimator):
    only_s = dict(data)
    only_s["phi"] = np.full_like(data["phi"], np.nan)
    table = estimator.run(only_s).to_table()
    assert np.all(np.isnan(table["phi:innovation"]))
    assert np.all(np.isfinite(table["s:innovation"]))

    unmeasured = replace(spec, outputs=(spec.output("s"), replace(spec.output("phi"),
                                                                  column=None)))
    no_phi = {k: v for k, v in data.items() if k != "phi"}
    table2 = Estimator.from_spec(unmeasured).run(no_phi).to_table()
    np.testing.assert_array_equal(table2["prismatic.s"], table["prismatic.s"])

    zero = np.zeros_like(data["u"])
    held = replace(spec, inputs=(InputSpec("u", value=0.0),))
    no_u = {k: v for k, v in data.items() if k != "u"}
    a = Estimator.from_spec(held).run(no_u).to_table()
    b = estimator.run({**data, "u": zero}).to_table()
    np.testing.assert_array_equal(a["rev.phi"], b["rev.phi"])


def test_from_spec_file_and_progress_bar(spec, data, offline, tmp_path, crane):
    path = spec.save(crane.parent / "est.toml")
    est = Estimator.from_spec(path)
    table = est.run(data, progress=True).to_table()
    np.testing.assert_array_equal(table["prismatic.v"], offline.to_table()["prismatic.v"])
    with pytest.raises(TypeError, match="FilterSpec or a spec file path"):
        Estimator.from_spec(42)


@pytest.mark.parametrize("change, message", [
    (lambda d: {k: v for k, v in d.items() if k != "phi"},
     r"data lacks column\(s\) 'phi' \(the spec's outputs.phi.column\); columns present: "
     r"'time', 'u', 's', "),
    (lambda d: {k: v for k, v in d.items() if k != "time"},
     r"lacks column\(s\) 'time' \(the spec's data.time\)"),
    (lambda d: {**d, "s": np.array(["a"] * len(d["s"]))}, r"column 's' is not numeric"),
    (lambda d: {**d, "time": d["time"][::-1].copy()}, r"column 'time' must be strictly "
                                                      r"increasing, but data row 2"),
    (lambda d: {**d, "u": np.where(np.arange(len(d["u"])) == 7, np.nan, d["u"])},
     r"input column 'u' \(input 'u'\) has the non-finite value nan in data row 8"),
    (lambda d: {**d, "u": d["u"][:-1]}, r"columns have different lengths"),
    (lambda d: {**d, "s": np.where(np.arange(len(d["s"])) == 3, np.inf, d["s"])},
     r"measurement column 's' has an infinite value in data row 4"),
])
def test_bad_data_raise_data_error(estimator, data, change, message):
    with pytest.raises(DataError, match=message):
        estimator.run(change(data))


def test_step_rejects_bad_calls(estimator):
    estimator.reset()
    with pytest.raises(DataError, match="the first call needs the input u"):
        estimator.step(0.0, y=[0.0, 0.0])
    estimator.step(0.0, [0.0], [0.0, 0.0])
    with pytest.raises(DataError, match=r"time must increase, got t = 0.0 after 0.0"):
        estimator.step(0.0, [0.0], [0.0, 0.0])
    with pytest.raises(DataError, match=r"unknown output\(s\) \['theta'\]"):
        estimator.step(0.02, [0.0], {"theta": 1.0})
    with pytest.raises(DataError, match=r"u must have 1 values \(u\), got 2"):
        estimator.step(0.04, [0.0, 1.0], [0.0, 0.0])
    estimator.step(0.06, y=[0.0, 0.0])
    with pytest.raises(DataError, match="no input was given for the previous sample"):
        estimator.step(0.08, y=[0.0, 0.0])


def test_spec_options_reach_the_filter(spec):
    plain = Estimator.from_spec(replace(spec, options={"joseph": False}))
    assert plain.new_filter().joseph is False
    assert Estimator.from_spec(spec).new_filter().joseph is True
    with pytest.raises(SpecError, match=r"algorithm 'ekf' with options \{'repair': 'fix'\}: "
                                        r"repair must be 'raise' or 'clip'"):
        Estimator.from_spec(replace(spec, options={"repair": "fix"})).new_filter()


def test_co_simulation_spec_agrees_with_model_exchange(crane, spec, data):
    """integrator "fmu" drives the FMU's own Co-Simulation solver (an internal RK4 of step
    cs_step = 1 ms) with written states; the ME run integrates with rk4 at 2 ms. Both are
    4th-order accurate, so the estimates agree to far below the noise level."""
    cs = FilterSpec.from_fmu(crane, algorithm="ekf", sample_time=DT, integrator="fmu")
    assert (cs.mode, cs.integrator.method) == ("cs-set-states", "fmu")
    cs = replace(cs, states=spec.states, outputs=spec.outputs)
    short = {k: v[:30] for k, v in data.items()}
    a = Estimator.from_spec(cs).run(short).to_table()
    b = Estimator.from_spec(spec).run(short).to_table()
    for name in spec.state_names:
        np.testing.assert_allclose(a[name], b[name], rtol=0, atol=1e-6, err_msg=name)


def test_user_columns_are_mapped_through_the_spec(spec, data, offline):
    renamed = replace(spec, time_column="t [s]",
                      outputs=tuple(replace(o, column=f"{o.name} measured") for o in spec.outputs),
                      inputs=(InputSpec("u", column="force"),))
    table = {"t [s]": data["time"], "force": data["u"], "s measured": data["s"],
             "phi measured": data["phi"]}
    got = Estimator.from_spec(renamed).run(table).to_table()
    np.testing.assert_array_equal(got["revolute2.phi"], offline.to_table()["revolute2.phi"])
    with pytest.raises(DataError, match=r"lacks column\(s\) 'force' \(the spec's "
                                        r"inputs.u.column\); columns present: "
                                        r"'t \[s\]', 's measured', 'phi measured'\."):
        Estimator.from_spec(renamed).run({k: v for k, v in table.items() if k != "force"})


def test_output_standard_deviations_follow_the_output_equations(offline):
    """The crane declares s = prismatic.s and phi = rev.phi + pi/2, so the sd of each
    estimated output is that of its state (the columns sit right after the outputs). The FMU's
    directional derivatives give H = unit rows exactly, so sqrt(H P H^T) is the state's sd."""
    table = offline.to_table()
    np.testing.assert_allclose(table["s:sd"], table["prismatic.s:sd"], rtol=1e-12)
    np.testing.assert_allclose(table["phi:sd"], table["rev.phi:sd"], rtol=1e-12)
    names = list(table)
    assert names[names.index("s"):names.index("s") + 4] == ["s", "s:sd", "phi", "phi:sd"]


def test_a_run_failing_after_its_fmi_calls_marks_the_last_call_returned(estimator, data):
    """A non-numeric truth column fails the run after its filter pass and output standard
    deviations (FMI calls): the breadcrumb's last call is marked returned all the same, so
    a supervisor's watchdog (a fleet worker's hang watch) does not take the idle process
    for one hung in that call."""
    from fmukf.isolation import breadcrumb

    bad = dict(data)
    bad["rev.w:true"] = np.array(["x"] * len(data["time"]), dtype=object)
    with pytest.raises(DataError, match="column 'rev.w:true' is not numeric"):
        estimator.run(bad)
    assert breadcrumb.current().read() is not None   # FMI calls were made
    assert not breadcrumb.current().in_call()


def test_an_fmi_call_failing_while_the_spec_loads_its_fmu_names_the_fmu_s_reason(tmp_path):
    """reads_resources without its resources/gain.txt: fmi2Instantiate fails; the error
    is the FMICallError, its function kept, with the spec's FMU and the FMU's own message
    (not a TypeError from re-making an FMICallError from a message)."""
    import zipfile

    from conftest import build_test_fmu

    from fmukf.errors import FMICallError

    fmu = build_test_fmu("reads_resources", 2)
    broken = tmp_path / "broken.fmu"
    with zipfile.ZipFile(fmu) as src, zipfile.ZipFile(broken, "w") as dst:
        for item in src.infolist():
            if not item.filename.endswith("gain.txt"):
                dst.writestr(item, src.read(item))
    spec = replace(FilterSpec.from_fmu(fmu), fmu=str(broken), source="f.toml")
    with pytest.raises(FMICallError, match=r"^f\.toml: cannot load the spec's FMU .*broken\.fmu: "
                                           r"fmi2Instantiate returned status NULL instance: .*"
                                           r"cannot open the gain table .*gain\.txt") as caught:
        Estimator(spec)
    assert (caught.value.function, caught.value.status) == ("fmi2Instantiate", "NULL instance")
