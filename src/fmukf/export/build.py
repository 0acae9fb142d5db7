"""Build the exported estimator's binary (the face ``cs_fmi2.c`` or ``cs_fmi3.c`` over the
shared estimator's units and the compiled core's), cached by content.

The route of the compiled core (:mod:`fmukf.engine.build`): CMake, the cache
folder, a lock file and an atomic move; the key hashes every C source and header of
both, the face and the CMake files. The binary is the same for every spec
(the spec's numbers travel in ``resources/filter.cfg``), so one build per FMI
version serves all exports on a platform.
"""

from __future__ import annotations

import os
from pathlib import Path

from fmukf.engine.build import _SOURCES as _ENGINE_SOURCES
from fmukf.engine.build import SOURCE_DIR as ENGINE_DIR
from fmukf.examples.build import _FMPY_C_CODE, _STANDARD_HEADERS, build_cached_library

SOURCE_DIR = Path(__file__).parent
_SOURCES = [*(p for p in sorted(SOURCE_DIR.glob("*.[ch]")) if not p.name.startswith("cs_fmi")),
            SOURCE_DIR / "CMakeLists.txt", *_ENGINE_SOURCES]
# the plant may be FMI 2 or FMI 3 whatever the wrapper is: both versions' headers
_HEADERS = _STANDARD_HEADERS[2] + _STANDARD_HEADERS[3]


def build_estimator_binary(fmi_version: int = 2,
                           cache: str | os.PathLike | None = None) -> Path:
    """Path of the estimator library for FMI ``fmi_version`` (2 or 3), built on first use;
    :class:`BuildError` on failure."""
    return build_cached_library(
        SOURCE_DIR, _SOURCES + [SOURCE_DIR / f"cs_fmi{fmi_version}.c"]
        + [_FMPY_C_CODE / n for n in _HEADERS], f"fmukf_estimator{fmi_version}.so",
        f"estimator{fmi_version}", f"the exported FMI {fmi_version} estimator",
        (f"-DENGINE_DIR={ENGINE_DIR}", f"-DFMI_HEADERS={_FMPY_C_CODE}",
         f"-DFMI_VERSION={fmi_version}"), cache=cache)
