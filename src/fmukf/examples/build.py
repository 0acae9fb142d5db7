"""Build binary FMUs from plant folders, with a content-addressed cache.

A plant folder (``plant.toml`` + C sources, see :mod:`fmukf.examples.plant`)
becomes a source FMU in a temporary folder: the generated XML and
``plant_config.h``, the generic wrapper (``fmi/``), the plant's sources and
the standard FMI headers shipped with FMPy. FMPy's CMake project
(``fmpy/c-code/CMakeLists.txt``, configured by
:func:`fmpy.build.create_cmake_settings`) compiles it; the result is zipped
and moved atomically into the cache, keyed by a hash of every input, the FMI
version and the platform. Parallel builders of the same key (pytest-xdist
workers) serialize on a lock file; readers never see a partial FMU.

Cache folder: ``$FMUKF_CACHE_DIR``, else ``$XDG_CACHE_HOME/fmukf``, else
``~/.cache/fmukf``. ``$FMUKF_CMAKE`` names the cmake executable (default
``cmake``); ``$CC`` the C compiler, as CMake reads it.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import shutil
import subprocess
import tempfile
import zipfile
from pathlib import Path

import fmpy
import fmpy.build

from fmukf.errors import BuildError
from fmukf.examples import model_description, plant_config, units
from fmukf.examples import plant as plant_toml
from fmukf.examples.plant import Plant, load_plant

WRAPPER_DIR = Path(__file__).parent / "fmi"
PLANTS_DIR = Path(__file__).parent
_FMPY_C_CODE = Path(fmpy.__file__).parent / "c-code"
_WRAPPER_SOURCES = {2: ["fmi2.c", "core.c"], 3: ["fmi3.c", "core.c"]}
_WRAPPER_HEADERS = ["model.h", "core.h"]
_STANDARD_HEADERS = {
    2: ["fmi2Functions.h", "fmi2FunctionTypes.h", "fmi2TypesPlatform.h"],
    3: ["fmi3Functions.h", "fmi3FunctionTypes.h", "fmi3PlatformTypes.h"],
}
_INSTALL_HINT = "install cmake and a C compiler (e.g. apt-get install cmake gcc)"

#: Bundled plants by short name.
BUNDLED_PLANTS = {"crane": PLANTS_DIR / "crane"}

#: The modules that read a plant description and generate the source FMU from it: a
#: change in any of them rebuilds the cached FMUs.
_GENERATORS = (plant_toml, units, plant_config, model_description)


def cache_dir() -> Path:
    """The folder holding built FMUs (see the module docstring)."""
    if os.environ.get("FMUKF_CACHE_DIR"):
        return Path(os.environ["FMUKF_CACHE_DIR"])
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "fmukf"


def _platform() -> str:
    return f"{fmpy.platform}|{fmpy.platform_tuple}"


def _build_key(plant: Plant, fmi_version: int) -> str:
    h = hashlib.sha256()
    h.update(f"fmi{fmi_version}|{_platform()}|{os.environ.get('CC', '')}".encode())
    h.update(plant.digest().encode())
    for name in _WRAPPER_SOURCES[fmi_version] + _WRAPPER_HEADERS:
        h.update((WRAPPER_DIR / name).read_bytes())
    for name in _STANDARD_HEADERS[fmi_version] + ["CMakeLists.txt"]:
        h.update((_FMPY_C_CODE / name).read_bytes())
    for module in _GENERATORS:
        h.update(Path(module.__file__).read_bytes())
    h.update(Path(__file__).read_bytes())
    return h.hexdigest()[:20]


@contextlib.contextmanager
def _locked(path: Path):
    """Exclusive advisory lock on ``path`` (no-op where fcntl is missing)."""
    try:
        import fcntl
    except ImportError:  # pragma: no cover - Windows
        yield
        return
    with open(path, "w") as fh:
        fcntl.flock(fh, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)


def _run(command: list[str], what: str) -> None:
    """Run a build command; raise :class:`BuildError` naming it, its output tail and the fix."""
    try:
        proc = subprocess.run(command, capture_output=True, text=True)
    except FileNotFoundError as e:
        raise BuildError(f"{what}: the command {command[0]!r} was not found ({e}); {_INSTALL_HINT}, "
                         f"or set FMUKF_CMAKE to the cmake executable") from e
    if proc.returncode != 0:
        tail = (proc.stdout[-2000:] + "\n" + proc.stderr[-3000:]).strip()
        raise BuildError(f"{what} failed (exit status {proc.returncode}) running: {' '.join(command)}\n"
                         f"--- output tail ---\n{tail}\n--- end ---\n"
                         f"If the compiler or cmake is missing: {_INSTALL_HINT}.")


def write_source_fmu(plant: Plant, fmi_version: int, folder: Path) -> None:
    """Lay out the extracted source FMU of ``plant`` for ``fmi_version`` in ``folder``."""
    sources = folder / "sources"
    sources.mkdir(parents=True)
    c_files = _WRAPPER_SOURCES[fmi_version] + list(plant.sources)
    for name in _WRAPPER_SOURCES[fmi_version] + _WRAPPER_HEADERS:
        shutil.copyfile(WRAPPER_DIR / name, sources / name)
    for name in _STANDARD_HEADERS[fmi_version]:
        shutil.copyfile(_FMPY_C_CODE / name, sources / name)
    for name in plant.sources:
        shutil.copyfile(plant.folder / name, sources / Path(name).name)
    c_files = [Path(f).name for f in c_files]
    for name in plant.resources:
        (folder / "resources").mkdir(exist_ok=True)
        shutil.copyfile(plant.folder / name, folder / "resources" / Path(name).name)
    (sources / "plant_config.h").write_text(plant_config.plant_config_h(plant, fmi_version),
                                            encoding="utf-8")
    if fmi_version == 2:
        xml = model_description.model_description_fmi2(plant, c_files)
    else:
        xml = model_description.model_description_fmi3(plant)
        (sources / "buildDescription.xml").write_text(
            model_description.build_description_fmi3(plant, c_files), encoding="utf-8")
    (folder / "modelDescription.xml").write_text(xml, encoding="utf-8")


def _compile(unzipdir: Path, build_dir: Path) -> None:
    build_dir.mkdir()
    # link libm explicitly so the binary also loads into hosts that lack it; export
    # only the FMI functions, so the shared core of two FMUs in one process can
    # never bind to each other's symbols
    options = {"CMAKE_C_VISIBILITY_PRESET:STRING": "hidden"}
    if fmpy.system != "windows":
        options["CMAKE_C_STANDARD_LIBRARIES:STRING"] = "-lm"
    try:
        fmpy.build.create_cmake_settings(unzipdir, build_dir, cmake_options=options)
    except Exception as e:
        raise BuildError(f"preparing the CMake build of {unzipdir} failed: {e}") from e
    cmake = os.environ.get("FMUKF_CMAKE", "cmake")
    _run([cmake, "-S", str(_FMPY_C_CODE), "-B", str(build_dir)], "configuring the FMU build with CMake")
    _run([cmake, "--build", str(build_dir), "--target", "install", "--config", "Release"],
         "compiling the FMU")


def _zip(folder: Path, target: Path) -> None:
    with zipfile.ZipFile(target, "w", zipfile.ZIP_DEFLATED) as zf:
        for path in sorted(folder.rglob("*")):
            if path.is_file():
                zf.write(path, path.relative_to(folder).as_posix())


def build_fmu(plant: str | os.PathLike, fmi_version: int = 2, *, cache: str | os.PathLike | None = None,
              force: bool = False) -> Path:
    """Build (or fetch from the cache) the binary FMU of a plant.

    ``plant`` is a bundled plant name (``"crane"``) or a plant folder.
    ``fmi_version`` is 2 or 3. Returns the path of the ``.fmu`` in the cache.
    Raises :class:`fmukf.BuildError` when the description is malformed or the
    compilation fails (naming the command and its output).
    """
    if fmi_version not in (2, 3):
        raise BuildError(f"fmi_version must be 2 or 3, got {fmi_version!r}")
    if isinstance(plant, str) and plant in BUNDLED_PLANTS:
        folder = BUNDLED_PLANTS[plant]
    else:
        folder = Path(plant)
        if not folder.is_dir():
            raise BuildError(f"plant {str(plant)!r} is neither a bundled plant ({sorted(BUNDLED_PLANTS)}) "
                             f"nor an existing plant folder")
    p = load_plant(folder)
    root = _cache_root(cache, "FMU cache folder")
    target = root / f"{p.name}-fmi{fmi_version}-{_build_key(p, fmi_version)}.fmu"
    if target.is_file() and not force:
        return target
    with _locked(root / (target.name + ".lock")):
        if target.is_file() and not force:
            return target
        with tempfile.TemporaryDirectory(dir=root, prefix=".build-") as tmp:
            tmp_path = Path(tmp)
            unzipdir = tmp_path / "fmu"
            write_source_fmu(p, fmi_version, unzipdir)
            _compile(unzipdir, tmp_path / "build")
            archive = tmp_path / "out.fmu"
            _zip(unzipdir, archive)
            os.replace(archive, target)
    return target


def _cache_root(cache: str | os.PathLike | None, what: str) -> Path:
    """The cache folder ``cache`` (default :func:`cache_dir`), created if missing."""
    root = Path(cache) if cache is not None else cache_dir()
    try:
        root.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise BuildError(f"cannot create the {what} {root} ({e}); set FMUKF_CACHE_DIR to a "
                         f"writable folder") from e
    return root


def build_fmu_from_dir(path: str | os.PathLike, fmi_version: int = 2, **kwargs) -> Path:
    """Build the plant in folder ``path`` (``plant.toml`` + C sources); see :func:`build_fmu`."""
    folder = Path(path)
    if not folder.is_dir():
        raise BuildError(f"plant folder {folder} does not exist")
    return build_fmu(folder, fmi_version, **kwargs)


def build_cached_library(source_dir: Path, key_files: list[Path], library: str, label: str,
                         what: str, cmake_args: tuple[str, ...] = (),
                         cache: str | os.PathLike | None = None) -> Path:
    """Path of the shared library ``library`` that the CMake project in ``source_dir`` builds.

    Cached as ``<label>-<key>-<library>`` in :func:`cache_dir` (or ``cache``), the key
    hashing ``key_files``, the platform and ``$CC``; built under the cache's lock and moved
    in atomically (the route of the example FMUs). ``what`` names the build in messages.
    """
    h = hashlib.sha256(f"{_platform()}|{os.environ.get('CC', '')}".encode())
    for path in key_files:
        h.update(Path(path).read_bytes())
    root = _cache_root(cache, "cache folder")
    target = root / f"{label}-{h.hexdigest()[:20]}-{library}"
    if target.is_file():
        return target
    with _locked(root / (target.name + ".lock")):
        if target.is_file():
            return target
        with tempfile.TemporaryDirectory(dir=root, prefix=f".build-{label}-") as tmp:
            build = Path(tmp) / "build"
            cmake = os.environ.get("FMUKF_CMAKE", "cmake")
            _run([cmake, "-S", str(source_dir), "-B", str(build), "-DCMAKE_BUILD_TYPE=Release",
                  *cmake_args], f"configuring {what} with CMake")
            _run([cmake, "--build", str(build), "--config", "Release"], f"compiling {what}")
            found = [p for p in build.rglob(library) if p.is_file()]
            if not found:
                raise BuildError(f"compiling {what} produced no {library} in {build}")
            staged = Path(tmp) / library
            shutil.copyfile(found[0], staged)
            os.replace(staged, target)
    return target
