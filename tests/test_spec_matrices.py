"""Full Q / P0 / R matrices, per-output gates and a time-varying R in the spec."""

from __future__ import annotations

import re
import shutil

import numpy as np
import pytest

from fmukf import DataError, Estimator, SpecError
from fmukf.spec import FilterSpec

STATES = ("prismatic.s", "prismatic.v", "rev.phi", "rev.w", "revolute2.phi", "revolute2.w")


@pytest.fixture(scope="module")
def crane_dir(tmp_path_factory):
    from fmukf.examples import double_pendulum

    folder = tmp_path_factory.mktemp("crane_matrices")
    shutil.copy(double_pendulum(), folder / "crane.fmu")
    return folder


@pytest.fixture(scope="module")
def base_text(crane_dir) -> str:
    spec = FilterSpec.from_fmu(crane_dir / "crane.fmu", algorithm="ekf", sample_time=0.02)
    return spec.save(crane_dir / "base.toml").read_text()


Q_FULL = np.diag([1e-6, 1e-4, 1e-6, 1e-4, 1e-6, 1e-4])
Q_FULL[0, 1] = Q_FULL[1, 0] = 5e-6


def matrix_block(M, key="Q", names=STATES) -> str:
    rows = "\n".join(f'"{n}" = [{", ".join(repr(float(v)) for v in row)}]'
                     for n, row in zip(names, M))
    return f"\n[matrices.{key}]\n{rows}\n"


def without_key(text: str, key: str) -> str:
    return re.sub(rf"^{key} = .*\n", "", text, flags=re.M)


def load(folder, text, name="m.toml"):
    path = folder / name
    path.write_text(text)
    return FilterSpec.load(path)


def test_full_Q_round_trips_and_reaches_the_filter(crane_dir, base_text):
    text = without_key(base_text, "Q") + matrix_block(Q_FULL)
    spec = load(crane_dir, text)
    assert spec.matrices["Q"][0][1] == 5e-6 and spec.state("prismatic.v").Q == 1e-4
    assert spec.to_toml(crane_dir) == text                  # byte for byte
    again = FilterSpec.from_toml(spec.to_toml(crane_dir), base_dir=crane_dir)
    assert again == spec
    est = Estimator(spec)
    np.testing.assert_array_equal(est.new_filter().Q, Q_FULL)
    # a spec built in Python writes the matrix too
    fresh = FilterSpec.from_toml(FilterSpec(spec.fmu, spec.states, spec.outputs, spec.inputs,
                                            matrices=spec.matrices, base_dir=crane_dir)
                                 .to_toml(crane_dir), base_dir=crane_dir)
    assert fresh.matrices == spec.matrices


@pytest.mark.parametrize("change, fragments", [
    (lambda M: M.__setitem__((0, 1), 6e-6), ["matrices.Q", "must be symmetric",
                                             "['prismatic.s', 'prismatic.v'] = 6e-06"]),
    (lambda M: M.__setitem__((0, 1), 1e-3) or M.__setitem__((1, 0), 1e-3),
     ["matrices.Q", "positive semi-definite", "smallest eigenvalue"]),
    (lambda M: M.__setitem__((2, 2), -1.0), ["variance of state 'rev.phi' must be >= 0"]),
])
def test_bad_matrices_are_refused_naming_the_states(crane_dir, base_text, change, fragments):
    M = Q_FULL.copy()
    change(M)
    with pytest.raises(SpecError) as err:
        load(crane_dir, without_key(base_text, "Q") + matrix_block(M))
    for part in fragments:
        assert part in str(err.value), (part, str(err.value))


def test_matrix_layout_errors(crane_dir, base_text):
    text = without_key(base_text, "Q")
    short = matrix_block(Q_FULL[:5, :5], names=STATES[:5])
    with pytest.raises(SpecError, match=r"matrices.Q: needs one row per state .* missing "
                                        r"'revolute2.w'"):
        load(crane_dir, text + short)
    with pytest.raises(SpecError, match=r"must be a list of 6 numbers"):
        load(crane_dir, text + matrix_block(Q_FULL).replace("[1e-06, 5e-06", "[1e-06", 1))
    with pytest.raises(SpecError, match=r"states.\"prismatic.s\".Q: given here and in "
                                        r"\[matrices.Q\]"):
        load(crane_dir, base_text + matrix_block(Q_FULL))
    R = np.array([[1e-4, 2e-4], [2e-4, 1e-4]])
    with pytest.raises(SpecError, match=r"matrices.R.*positive definite"):
        load(crane_dir, without_key(base_text, "R") + matrix_block(R, "R", ("s", "phi")))


def test_gate_and_R_column_in_the_spec(crane_dir, base_text):
    text = base_text.replace('column = "phi"', 'column = "phi"\ngate = false\nR_column = "phi_var"')
    spec = load(crane_dir, text)
    assert spec.output("phi").gate is False and spec.output("phi").R_column == "phi_var"
    assert spec.output("s").gate is None
    assert spec.to_toml(crane_dir) == text
    est = Estimator(spec)
    flt = est.new_filter()
    assert np.isnan(flt.gate.probabilities[1]) and flt.gate.probabilities[0] == 1e-9
    data = {"time": np.arange(3) * 0.02, "u": np.zeros(3), "s": np.zeros(3),
            "phi": np.full(3, -1.3962634), "phi_var": np.array([1e-4, np.nan, 0.0])}
    with pytest.raises(DataError, match=r"R column 'phi_var' \(output 'phi'\) has 0.0 in "
                                        r"data row 3"):
        est.run(data)
    with pytest.raises(SpecError, match=r"gate: must be a probability in \(0, 1\)"):
        load(crane_dir, base_text.replace('column = "phi"', 'column = "phi"\ngate = 2.0'))
    with pytest.raises(SpecError, match=r"outputs.phi.R: must be a positive finite variance, "
                                        r"got 0 \(R = 0 makes"):
        load(crane_dir, re.sub(r'(\[outputs\."?phi"?\][^\[]*?)R = [^\n]*', r"\1R = 0.0",
                               base_text))


def test_time_varying_R_changes_the_update_like_a_per_sample_R(crane_dir, base_text):
    """A column of variances equals running the filter with that R at each update."""
    text = base_text.replace('column = "s"', 'column = "s"\nR_column = "s_var"')
    spec = load(crane_dir, text, "rvar.toml")
    est = Estimator(spec)
    n = 5
    t = np.arange(n) * 0.02
    s_var = np.array([1e-6, 1e-2, 1e-6, 1e-2, 1e-6])
    data = {"time": t, "u": np.ones(n), "s": 0.01 * np.arange(n),
            "phi": np.full(n, -1.3962634), "s_var": s_var}
    run = est.run(data).result
    flt = est.new_filter(t0=0.0)
    R_phi = est.R[1]
    for k in range(n):
        R = [s_var[k], R_phi]
        res = (flt.update(data_y(data, k), [1.0], t[k], R) if k == 0 else
               flt.step(t[k - 1], t[k], [1.0], data_y(data, k), R=R))
        np.testing.assert_array_equal(res.estimate.mean, run.means[k])


def data_y(data, k):
    return [data["s"][k], data["phi"][k]]
