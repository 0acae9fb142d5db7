"""Everything FMI-specific: what an FMU declares, and one live instance with numpy calls."""

from fmukf.fmu.archive import FmuArchive
from fmukf.fmu.description import (
    Capabilities,
    DefaultExperiment,
    FmuDescription,
    FmuValidationWarning,
    Variable,
    read_description,
)
from fmukf.fmu.events import EventInfo
from fmukf.fmu.instance import FmuInstance
from fmukf.fmu.probe import FmuCapabilityWarning

__all__ = [
    "Capabilities",
    "DefaultExperiment",
    "EventInfo",
    "FmuCapabilityWarning",
    "FmuArchive",
    "FmuDescription",
    "FmuInstance",
    "FmuValidationWarning",
    "Variable",
    "load_fmu_model",
    "read_description",
]


def __getattr__(name: str):
    if name == "load_fmu_model":  # lazy: the model backends import this package
        from fmukf.models.fmu_factory import load_fmu_model
        return load_fmu_model
    raise AttributeError(f"module 'fmukf.fmu' has no attribute {name!r}")
