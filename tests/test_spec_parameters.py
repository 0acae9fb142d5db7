"""Estimated parameters in the spec (``[parameters."p"]`` tables), the Estimator and the
command line: validation, lossless round trips, physical units, `init --estimate` to
`run`, `report` and `export` in subprocesses."""

from __future__ import annotations

import dataclasses
import shutil
import zipfile

import numpy as np
import pytest
import tomlkit

from fmukf import SpecError
from fmukf.estimator import Estimator
from fmukf.filters import make_filter, run_filter
from fmukf.io import read_csv
from fmukf.models.parameters import ParameterAugmentedModel
from fmukf.report import report_metrics
from fmukf.report.tables import read_tables
from fmukf.spec import FilterSpec, ParameterSpec
from test_cli import fmukf

DT, STOP = 0.05, 10.0
NOISE = {"s": 0.005, "phi": 0.005}


@pytest.fixture(scope="module")
def crane_dir(tmp_path_factory):
    from fmukf.examples import double_pendulum

    d = tmp_path_factory.mktemp("params")
    shutil.copy(double_pendulum(), d / "crane.fmu")
    spec = FilterSpec.from_fmu(d / "crane.fmu", algorithm="ekf", sample_time=DT,
                               integrator="rk4", step=DT, estimate=("m_load",))
    spec.save(d / "generated.toml")
    return d


def edited(crane_dir, replace: dict[str, str]) -> str:
    text = (crane_dir / "generated.toml").read_text()
    for old, new in replace.items():
        assert old in text, old
        text = text.replace(old, new)
    return text


def test_generated_entry_and_lossless_round_trip(crane_dir):
    text = (crane_dir / "generated.toml").read_text()
    assert "[parameters.m_load] # unit kg; point load at the end of rod 2" in text
    assert "Q = 0.0 # kg^2 per filter period" in text
    spec = FilterSpec.load(crane_dir / "generated.toml")
    # init = start value, P0 = (0.1 x 20 kg)^2, Q = 0, no bound (the FMU declares none)
    assert spec.estimated == (ParameterSpec("m_load", init=20.0, P0=4.0, Q=0.0),)
    assert "m_load" not in spec.parameters and spec.parameters["m_trolley"] == 5.0
    assert spec.to_toml(crane_dir) == text
    # an edit keeps the comments and writes only what changed
    changed = dataclasses.replace(spec, estimated=(ParameterSpec("m_load", 15.0, 25.0, 0.0,
                                                                 min=1.0),))
    out = changed.to_toml(crane_dir)
    assert "[parameters.m_load] # unit kg; point load at the end of rod 2" in out
    assert "init = 15.0 # kg" in out and "min = 1.0" in out
    assert FilterSpec.from_toml(out, base_dir=crane_dir) == changed


@pytest.mark.parametrize("replace,message", [
    ({"P0 = 4.0 # kg^2": "P0 = 0.0"}, r"parameters\.m_load\.P0: must be a positive finite"),
    ({"Q = 0.0 # kg^2 per filter period": "Q = -1.0"}, r"m_load\.Q: must be a finite random-"),
    ({"Q = 0.0 # kg^2 per filter period": "sd = 1.0"}, r"m_load\.sd: unknown key; valid keys here: init, P0, Q"),
    ({"init = 20.0 # kg": "min = 20.0\ninit = 20.0"}, r"m_load\.init: init = 20.0 must lie "
                                                      r"strictly above min = 20.0: the "
                                                      r"estimate's log transform is infinite"),
    ({"init = 20.0 # kg": "max = 20.0\ninit = 20.0"}, r"m_load\.init: init = 20.0 must lie "
                                                      r"strictly below max = 20.0: the "
                                                      r"estimate's log transform"),
    ({"init = 20.0 # kg": "min = 1.0\nmax = 9.0\ninit = 20.0"},
     r"m_load\.init: init = 20.0 must lie strictly inside \(min, max\) = \(1.0, 9.0\): the "
     r"estimate's logit transform"),
    ({"init = 20.0 # kg": "min = 5.0\nmax = 5.0\ninit = 4.0"}, r"m_load\.max: max = 5.0 must "
                                                              r"exceed min = 5.0"),
    ({"init = 20.0 # kg\n": ""}, r"parameters\.m_load: missing required key 'init'"),
    ({"m_trolley = 5.0": 'm_trolley = "heavy"'}, r"m_trolley: must be a number \(a fixed "
                                                r"value\) or a table"),
    ({"[parameters.m_load]": "[parameters.nonesuch]"}, r"'nonesuch' is not a real fixed or "
                                                       r"tunable parameter.*'m_load'"),
])
def test_bad_estimated_parameter_names_file_key_and_fix(crane_dir, replace, message):
    path = crane_dir / "bad.toml"
    path.write_text(edited(crane_dir, replace))
    with pytest.raises(SpecError, match=message) as info:
        FilterSpec.load(path)
    assert str(info.value).startswith(f"{path}, line ")


def test_init_estimate_of_an_unknown_parameter_is_refused(crane_dir):
    with pytest.raises(SpecError, match=r"--estimate mass: not a real parameter.*'m_load'"):
        FilterSpec.from_fmu(crane_dir / "crane.fmu", estimate=("mass",))


def test_init_estimate_named_twice_or_of_an_example_names_what_was_given():
    """Errors of ``--estimate`` name the option and the FMU as the user wrote them (an
    example's reference, not the hash-named file of the build cache)."""
    ref = "fmukf:examples/double_pendulum"
    with pytest.raises(SpecError, match=rf"^{ref}: --estimate m_load: given twice; name each "
                                        rf"parameter once$"):
        FilterSpec.from_fmu(ref, estimate=("m_load", "d_rev", "m_load"))
    with pytest.raises(SpecError, match=rf"^{ref}: --estimate mass: not a real parameter"):
        FilterSpec.from_fmu(ref, estimate=("mass",))


def test_estimator_run_and_step_carry_parameters_in_physical_units(crane_dir):
    path = crane_dir / "est.toml"
    path.write_text(edited(crane_dir, {"init = 20.0 # kg": "min = 1.0\ninit = 15.0",
                                       "P0 = 4.0 # kg^2": "P0 = 25.0"}))
    est = Estimator.from_spec(path)
    try:
        assert est.state_names[-1] == "m_load" and est.parameter_names == ("m_load",)
        assert isinstance(est.model, ParameterAugmentedModel)
        # the filter starts at zeta0 = log(15 - 1) with P0 / g'^2 = 25 / 14^2
        np.testing.assert_allclose([est.x0[-1], est.P0[-1]], [np.log(14.0), 25.0 / 196.0])
        times = DT * np.arange(41)
        u = 5.0 * np.sin(1.3 * times)
        truth = est.model.base   # same plant; m_load = 20 in the truth
        truth.set_parameters([20.0])
        x = [truth.initial_state]
        for k in range(1, times.size):
            x.append(truth.propagate(x[-1], [u[k - 1]], times[k - 1], times[k]))
        y = truth.output(np.array(x), [0.0], 0.0)
        data = {"time": times, "u": u, "s": y[:, 0], "phi": y[:, 1]}
        run = est.run(data)
        table = run.to_table()
        assert "m_load" in table and "m_load:sd" in table
        # reference: the same filter on the augmented model, converted by the delta method
        ref = run_filter(make_filter("ekf", est.model, est.x0, est.P0, est.Q, est.R,
                                     bounds=est.bounds, gate=est.gate), times, u[:, None], y)
        m, P = est.model.to_physical(ref.means[-1], ref.covs[-1])
        assert table["m_load"][-1] == pytest.approx(m[-1], rel=1e-12)
        assert table["m_load:sd"][-1] == pytest.approx(np.sqrt(P[-1, -1]), rel=1e-12)
        assert table["m_load"][0] == pytest.approx(15.0) and table["m_load:sd"][0] == 5.0
        for k in range(times.size):
            last = est.step(times[k], [u[k]], y[k])
        assert last.mean[-1] == pytest.approx(m[-1], rel=1e-10)
        assert abs(last.mean[-1] - 20.0) < 0.4
    finally:
        est.model.close()


# ---- the command line, each command in its own process ------------------------------
@pytest.fixture(scope="module")
def cli_work(tmp_path_factory):
    from fmukf.examples import double_pendulum

    d = tmp_path_factory.mktemp("cli_params")
    shutil.copy(double_pendulum(), d / "crane.fmu")
    fmukf("simulate", "crane.fmu", "--stop", STOP, "--sample-time", DT,
          "--input", "u=sine(amplitude=5, frequency=0.2)", "--parameter", "m_load=20",
          *[a for k, v in NOISE.items() for a in ("--noise", f"{k}={v}")], "--seed", 7,
          "-o", "meas.csv", cwd=d)
    return d


def test_cli_init_estimate_run_report_and_export(cli_work):
    d = cli_work
    proc = fmukf("init", "crane.fmu", "-o", "f.toml", "--estimate", "m_load", "--algorithm",
                 "ekf", "--sample-time", DT, "--integrator", "rk4", "--step", DT, cwd=d)
    assert "estimated parameters: m_load" in proc.stdout
    doc = tomlkit.parse((d / "f.toml").read_text())
    entry = doc["parameters"]["m_load"]
    assert (entry["init"], entry["P0"], entry["Q"]) == (20.0, 4.0, 0.0)
    entry["init"], entry["P0"], entry["min"] = 15.0, 25.0, 1.0
    for name, table in doc["outputs"].items():
        table["R"] = NOISE[name] ** 2
    (d / "f.toml").write_text(tomlkit.dumps(doc))
    proc = fmukf("run", "f.toml", "meas.csv", "-o", "est.csv", cwd=d)
    assert "estimated tunable parameter(s) m_load are written in event mode" in proc.stdout
    est = read_csv(d / "est.csv")
    cols = list(est)
    assert cols.index("m_load") == cols.index("revolute2.w") + 1
    assert cols.index("m_load:sd") == cols.index("revolute2.w:sd") + 1
    assert est["m_load"][0] == pytest.approx(15.0) and est["m_load:sd"][0] == pytest.approx(5.0)
    err = est["m_load"][-1] - 20.0
    assert abs(err) < 0.4 and abs(err) < 3 * est["m_load:sd"][-1], (est["m_load"][-1],
                                                                   est["m_load:sd"][-1])
    fmukf("report", "est.csv", "--measurements", "meas.csv", "-o", "report", cwd=d)
    assert (d / "report" / "states.png").stat().st_size > 0
    meas = read_csv(d / "meas.csv")
    # without the spec's names drawn like a state, with them as a parameter
    assert "m_load" in [v.name for v in read_tables(est, meas).states]
    assert [v.name for v in read_tables(est, meas, parameters=["m_load"]).parameters] == \
        ["m_load"]
    assert report_metrics(est, meas).nees.dof == 6           # NEES over the known truths
    assert report_metrics(est).nees.dof == 6                 # ... from nees_dof, no truth at hand
    fmukf("export", "f.toml", "-o", "est.fmu", cwd=d)   # tests/test_export.py runs it
    with zipfile.ZipFile(d / "est.fmu") as z:
        xml = z.read("modelDescription.xml").decode()
    assert 'name="x_m_load"' in xml and 'name="sd_m_load"' in xml


# ---- the FMU's declared ranges (tests/fmus/gain_bounded) -----------------------------
def test_declared_ranges_are_written_by_init_and_kept_by_a_spec(tmp_path):
    """``--estimate`` copies the FMU's declared min / max (min only on a, both on b, max
    only on c); a spec that drops one, or widens it, is refused naming the key, so the
    estimate's transform keeps every value the FMU is handed inside the FMU's range."""
    from conftest import build_test_fmu

    fmu = tmp_path / "bounded.fmu"
    shutil.copy(build_test_fmu("gain_bounded", 2), fmu)
    spec = FilterSpec.from_fmu(fmu, sample_time=0.1, integrator="rk4",
                               estimate=("a", "b", "c"))
    got = {p.name: (p.init, p.min, p.max) for p in spec.estimated}
    assert got == {"a": (1.0, 0.1, None), "b": (2.0, 0.5, 5.0), "c": (0.5, None, 2.0)}
    path = tmp_path / "f.toml"
    spec.save(path)
    text = path.read_text()
    assert FilterSpec.load(path).estimated == spec.estimated
    b_table = text[text.index("[parameters.b]"):text.index("[parameters.c]")]
    for old, new, message in [
            ("min = 0.5", "min = 0.25", r"parameters\.b\.min: 0\.25 lies outside the FMU's "
                                        r"declared min = 0\.5 for 'b'"),
            ("max = 5.0", "max = 6.0", r"parameters\.b\.max: 6\.0 lies outside the FMU's "
                                       r"declared max = 5\.0 for 'b'"),
            ("min = 0.5", "", r"parameters\.b: bounded\.fmu declares min = 0\.5 for 'b'; give "
                              r"min = 0\.5 \(or a bound inside the FMU's range\)"),
            ("max = 5.0", "", r"parameters\.b: bounded\.fmu declares max = 5\.0 for 'b'; give "
                              r"max = 5\.0")]:
        old_line = next(line for line in b_table.splitlines() if line.startswith(old))
        bad = tmp_path / "bad.toml"
        bad.write_text(text.replace(b_table, b_table.replace(old_line + "\n",
                                                             new + "\n" if new else "")))
        with pytest.raises(SpecError, match=message):
            FilterSpec.load(bad)
    narrower = tmp_path / "narrower.toml"   # a range inside the FMU's is fine
    old_line = next(line for line in b_table.splitlines() if line.startswith("max = 5.0"))
    narrower.write_text(text.replace(b_table, b_table.replace(old_line, "max = 3.0")))
    assert FilterSpec.load(narrower).estimated[1].max == 3.0
