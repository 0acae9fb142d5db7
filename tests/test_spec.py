"""The filter spec: generation from the crane FMU, lossless TOML round trips, validation."""

from __future__ import annotations

import math
import re
import shutil
from pathlib import Path

import numpy as np
import pytest

from fmukf import SpecError
from fmukf.fmu import read_description
from fmukf.spec import ALGORITHMS, FilterSpec, integrator_names

CRANE_STATES = ("prismatic.s", "prismatic.v", "rev.phi", "rev.w", "revolute2.phi",
                "revolute2.w")


@pytest.fixture(scope="module")
def crane_dir(tmp_path_factory) -> Path:
    from fmukf.examples import double_pendulum

    folder = tmp_path_factory.mktemp("crane")
    shutil.copy(double_pendulum(), folder / "crane.fmu")
    return folder


@pytest.fixture(scope="module")
def crane_spec_text(crane_dir) -> str:
    spec = FilterSpec.from_fmu(crane_dir / "crane.fmu", algorithm="ekf", sample_time=0.02)
    path = spec.save(crane_dir / "generated.toml")
    return path.read_text()


def write(folder: Path, text: str, name: str = "filter.toml") -> Path:
    path = folder / name
    path.write_text(text)
    return path


def line_of(text: str, pattern: str, after: str | None = None) -> int:
    """1-based line of the first line matching ``pattern`` (after the line matching ``after``)."""
    lines = text.splitlines()
    start = 0
    if after is not None:
        start = next(i for i, s in enumerate(lines) if re.search(after, s)) + 1
    return next(i for i in range(start, len(lines)) if re.search(pattern, lines[i])) + 1


# ---- generation ---------------------------------------------------------------
def test_generated_spec_names_exactly_the_crane_variables(crane_dir):
    spec = FilterSpec.from_fmu(crane_dir / "crane.fmu")
    assert spec.state_names == CRANE_STATES
    assert spec.input_names == ("u",)
    assert spec.output_names == ("s", "phi")
    assert [o.column for o in spec.outputs] == ["s", "phi"]
    assert [i.column for i in spec.inputs] == ["u"]
    desc = read_description(crane_dir / "crane.fmu")
    assert set(spec.parameters) == {p.name for p in desc.parameters
                                    if p.is_real and isinstance(p.start, (int, float))}
    assert set(spec.parameters) >= {"m_trolley", "m_load", "length"}


def test_generated_defaults_follow_the_documented_rules(crane_dir):
    dt = 0.02
    spec = FilterSpec.from_fmu(crane_dir / "crane.fmu", sample_time=dt)
    desc = read_description(crane_dir / "crane.fmu")

    def scale(v):
        start = float(v.start) if isinstance(v.start, (int, float)) else 0.0
        s = max(abs(start), abs(v.nominal if v.nominal is not None else 1.0))
        return s or 1.0

    for v, s in zip(desc.states, spec.states):
        start = float(v.start) if isinstance(v.start, (int, float)) else 0.0
        assert s.init == start
        assert s.P0 == pytest.approx((0.1 * scale(v)) ** 2, rel=1e-3)
        assert s.Q == pytest.approx((0.01 * scale(v)) ** 2 * dt, rel=1e-3)
    # outputs declare no nominal: scaled by their initial value (s = 0 -> 1; phi = rev.phi +
    # pi/2 = 10 degrees at the start)
    output_scale = {"s": 1.0, "phi": np.deg2rad(10.0)}
    for o in spec.outputs:
        assert o.R == pytest.approx((0.01 * output_scale[o.name]) ** 2, rel=5e-3)  # 3 digits
    assert spec.sample_time == dt and spec.sample_factor == 1
    assert spec.integrator.method == "rk4" and spec.integrator.step == pytest.approx(dt / 10)
    cv = FilterSpec.from_fmu(crane_dir / "crane.fmu", integrator="cvode")
    assert (cv.integrator.rtol, cv.integrator.atol, cv.integrator.step) == (1e-6, 1e-8, None)


def test_generated_file_explains_itself_with_units(crane_spec_text):
    text = crane_spec_text
    for phrase in ("process-noise variance per filter period", "measurement-noise variance",
                   "filter period = sample_factor x sample_time", "relative to this file"):
        assert phrase in text
    assert re.search(r'^\[states\."prismatic\.s"\].*#.*unit m', text, re.M)
    assert 'path = "crane.fmu"' in text


# ---- round trips ---------------------------------------------------------------
def test_unedited_spec_saves_byte_for_byte(crane_dir, crane_spec_text, tmp_path):
    path = write(crane_dir, crane_spec_text, "same.toml")
    spec = FilterSpec.load(path)
    again = spec.save(crane_dir / "same-saved.toml")
    assert again.read_text() == crane_spec_text
    assert FilterSpec.load(again) == spec


def test_init_edit_load_save_load_keeps_edits_and_comments(crane_dir, crane_spec_text):
    original = FilterSpec.load(write(crane_dir, crane_spec_text, "orig.toml"))
    lines = crane_spec_text.splitlines(keepends=True)
    q_line = line_of(crane_spec_text, r"^Q = ", after=r'^\[states\."rev\.phi"\]') - 1
    r_line = line_of(crane_spec_text, r"^R = ", after=r"^\[outputs\.s\]") - 1
    lines[q_line] = "Q = 2.5e-05  # tuned by hand\n"
    lines[r_line] = "R = 0.0004\n"
    lines.insert(0, "# crane EKF, second attempt\n")
    edited_text = "".join(lines).replace('algorithm = "ekf"', 'algorithm = "ukf-sr"')
    edited = FilterSpec.load(write(crane_dir, edited_text, "edited.toml"))

    expected = original.with_states(**{"rev.phi": {"Q": 2.5e-5}}).with_outputs(s={"R": 4e-4})
    from dataclasses import replace
    expected = replace(expected, algorithm="ukf-sr")
    assert edited == expected
    assert edited != original

    saved = edited.save(crane_dir / "edited-saved.toml")
    assert saved.read_text() == edited_text
    assert FilterSpec.load(saved) == edited


def test_programmatic_change_keeps_the_users_comments(crane_dir, crane_spec_text):
    text = crane_spec_text.replace('[outputs.s]', '[outputs.s]  # laser sensor', 1)
    spec = FilterSpec.load(write(crane_dir, text, "c.toml"))
    changed = spec.with_states(**{"prismatic.s": {"init": 0.25, "min": -2.0, "max": 2.0}})
    out = changed.save(crane_dir / "c-saved.toml").read_text()
    assert "[outputs.s]  # laser sensor" in out
    reloaded = FilterSpec.load(crane_dir / "c-saved.toml")
    assert reloaded == changed
    assert reloaded.state("prismatic.s").min == -2.0
    assert out.count("\n") == text.count("\n") + 2  # two new keys, nothing else moved


def test_saving_elsewhere_rewrites_the_relative_fmu_path(crane_dir, crane_spec_text, tmp_path):
    spec = FilterSpec.load(write(crane_dir, crane_spec_text, "here.toml"))
    sub = tmp_path / "deeper" / "folder"
    sub.mkdir(parents=True)
    moved = FilterSpec.load(spec.save(sub / "moved.toml"))
    assert moved.fmu_path.resolve() == (crane_dir / "crane.fmu").resolve()
    assert not Path(moved.fmu).is_absolute()
    assert moved == spec


# ---- validation ------------------------------------------------------------------
def _edit_state(text: str, state: str, key: str, value: str) -> str:
    pattern = rf'(\[states\."{re.escape(state)}"\][^\[]*?^{key} = )[^\n]*'
    new, n = re.subn(pattern, rf"\g<1>{value}", text, count=1, flags=re.M | re.S)
    assert n == 1
    return new


BAD_VALUES = [
    # (description, edit, expected message parts, key whose line is reported)
    ("negative Q", lambda t: _edit_state(t, "rev.phi", "Q", "-1e-6"),
     [r'states\."rev\.phi"\.Q', "variance >= 0", "-1e-06"], ("rev.phi", "Q")),
    ("nan P0", lambda t: _edit_state(t, "rev.w", "P0", "nan"),
     [r'states\."rev\.w"\.P0', "positive finite variance", "nan"], ("rev.w", "P0")),
    ("infinite init", lambda t: _edit_state(t, "prismatic.v", "init", "inf"),
     [r'states\."prismatic\.v"\.init', "finite"], ("prismatic.v", "init")),
    ("text Q", lambda t: _edit_state(t, "prismatic.s", "Q", '"small"'),
     [r'states\."prismatic\.s"\.Q', "must be a number", "'small'"], ("prismatic.s", "Q")),
    ("misspelt key", lambda t: _edit_state(t, "prismatic.s", "Q", "1e-6\nq0 = 3"),
     [r'states\."prismatic\.s"\.q0', "unknown key", "init, Q, P0, min, max"], None),
]


@pytest.mark.parametrize("case", BAD_VALUES, ids=[c[0] for c in BAD_VALUES])
def test_bad_values_name_the_key_and_line(crane_dir, crane_spec_text, case):
    _, edit, parts, key = case
    text = edit(crane_spec_text)
    path = write(crane_dir, text, "bad.toml")
    with pytest.raises(SpecError) as err:
        FilterSpec.load(path)
    msg = str(err.value)
    assert str(path) in msg
    for part in parts:
        assert re.search(part, msg), (part, msg)
    if key is not None:
        line = line_of(text, rf"^{key[1]} = ", after=rf'^\[states\."{re.escape(key[0])}"\]')
    else:
        line = line_of(text, r"^q0 = ")
    assert f"line {line}:" in msg


def test_negative_R_names_the_output(crane_dir, crane_spec_text):
    text = re.sub(r"(\[outputs\.phi\][^\n]*\n(?:#.*\n)*)R = [^\n]*", r"\g<1>R = -0.5",
                  crane_spec_text)
    with pytest.raises(SpecError, match=r'outputs\.phi\.R: must be a positive finite variance, '
                                        r'got -0\.5'):
        FilterSpec.load(write(crane_dir, text, "r.toml"))


def test_malformed_toml_reports_file_line_and_column(crane_dir, crane_spec_text):
    text = crane_spec_text.replace('algorithm = "ekf"', 'algorithm = "ekf', 1)
    path = write(crane_dir, text, "broken.toml")
    with pytest.raises(SpecError) as err:
        FilterSpec.load(path)
    msg = str(err.value)
    line = line_of(text, r'^algorithm = "ekf$')
    assert msg.startswith(f"{path}, line {line}, column ")
    assert "malformed TOML" in msg


@pytest.mark.parametrize("old, new, parts", [
    ('algorithm = "ekf"', 'algorithm = "pf"',
     ["filter.algorithm", "'pf'", ", ".join(ALGORITHMS)]),
    ('method = "rk4"', 'method = "rk45"',
     ["integrator.method", "'rk45'", ", ".join(integrator_names())]),
    ('mode = "auto"', 'mode = "co-sim"', ["fmu.mode", "auto, me, cs, cs-set-states"]),
    ("sample_factor = 1", "sample_factor = 0", ["filter.sample_factor", "whole number >= 1"]),
    ("sample_factor = 1", "sample_factor = 1.5", ["filter.sample_factor", "1.5"]),
    ("sample_time = 0.02", "sample_time = -0.02", ["filter.sample_time", "positive"]),
    ('method = "rk4"', 'method = "rk4"\nmax_events = 0',
     ["integrator.max_events", "whole number >= 1", "got 0"]),
    ('method = "rk4"', 'method = "rk4"\nmax_events = 2.5',
     ["integrator.max_events", "whole number >= 1", "got 2.5"]),
    ('method = "rk4"', 'method = "rk4"\nmax_events = true',
     ["integrator.max_events", "whole number >= 1", "got True"]),
    ('method = "rk4"', 'method = "fmu"\nmax_events = 5',
     ["integrator.max_events", 'method "fmu"', "leave max_events out"]),
])
def test_bad_names_and_settings_list_what_is_valid(crane_dir, crane_spec_text, old, new, parts):
    assert old in crane_spec_text
    text = crane_spec_text.replace(old, new, 1)
    with pytest.raises(SpecError) as err:
        FilterSpec.load(write(crane_dir, text, "names.toml"))
    msg = str(err.value)
    for part in parts:
        assert part in msg, (part, msg)
    last = new.split("\n")[-1]   # the line the message names: the key added last
    assert f"line {line_of(text, '^' + re.escape(last) + '$')}:" in msg


@pytest.mark.parametrize("old, new, parts", [
    ("[outputs.phi]", "[outputs.theta]", ["outputs.theta", "not an output", "'s', 'phi'"]),
    ("[inputs.u]", "[inputs.force]", ["inputs.force", "not an input", "valid inputs: 'u'"]),
    ("m_load = ", "m_lod = ", ["parameters.m_lod", "not a parameter", "'m_load'"]),
])
def test_unknown_variable_names_list_the_valid_ones(crane_dir, crane_spec_text, old, new, parts):
    text = crane_spec_text.replace(old, new, 1)
    with pytest.raises(SpecError) as err:
        FilterSpec.load(write(crane_dir, text, "unknown.toml"))
    msg = str(err.value)
    for part in parts:
        assert part in msg, (part, msg)
    assert f"line {line_of(text, '^' + re.escape(new))}:" in msg


def test_spec_state_the_fmu_lacks_is_named_as_such(crane_dir, crane_spec_text):
    text = crane_spec_text.replace('[states."revolute2.w"]', '[states."cart.x"]')
    with pytest.raises(SpecError) as err:
        FilterSpec.load(write(crane_dir, text, "changed.toml"))
    msg = str(err.value)
    assert "'cart.x' is not a state of crane.fmu; its states are: 'prismatic.s'" in msg
    assert "changed since" not in msg and "fmukf init" in msg


def test_fmu_state_the_spec_lacks_is_named(crane_dir, crane_spec_text):
    start = crane_spec_text.index('[states."revolute2.w"]')
    end = crane_spec_text.index("[", start + 5)
    text = crane_spec_text[:start] + crane_spec_text[end:]
    with pytest.raises(SpecError) as err:
        FilterSpec.load(write(crane_dir, text, "short.toml"))
    assert "crane.fmu has state(s) 'revolute2.w' that the spec lacks" in str(err.value)


def test_missing_fmu_and_missing_tables(crane_dir, crane_spec_text, tmp_path):
    path = write(tmp_path, crane_spec_text, "alone.toml")  # crane.fmu is not next to it
    with pytest.raises(SpecError, match=r"fmu\.path: the FMU 'crane\.fmu' \(resolved to .*"
                                        r"crane\.fmu\) does not exist"):
        FilterSpec.load(path)
    assert FilterSpec.load(path, check_fmu=False).fmu == "crane.fmu"
    no_outputs = re.sub(r"\[outputs\.[a-z]+\][^\n]*\n(?:#.*\n)*R = .*\ncolumn = .*\n\n?", "",
                        crane_spec_text)
    with pytest.raises(SpecError, match=r"missing required table \[outputs\]"):
        FilterSpec.from_toml(no_outputs)
    with pytest.raises(SpecError, match="spec file .*nowhere.toml does not exist"):
        FilterSpec.load(tmp_path / "nowhere.toml")


def test_bounds_must_contain_init(crane_dir, crane_spec_text):
    text = _edit_state(crane_spec_text, "prismatic.s", "init", "3.0\nmin = -1.0\nmax = 1.0")
    with pytest.raises(SpecError, match=r'states\."prismatic\.s"\.init: init = 3\.0 lies '
                                        r'outside \[min, max\] = \[-1\.0, 1\.0\]'):
        FilterSpec.load(write(crane_dir, text, "bounds.toml"))


def test_from_fmu_rejects_bad_arguments(crane_dir):
    fmu = crane_dir / "crane.fmu"
    with pytest.raises(SpecError, match="sample_time must be a positive finite number"):
        FilterSpec.from_fmu(fmu, sample_time=-1.0)
    with pytest.raises(SpecError, match="unknown integrator 'rk5'; valid integrators: euler"):
        FilterSpec.from_fmu(fmu, integrator="rk5")
    with pytest.raises(SpecError, match="unknown algorithm 'kalman'; valid algorithms: ekf, "
                                        "ekf-sr, ukf, ukf-sr"):
        FilterSpec.from_fmu(fmu, algorithm="kalman")
    assert math.isclose(FilterSpec.from_fmu(fmu, sample_time=0.05).filter_period, 0.05)


def test_filter_options_are_checked_by_name(crane_dir, crane_spec_text):
    assert "[filter.options]" in crane_spec_text
    text = crane_spec_text.replace("[filter.options]\n", "[filter.options]\nalpah = 0.5\n", 1)
    with pytest.raises(SpecError) as err:
        FilterSpec.load(write(crane_dir, text, "opts.toml"))
    msg = str(err.value)
    assert f"line {line_of(text, '^alpah = ')}: filter.options.alpah: unknown filter option" in msg
    assert "alpha, beta, kappa" in msg and "joseph" in msg and "repair" in msg
    text = crane_spec_text.replace("[filter.options]\n", "[filter.options]\njoseph = false\n", 1)
    spec = FilterSpec.load(write(crane_dir, text, "opts.toml"))
    assert spec.options == {"joseph": False}
    assert spec.save(crane_dir / "opts-saved.toml").read_text() == text


def test_spec_for_the_cached_example_writes_a_stable_reference(tmp_path):
    from fmukf.examples import double_pendulum

    spec = FilterSpec.from_fmu(double_pendulum())          # a hash-named file in the cache
    assert spec.fmu == "fmukf:examples/double_pendulum"
    text = spec.save(tmp_path / "f.toml").read_text()
    assert 'path = "fmukf:examples/double_pendulum"' in text and ".cache" not in text
    again = FilterSpec.load(tmp_path / "f.toml")
    assert again.fmu_path == double_pendulum() and again == spec
    with pytest.raises(SpecError, match="unknown FMU reference 'fmukf:examples/nothing'"):
        FilterSpec.load(write(tmp_path, text.replace("double_pendulum", "nothing"), "g.toml"))
