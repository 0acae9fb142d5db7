"""Example plants shipped as C source FMUs, built on demand.

``double_pendulum()`` returns the path of the double pendulum crane FMU
(built with FMPy's CMake support and cached, see :mod:`fmukf.examples.build`).

Wherever fmukf takes an FMU path (a spec's ``[fmu] path``, ``fmukf init`` and
``simulate``), the reference ``fmukf:examples/double_pendulum`` (FMI 2) or
``fmukf:examples/double_pendulum_fmi3`` names the example plant; it is built (or
found in the cache) on use. Specs generated for a cached example FMU write that
reference instead of the hash-named cache file, so they survive a rebuild.
"""

from __future__ import annotations

import os
import re
from pathlib import Path

from fmukf.examples.build import build_fmu, build_fmu_from_dir, cache_dir

__all__ = ["EXAMPLE_REFERENCES", "build_fmu", "build_fmu_from_dir", "cache_dir",
           "double_pendulum", "is_reference", "reference_for", "resolve_fmu"]

REFERENCE_PREFIX = "fmukf:"
EXAMPLE_REFERENCES = {
    "fmukf:examples/double_pendulum": ("crane", 2, "DoublePendulumCrane"),
    "fmukf:examples/double_pendulum_fmi3": ("crane", 3, "DoublePendulumCrane"),
}
"""Stable references to the example FMUs: reference -> (bundled plant, FMI version, model name)."""


def is_reference(path: str | os.PathLike) -> bool:
    """True for a ``fmukf:...`` reference rather than a file path."""
    return isinstance(path, str) and path.startswith(REFERENCE_PREFIX)


def resolve_fmu(path: str | os.PathLike) -> Path:
    """The file behind an FMU path or a ``fmukf:`` reference (building the example if needed)."""
    if not is_reference(path):
        return Path(path)
    if path not in EXAMPLE_REFERENCES:
        from fmukf.errors import FMUError

        raise FMUError(f"unknown FMU reference {path!r}; valid: "
                       f"{', '.join(EXAMPLE_REFERENCES)}")
    plant, version, _ = EXAMPLE_REFERENCES[path]
    return build_fmu(plant, version)


def reference_for(path: str | os.PathLike) -> str | None:
    """The ``fmukf:`` reference of an example FMU file in the build cache, else None."""
    p = Path(path).resolve()
    try:
        in_cache = p.parent == cache_dir().resolve()
    except OSError:
        return None
    if not in_cache:
        return None
    for ref, (_, version, model) in EXAMPLE_REFERENCES.items():
        if re.fullmatch(rf"{re.escape(model)}-fmi{version}-[0-9a-f]+\.fmu", p.name):
            return ref
    return None


def double_pendulum(fmi_version: int = 2) -> Path:
    """Path of the double pendulum crane FMU (Model Exchange + Co-Simulation).

    States ``prismatic.s, prismatic.v, rev.phi, rev.w, revolute2.phi,
    revolute2.w``; input ``u`` [N]; outputs ``s`` [m] and ``phi`` [rad]
    (docs/crane.md). ``fmi_version`` is 2 or 3.
    """
    return build_fmu("crane", fmi_version)
