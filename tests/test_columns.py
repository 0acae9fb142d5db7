"""The column scheme (fmukf.columns, docs/outputs.md): names that do not clash keep their
plain columns; a name taken by an earlier kind (or by fmukf's own columns) gets its kind
as a suffix; the report reads every table back into the variables that wrote it."""

from __future__ import annotations

import numpy as np
import pytest

from fmukf.columns import RESERVED, data_input_columns, estimate_columns, read_estimate_columns
from fmukf.filters import EKF, run_filter
from fmukf.models import LinearModel
from fmukf.report.tables import read_tables
from fmukf.simulate import simulate

CRANE = ("prismatic.s", "prismatic.v", "rev.phi", "rev.w", "revolute2.phi", "revolute2.w")


def test_names_that_do_not_clash_keep_their_own_name():
    states, outputs = estimate_columns(CRANE + ("m_load",), ("s", "phi"), ("m_load",))
    assert states == CRANE + ("m_load",) and outputs == ("s", "phi")
    assert data_input_columns(("u",), ("s", "phi")) == ("u",)


@pytest.mark.parametrize("states, parameters, outputs, expected", [
    (("x0", "x1"), (), ("x0", "x1"), (("x0", "x1"), ("x0:output", "x1:output"))),
    (("x", "mu"), ("mu",), ("mu", "y"), (("x", "mu"), ("mu:output", "y"))),
    (("nis", "a"), (), ("time", "nees"), (("nis:state", "a"), ("time:output", "nees:output"))),
    (("nees_dof",), (), ("y",), (("nees_dof:state",), ("y",))),
    (("y",), (), ("y", "y:output"), (("y",), ("y:output", "y:output:output"))),
    (("y:output",), (), ("y",), (("y:output",), ("y",))),
])
def test_a_name_taken_gets_its_kind(states, parameters, outputs, expected):
    assert estimate_columns(states, outputs, parameters) == expected
    assert set(RESERVED) == {"time", "nis", "nees", "nees_dof"}


def test_an_input_named_like_an_output_or_time_gets_its_kind():
    assert data_input_columns(("y", "time", "u"), ("y",)) == ("y:input", "time:input", "u")


def test_a_run_table_reads_back_into_its_variables():
    """A linear plant whose output 'a' is another quantity than its state 'a' (y = a + b):
    the table holds both, and the report finds the state, the output and its columns."""
    model = LinearModel(np.eye(2), np.array([[1.0, 1.0]]), state_names=["a", "b"],
                        output_names=["a"])
    run = run_filter(EKF(model, [0.0, 0.0], [1.0, 1.0], [0.1, 0.1], [0.1]), [0.0, 1.0, 2.0],
                     None, [[1.0], [2.0], [np.nan]])
    table = run.to_table()
    assert list(table) == ["time", "a", "b", "a:sd", "b:sd", "a:output", "a:output:innovation",
                           "a:output:gated", "nis"]
    np.testing.assert_array_equal(table["a:output"], run.outputs[:, 0])
    states, outputs = read_estimate_columns(table)
    assert states == ["a", "b"] and outputs == [("a", "a:output")]
    tab = read_tables({**table, "a:output:sd": np.ones(3)}, None)
    assert [(v.name, v.kind, v.column) for v in tab.states + tab.outputs] == [
        ("a", "state", "a"), ("b", "state", "b"), ("a", "output", "a:output")]


def test_simulate_keeps_a_state_and_an_output_of_one_name_apart():
    """On a linear plant with y = a + b named 'a', the state's truth and the output's
    differ, each in its own column."""
    model = LinearModel(np.array([[0.9, 0.0], [0.0, 0.8]]), np.array([[1.0, 1.0]]),
                        B=np.array([[1.0], [0.0]]), state_names=["a", "b"],
                        output_names=["a"], input_names=["time"])
    table = simulate(model, stop=0.3, sample_time=0.1, x0=[1.0, 2.0],
                     inputs={"time": 0.0})
    assert list(table) == ["time", "time:input", "a", "a:true", "b:true", "a:output:true"]
    np.testing.assert_allclose(table["a:output:true"], table["a:true"] + table["b:true"])
    np.testing.assert_allclose(table["a:true"], [1.0, 0.9, 0.81, 0.729])


def test_an_fmi_name_still_taken_gets_the_first_free_number():
    from fmukf.export import _fmi_name, free_name

    taken = {"nis", "x_a_b"}
    assert _fmi_name("x_", "a.b") == "x_a_b" == _fmi_name("x_", "a_b")
    assert free_name("x_a_b", taken) == "x_a_b_2"
    assert free_name("x_a_b", taken | {"x_a_b_2"}) == "x_a_b_3"
    assert free_name("nis", taken) == "nis_2" and free_name("x_c", taken) == "x_c"
