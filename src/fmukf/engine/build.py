"""Build the compiled core (``engine.c``) into a shared library, cached by content.

The same route as the example FMUs (:mod:`fmukf.examples.build`): CMake, the
cache folder, a lock file so that parallel builders (pytest-xdist workers)
build once, and an atomic move so that no reader sees a partial library. The
key hashes the sources, the platform and ``$CC``.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

from fmukf.examples.build import build_cached_library

SOURCE_DIR = Path(__file__).parent
_SOURCES = ("engine.c", "CMakeLists.txt")


def _library_name() -> str:
    if sys.platform == "win32":
        return "fmukf_engine.dll"
    return "libfmukf_engine.dylib" if sys.platform == "darwin" else "libfmukf_engine.so"


def build_engine(cache: str | os.PathLike | None = None) -> Path:
    """Path of the built core library (built on first use); :class:`BuildError` on failure."""
    return build_cached_library(SOURCE_DIR, [SOURCE_DIR / n for n in _SOURCES], _library_name(),
                                "engine", "the compiled core", cache=cache)
