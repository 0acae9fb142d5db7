"""The FMU builder: cache, parallel safety, plant description checks and build failures."""

from __future__ import annotations

import shutil
import threading
import zipfile

import pytest
from fmpy import simulate_fmu

from conftest import TEST_FMU_DIR
from fmukf import BuildError
from fmukf.examples import build_fmu, build_fmu_from_dir, cache_dir, double_pendulum
from fmukf.examples.plant import load_plant
from fmukf.examples.units import unit_exponents

INSTALL_HINT = "apt-get install cmake gcc"


@pytest.fixture
def plant_copy(tmp_path):
    """A private copy of the static-gain test plant (y = 2 u) to edit."""
    folder = tmp_path / "plant"
    shutil.copytree(TEST_FMU_DIR / "no_states", folder)
    return folder


def test_cache_dir_from_environment(monkeypatch, tmp_path):
    monkeypatch.setenv("FMUKF_CACHE_DIR", str(tmp_path / "a"))
    assert cache_dir() == tmp_path / "a"
    monkeypatch.delenv("FMUKF_CACHE_DIR")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert cache_dir() == tmp_path / "xdg" / "fmukf"


def test_build_is_cached_and_keyed_by_source(plant_copy, tmp_path):
    cache = tmp_path / "cache"
    first = build_fmu_from_dir(plant_copy, 2, cache=cache)
    stamp = first.stat().st_mtime_ns
    assert build_fmu_from_dir(plant_copy, 2, cache=cache) == first
    assert first.stat().st_mtime_ns == stamp
    res = simulate_fmu(str(first), stop_time=0.1, start_values={"u": 1.5}, output=["y"])
    assert res["y"][-1] == 3.0

    src = plant_copy / "model.c"
    src.write_text(src.read_text().replace("2.0 * r[VR_u]", "3.0 * r[VR_u]"))
    second = build_fmu_from_dir(plant_copy, 2, cache=cache)
    assert second != first and first.is_file()
    res = simulate_fmu(str(second), stop_time=0.1, start_values={"u": 1.5}, output=["y"])
    assert res["y"][-1] == 4.5
    with zipfile.ZipFile(second) as zf:
        names = zf.namelist()
    assert "modelDescription.xml" in names and "sources/plant_config.h" in names
    assert any(n.startswith("binaries/") for n in names)


def test_parallel_builds_of_one_key_agree(plant_copy, tmp_path):
    cache = tmp_path / "cache"
    results, errors = [], []

    def work():
        try:
            results.append(build_fmu_from_dir(plant_copy, 3, cache=cache))
        except Exception as e:  # collected and re-raised in the main thread
            errors.append(e)

    threads = [threading.Thread(target=work) for _ in range(3)]
    for th in threads:
        th.start()
    for th in threads:
        th.join()
    assert not errors
    assert len(set(results)) == 1
    assert zipfile.ZipFile(results[0]).testzip() is None
    assert [p.name for p in cache.iterdir() if p.suffix == ".fmu"] == [results[0].name]
    assert not [p for p in cache.iterdir() if p.name.startswith(".build-")]


def test_missing_cmake_is_a_build_error(plant_copy, tmp_path, monkeypatch):
    monkeypatch.setenv("FMUKF_CMAKE", "/nonexistent/cmake")
    with pytest.raises(BuildError) as info:
        build_fmu_from_dir(plant_copy, 2, cache=tmp_path / "cache")
    msg = str(info.value)
    assert "/nonexistent/cmake" in msg and INSTALL_HINT in msg and "FMUKF_CMAKE" in msg


def test_missing_compiler_is_a_build_error(plant_copy, tmp_path, monkeypatch):
    monkeypatch.setenv("CC", "/nonexistent/cc")
    with pytest.raises(BuildError) as info:
        build_fmu_from_dir(plant_copy, 2, cache=tmp_path / "cache")
    msg = str(info.value)
    assert "configuring the FMU build with CMake failed" in msg
    assert "cmake -S" in msg and "/nonexistent/cc" in msg and INSTALL_HINT in msg
    assert not list((tmp_path / "cache").glob("*.fmu"))


def test_broken_source_reports_compiler_output(plant_copy, tmp_path):
    (plant_copy / "model.c").write_text('#include "model.h"\nvoid model_evaluate(double *r) { r[VR_y] = ; }\n')
    with pytest.raises(BuildError) as info:
        build_fmu_from_dir(plant_copy, 3, cache=tmp_path / "cache")
    msg = str(info.value)
    assert "compiling the FMU failed" in msg and "cmake --build" in msg
    assert "model.c" in msg and "error" in msg


def write_toml(folder, text):
    (folder / "plant.toml").write_text(text)
    return folder


BASE = 'name = "P"\nsources = ["model.c"]\n'


@pytest.mark.parametrize("text, expected", [
    ('sources = ["model.c"]\n', "missing key 'name'"),
    ('name = "1bad"\nsources = ["model.c"]\n', "must be a C identifier"),
    ('name = "P"\nsources = ["nope.c"]\n', "source file 'nope.c'"),
    (BASE + "[capabilities]\nteleport = true\n", "unknown capability 'teleport'"),
    (BASE + '[[variable]]\nname = "x"\nkind = "sate"\nstart = 0.0\n', "kind 'sate' is not one of"),
    (BASE + '[[variable]]\nname = "x"\nkind = "state"\n', "a state needs a numeric 'start'"),
    (BASE + '[[variable]]\nname = "y"\nkind = "output"\nstart = 1.0\n', "must not have 'start'"),
    (BASE + '[[variable]]\nname = "x"\nkind = "state"\nstart = 0.0\nunit = "furlong"\n',
     "unknown factor 'furlong'"),
    (BASE + '[[variable]]\nname = "y"\nkind = "output"\ndependencies = ["q"]\n',
     "depends on 'q', which is not a state or input"),
    (BASE + '[[variable]]\nname = "u"\nkind = "input"\nstart = 0.0\n[[variable]]\nname = "u"\n'
            'kind = "input"\nstart = 0.0\n', "declared more than once"),
    (BASE + '[[variable]]\nname = "x"\nkind = "state"\nstart = 0.0\ncolour = 1\n', "unknown keys ['colour']"),
    ("name = \n", "not valid TOML"),
    (BASE + '[[variable]]\nname = "a.b"\nkind = "input"\nstart = 0.0\n[[variable]]\nname = "a_b"\n'
            'kind = "input"\nstart = 0.0\n', "map to the same C macro VR_a_b"),
    (BASE + '[[variable]]\nname = "x"\nkind = "state"\nstart = 0.0\nnominal = 0.0\n', "'nominal' must be positive"),
    (BASE + 'resources = ["table.txt"]\n', "resource file 'table.txt' listed in 'resources' does not exist"),
    (BASE + 'resources = "model.c"\n', "key 'resources' must be a list of file names"),
    (BASE + 'resources = [1]\n', "key 'resources' must be a list of file names, got 1 in it"),
    (BASE + 'resources = ["model.c", "./model.c"]\n',
     "resource files 'model.c' and './model.c' listed in 'resources' have the same name"),
])
def test_plant_description_errors_name_the_key(plant_copy, text, expected):
    write_toml(plant_copy, text)
    with pytest.raises(BuildError) as info:
        load_plant(plant_copy)
    assert expected in str(info.value)
    assert "plant.toml" in str(info.value)


def test_bad_arguments():
    with pytest.raises(BuildError, match="fmi_version must be 2 or 3"):
        build_fmu("crane", 4)
    with pytest.raises(BuildError, match=r"neither a bundled plant \(\['crane'\]\)"):
        build_fmu("no-such-plant")
    with pytest.raises(BuildError, match="does not exist"):
        build_fmu_from_dir("/nonexistent/plant")


def test_unit_exponents():
    assert unit_exponents("N.m.s/rad") == {"kg": 1, "m": 2, "s": -1, "rad": -1}
    assert unit_exponents("m/s2") == {"m": 1, "s": -2}
    assert unit_exponents("1/s") == {"s": -1}
    assert unit_exponents("kg/m3") == {"kg": 1, "m": -3}


def test_double_pendulum_uses_the_cache(crane_fmu2, crane_fmu3):
    assert double_pendulum() == crane_fmu2
    assert double_pendulum(3) == crane_fmu3
    assert crane_fmu2.parent == cache_dir()


@pytest.mark.parametrize("version", [2, 3], ids=["fmi2", "fmi3"])
def test_source_fmu_builds_with_fmpy_build_platform_binary(plant_copy, tmp_path, version):
    """The source FMU alone (SourceFiles / buildDescription.xml) is enough for FMPy's own builder."""
    import fmpy
    from fmpy.build import build_platform_binary
    from fmukf.examples.build import write_source_fmu

    unzipdir = tmp_path / "fmu"
    write_source_fmu(load_plant(plant_copy), version, unzipdir)
    (tmp_path / "build").mkdir()
    build_platform_binary(unzipdir, build_dir=tmp_path / "build")
    platform = fmpy.platform if version == 2 else fmpy.platform_tuple
    binary = unzipdir / "binaries" / platform / f"NoStates{fmpy.sharedLibraryExtension}"
    assert binary.is_file()
    res = simulate_fmu(str(unzipdir), stop_time=0.1, start_values={"u": -2.0}, output=["y"])
    assert res["y"][-1] == -4.0
