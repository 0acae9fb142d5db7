"""Build the compiled core (the C units listed in ``sources.cmake``, ``engine.h`` their
shared header) into a shared library, cached by content.

The same route as the example FMUs (:mod:`fmukf.examples.build`): CMake, the
cache folder, a lock file so that parallel builders (pytest-xdist workers)
build once, and an atomic move so that no reader sees a partial library. The
key hashes every C source and header here, the CMake files, the platform and ``$CC``.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

from fmukf.examples.build import build_cached_library

SOURCE_DIR = Path(__file__).parent
_SOURCES = (*sorted(SOURCE_DIR.glob("*.[ch]")), SOURCE_DIR / "CMakeLists.txt",
            SOURCE_DIR / "sources.cmake")


def _library_name() -> str:
    if sys.platform == "win32":
        return "fmukf_engine.dll"
    return "libfmukf_engine.dylib" if sys.platform == "darwin" else "libfmukf_engine.so"


def build_engine(cache: str | os.PathLike | None = None) -> Path:
    """Path of the built core library (built on first use); :class:`BuildError` on failure."""
    return build_cached_library(SOURCE_DIR, list(_SOURCES), _library_name(),
                                "engine", "the compiled core", cache=cache)
