"""The C header ``plant_config.h`` generated from a plant description for ``fmi/model.h``."""

from __future__ import annotations

from fmukf.examples.plant import Plant, c_identifier

__all__ = ["plant_config_h"]

#: C-side kind codes (fmi/model.h).
_C_KIND = {"independent": 0, "state": 1, "derivative": 2, "input": 3, "output": 4,
           "parameter": 5, "discrete": 6, "local": 7}


def _c_kind(v) -> int:
    """The C-side kind code of a variable; a fixed parameter has its own (8)."""
    if v.kind == "parameter" and v.variability == "fixed":
        return 8
    return _C_KIND[v.kind]


def _c_double(x: float) -> str:
    return repr(float(x)) if x == x else "NAN"


def _c_array(ctype: str, name: str, values: list, fmt=str) -> str:
    body = ", ".join(fmt(v) for v in values) if values else "0"
    return f"static const {ctype} {name}[{max(1, len(values))}] = {{{body}}};"


def plant_config_h(plant: Plant, fmi_version: int) -> str:
    """The C header ``plant_config.h`` for ``fmi/model.h``."""
    caps = plant.capabilities
    lines = [
        "/* Generated from plant.toml by fmukf.examples.plant_config; do not edit. */",
        "#ifndef FMUKF_PLANT_CONFIG_H",
        "#define FMUKF_PLANT_CONFIG_H",
        "",
        f'#define MODEL_IDENTIFIER_STRING "{plant.name}"',
        f'#define INSTANTIATION_TOKEN "{plant.token(fmi_version)}"',
        f"#define FMI_VERSION_MAJOR {fmi_version}",
        f"#define N_REALS {len(plant.variables)}",
        f"#define N_STATES {len(plant.states)}",
        f"#define N_INPUTS {len(plant.inputs)}",
        f"#define N_OUTPUTS {len(plant.outputs)}",
        f"#define N_EVENT_INDICATORS {len(plant.event_indicators)}",
        f"#define HAS_MODEL_EXCHANGE {int(caps['model_exchange'])}",
        f"#define HAS_CO_SIMULATION {int(caps['co_simulation'])}",
        f"#define CAN_GET_AND_SET_FMU_STATE {int(caps['can_get_and_set_fmu_state'])}",
        f"#define CAN_SERIALIZE_FMU_STATE {int(caps['can_serialize_fmu_state'])}",
        f"#define PROVIDES_DIRECTIONAL_DERIVATIVE {int(caps['provides_directional_derivative'])}",
        f"#define PARTIALS_BY_COLUMN {int(caps['partials_by_column'])}",
        f"#define HAS_EVENT_UPDATE {int(caps['has_event_update'])}",
        f"#define NEEDS_COMPLETED_STEP {int(caps['needs_completed_integrator_step'])}",
        f"#define CS_IGNORES_STATE_WRITES {int(caps['cs_ignores_state_writes'])}",
        f"#define HAS_FAULT_HOOK {int(caps['has_fault_hook'])}",
        f"#define DIRECTIONAL_DERIVATIVE_FAILS {int(caps['directional_derivative_fails'])}",
        f"#define FMU_STATE_FAILS {int(caps['fmu_state_fails'])}",
        f"#define COMPLETED_STEP_FAILS {int(caps['completed_step_fails'])}",
        f"#define READS_RESOURCES {int(caps['reads_resources'])}",
        "",
    ]
    lines += [f"#define VR_{c_identifier(v.name)} {v.vr}" for v in plant.variables]
    lines += [
        "",
        _c_array("double", "REAL_START", [v.start if v.start is not None else 0.0
                                          for v in plant.variables], _c_double),
        _c_array("unsigned char", "REAL_KIND", [_c_kind(v) for v in plant.variables]),
        _c_array("char *const", "REAL_NAMES", [v.name for v in plant.variables], lambda s: f'"{s}"'),
        _c_array("unsigned int", "STATE_VRS", [v.vr for v in plant.states]),
        _c_array("unsigned int", "DERIVATIVE_VRS", [v.vr for v in plant.derivatives]),
        _c_array("unsigned int", "INPUT_VRS", [v.vr for v in plant.inputs]),
        _c_array("unsigned int", "OUTPUT_VRS", [v.vr for v in plant.outputs]),
        _c_array("unsigned int", "EVENT_INDICATOR_VRS", [v.vr for v in plant.event_indicators]),
        _c_array("double", "STATE_NOMINALS", [v.nominal if v.nominal is not None else 1.0
                                              for v in plant.states], _c_double),
        "",
        "#endif",
        "",
    ]
    return "\n".join(lines)
