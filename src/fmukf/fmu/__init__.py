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
    "read_description",
]


def __getattr__(name: str):
    if name == "load_fmu_model":
        raise AttributeError("fmukf.fmu has no load_fmu_model: loading an FMU as a model is "
                             "the models layer's; use fmukf.load_fmu_model or "
                             "fmukf.models.load_fmu_model")
    raise AttributeError(f"module 'fmukf.fmu' has no attribute {name!r}")
