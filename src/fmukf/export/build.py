"""Build the exported estimator's binary (``cs_fmi2.c`` + ``engine.c``), cached by content.

The route of the compiled core (:mod:`fmukf.engine.build`): CMake, the cache
folder, a lock file and an atomic move. The binary is the same for every spec
(the spec's numbers travel in ``resources/filter.cfg``), so one build serves all
exports on a platform.
"""

from __future__ import annotations

import os
from pathlib import Path

from fmukf.engine.build import SOURCE_DIR as ENGINE_DIR
from fmukf.examples.build import _FMPY_C_CODE, build_cached_library

SOURCE_DIR = Path(__file__).parent
_SOURCES = [SOURCE_DIR / "cs_fmi2.c", SOURCE_DIR / "CMakeLists.txt", ENGINE_DIR / "engine.c"]
_HEADERS = ["fmi2Functions.h", "fmi2FunctionTypes.h", "fmi2TypesPlatform.h"]
LIBRARY = "fmukf_estimator.so"


def build_estimator_binary(cache: str | os.PathLike | None = None) -> Path:
    """Path of the built estimator library (built on first use); :class:`BuildError` on failure."""
    return build_cached_library(
        SOURCE_DIR, _SOURCES + [_FMPY_C_CODE / n for n in _HEADERS], LIBRARY, "estimator",
        "the exported estimator", (f"-DENGINE_DIR={ENGINE_DIR}", f"-DFMI_HEADERS={_FMPY_C_CODE}"),
        cache=cache)
