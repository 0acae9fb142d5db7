"""Build the exported estimator's binary (``cs_fmi2.c`` + ``engine.c``), cached by content.

The route of the compiled core (:mod:`fmukf.engine.build`): CMake, the cache
folder, a lock file and an atomic move. The binary is the same for every spec
(the spec's numbers travel in ``resources/filter.cfg``), so one build serves all
exports on a platform.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import tempfile
from pathlib import Path

from fmukf.engine.build import SOURCE_DIR as ENGINE_DIR
from fmukf.errors import BuildError
from fmukf.examples.build import _FMPY_C_CODE, _locked, _platform, _run, cache_dir

SOURCE_DIR = Path(__file__).parent
_SOURCES = [SOURCE_DIR / "cs_fmi2.c", SOURCE_DIR / "CMakeLists.txt", ENGINE_DIR / "engine.c"]
_HEADERS = ["fmi2Functions.h", "fmi2FunctionTypes.h", "fmi2TypesPlatform.h"]
LIBRARY = "fmukf_estimator.so"


def _key() -> str:
    h = hashlib.sha256(f"{_platform()}|{os.environ.get('CC', '')}".encode())
    for path in _SOURCES + [_FMPY_C_CODE / n for n in _HEADERS]:
        h.update(path.read_bytes())
    return h.hexdigest()[:20]


def build_estimator_binary(cache: str | os.PathLike | None = None) -> Path:
    """Path of the built estimator library (built on first use); :class:`BuildError` on failure."""
    root = Path(cache) if cache is not None else cache_dir()
    try:
        root.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise BuildError(f"cannot create the cache folder {root} ({e}); set FMUKF_CACHE_DIR to "
                         f"a writable folder") from e
    target = root / f"estimator-{_key()}-{LIBRARY}"
    if target.is_file():
        return target
    with _locked(root / (target.name + ".lock")):
        if target.is_file():
            return target
        with tempfile.TemporaryDirectory(dir=root, prefix=".build-estimator-") as tmp:
            build = Path(tmp) / "build"
            cmake = os.environ.get("FMUKF_CMAKE", "cmake")
            _run([cmake, "-S", str(SOURCE_DIR), "-B", str(build), "-DCMAKE_BUILD_TYPE=Release",
                  f"-DENGINE_DIR={ENGINE_DIR}", f"-DFMI_HEADERS={_FMPY_C_CODE}"],
                 "configuring the exported estimator with CMake")
            _run([cmake, "--build", str(build), "--config", "Release"],
                 "compiling the exported estimator")
            found = [p for p in build.rglob(LIBRARY) if p.is_file()]
            if not found:
                raise BuildError(f"compiling the exported estimator produced no {LIBRARY}")
            staged = Path(tmp) / LIBRARY
            shutil.copyfile(found[0], staged)
            os.replace(staged, target)
    return target
