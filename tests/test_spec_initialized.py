"""`fmukf init` starts where the FMU starts: init from the initialized instance, scaled defaults.

tests/fmus/calculated_start declares its two states with initial="calculated" and
no start; its initialization sets p = p_set = 1.2e5 N/m2 (nominal 1e5) and
c = c_eq = 2e-3 kg/m3 (no nominal).
"""

from __future__ import annotations

import re

import pytest

from conftest import build_test_fmu
from fmukf.fmu import read_description
from fmukf.simulate import simulate
from fmukf.spec import FilterSpec

P_SET, C_EQ = 1.2e5, 2e-3


@pytest.mark.parametrize("fmi_version", [2, 3])
def test_init_comes_from_the_initialized_fmu_and_scales_the_defaults(fmi_version, tmp_path):
    path = build_test_fmu("calculated_start", fmi_version)
    desc = read_description(path)
    assert [(v.start, v.initial) for v in desc.states] == [(None, "calculated")] * 2
    spec = FilterSpec.from_fmu(path, sample_time=0.01)
    p, c = spec.state("p"), spec.state("c")
    assert (p.init, c.init) == (P_SET, C_EQ)
    # 10 % of each state's scale: max(|init|, nominal) for p, |init| for c (no nominal)
    assert p.P0 == pytest.approx((0.1 * P_SET) ** 2, rel=5e-3)
    assert c.P0 == pytest.approx((0.1 * C_EQ) ** 2, rel=5e-3)
    assert p.Q == pytest.approx((0.01 * P_SET) ** 2 * 0.01, rel=5e-3)
    assert c.Q == pytest.approx((0.01 * C_EQ) ** 2 * 0.01, rel=5e-3)
    assert spec.output("p_measured").R == pytest.approx((0.01 * P_SET) ** 2, rel=5e-3)
    assert spec.output("c_measured").R == pytest.approx((0.01 * C_EQ) ** 2, rel=5e-3)
    # and simulate starts from the same state, by the same function
    table = simulate(path, stop=0.1, sample_time=0.05)
    assert (table["p:true"][0], table["c:true"][0]) == (p.init, c.init)
    # the FMU's unit next to every number
    text = spec.save(tmp_path / "filter.toml").read_text()
    block = text[text.index("[states.p]"):text.index("[states.c]")]
    assert re.search(r"^init = 120000\.0 # N/m2$", block, re.M)
    assert re.search(r"^P0 = \S+ # \(N/m2\)\^2$", block, re.M)
    assert re.search(r"^Q = \S+ # \(N/m2\)\^2 per filter period$", block, re.M)
    assert re.search(r"^R = \S+ # \(kg/m3\)\^2$", text[text.index("[outputs.c_measured]"):],
                     re.M)
    assert FilterSpec.load(tmp_path / "filter.toml") == spec


def test_init_without_a_usable_binary_falls_back_to_start_values_and_says_so(tmp_path):
    import zipfile

    import fmpy

    src = build_test_fmu("no_directional", 2)
    other = tmp_path / "win.fmu"
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(other, "w") as zout:
        for info in zin.infolist():
            zout.writestr(info.filename.replace(f"binaries/{fmpy.platform}/", "binaries/win64/"),
                          zin.read(info.filename))
    with pytest.warns(RuntimeWarning, match=r"cannot initialize the FMU here .*start values"):
        spec = FilterSpec.from_fmu(other)
    assert (spec.state("x").init, spec.state("v").init) == (1.0, 0.0)


@pytest.mark.parametrize("damage", ["garbage binary", "zip slip member", "empty binary"])
def test_init_on_an_fmu_that_cannot_be_loaded_here_is_an_error_and_writes_no_spec(tmp_path,
                                                                                  damage):
    """Only an FMU without a binary for this platform falls back to the start values; one
    whose archive or binary is damaged fails at init (its run would fail the same way)."""
    import subprocess
    import sys
    import zipfile

    import fmpy

    src = build_test_fmu("no_directional", 2)
    bad = tmp_path / "bad.fmu"
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(bad, "w") as zout:
        for info in zin.infolist():
            data = zin.read(info.filename)
            if info.filename.startswith(f"binaries/{fmpy.platform}/"):
                data = {"garbage binary": b"\x7fELF not really" * 64,
                        "empty binary": b""}.get(damage, data)
            zout.writestr(info.filename, data)
        if damage == "zip slip member":
            zout.writestr("../../escaped.txt", "outside")
    proc = subprocess.run([sys.executable, "-m", "fmukf", "init", "bad.fmu", "-o", "f.toml"],
                          cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 1, (proc.returncode, proc.stderr)
    assert "bad.fmu" in proc.stderr and "warning" not in proc.stderr.lower(), proc.stderr
    assert not (tmp_path / "f.toml").exists()
    assert not (tmp_path.parent / "escaped.txt").exists()
