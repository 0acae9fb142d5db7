"""Build the compiled core (``engine.c``) into a shared library, cached by content.

The same route as the example FMUs (:mod:`fmukf.examples.build`): CMake, the
cache folder, a lock file so that parallel builders (pytest-xdist workers)
build once, and an atomic move so that no reader sees a partial library. The
key hashes the sources, the platform and ``$CC``.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import sys
import tempfile
from pathlib import Path

from fmukf.errors import BuildError
from fmukf.examples.build import _locked, _platform, _run, cache_dir

SOURCE_DIR = Path(__file__).parent
_SOURCES = ("engine.c", "CMakeLists.txt")


def _library_name() -> str:
    if sys.platform == "win32":
        return "fmukf_engine.dll"
    return "libfmukf_engine.dylib" if sys.platform == "darwin" else "libfmukf_engine.so"


def _key() -> str:
    h = hashlib.sha256(f"{_platform()}|{os.environ.get('CC', '')}".encode())
    for name in _SOURCES:
        h.update((SOURCE_DIR / name).read_bytes())
    return h.hexdigest()[:20]


def build_engine(cache: str | os.PathLike | None = None) -> Path:
    """Path of the built core library (built on first use); :class:`BuildError` on failure."""
    root = Path(cache) if cache is not None else cache_dir()
    try:
        root.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise BuildError(f"cannot create the cache folder {root} ({e}); set FMUKF_CACHE_DIR to "
                         f"a writable folder") from e
    name = _library_name()
    target = root / f"engine-{_key()}-{name}"
    if target.is_file():
        return target
    with _locked(root / (target.name + ".lock")):
        if target.is_file():
            return target
        with tempfile.TemporaryDirectory(dir=root, prefix=".build-engine-") as tmp:
            build = Path(tmp) / "build"
            cmake = os.environ.get("FMUKF_CMAKE", "cmake")
            _run([cmake, "-S", str(SOURCE_DIR), "-B", str(build), "-DCMAKE_BUILD_TYPE=Release"],
                 "configuring the compiled core with CMake")
            _run([cmake, "--build", str(build), "--config", "Release"],
                 "compiling the compiled core")
            found = [p for p in build.rglob(name) if p.is_file()]
            if not found:
                raise BuildError(f"compiling the compiled core produced no {name} in {build}")
            staged = Path(tmp) / name
            shutil.copyfile(found[0], staged)
            os.replace(staged, target)
    return target
