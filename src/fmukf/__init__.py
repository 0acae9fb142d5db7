"""fmukf: Kalman-type state estimation for plant models packaged as FMUs."""

from fmukf.errors import (
    BuildError,
    CovarianceError,
    DataError,
    FMICallError,
    FMUCrashError,
    FMUError,
    FMUTimeoutError,
    FmukfError,
    IntegrationError,
    SpecError,
    WriteCrashError,
)

__version__ = "0.1.0"

_LAZY = {
    "Estimator": ("fmukf.estimator", "Estimator"),
    "FilterSpec": ("fmukf.spec", "FilterSpec"),
    "load_fmu_model": ("fmukf.models.fmu_factory", "load_fmu_model"),
    "make_filter": ("fmukf.filters", "make_filter"),
    "run_filter": ("fmukf.filters", "run_filter"),
    "PythonModel": ("fmukf.models.python", "PythonModel"),
    "tune": ("fmukf.tuning", "tune"),
}


def __getattr__(name: str):
    """Import the heavier public objects on first use, so ``import fmukf`` stays cheap."""
    if name in _LAZY:
        import importlib

        module, attr = _LAZY[name]
        return getattr(importlib.import_module(module), attr)
    raise AttributeError(f"module 'fmukf' has no attribute {name!r}")


__all__ = [
    "BuildError",
    "CovarianceError",
    "DataError",
    "Estimator",
    "FMICallError",
    "FMUCrashError",
    "FMUError",
    "FMUTimeoutError",
    "FilterSpec",
    "FmukfError",
    "IntegrationError",
    "PythonModel",
    "SpecError",
    "__version__",
    "load_fmu_model",
    "make_filter",
    "run_filter",
    "tune",
]
