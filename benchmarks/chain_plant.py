"""The chain of masses (``benchmarks/chain/model.c``) as a plant folder of any size.

``chain_fmu(n)`` writes ``plant.toml`` for ``n`` states (``n / 2`` masses) next to a
copy of ``model.c`` in the fmukf cache and builds the FMU (FMI 2, Model Exchange,
directional derivatives) with :func:`fmukf.examples.build_fmu_from_dir`.
"""

from __future__ import annotations

import shutil
from pathlib import Path

from fmukf.examples import build_fmu_from_dir, cache_dir

MODEL_C = Path(__file__).parent / "chain" / "model.c"


def plant_toml(n: int) -> str:
    if n < 2 or n % 2:
        raise ValueError(f"a chain has an even number of states >= 2, got {n}")
    lines = [f'name = "Chain{n}"',
             f'description = "Chain of {n // 2} masses with hardening springs and dampers"',
             'sources = ["model.c"]', "",
             "[capabilities]", "model_exchange = true", "co_simulation = true",
             "provides_directional_derivative = true", "partials_by_column = true", "",
             "[experiment]", "start_time = 0.0", "stop_time = 10.0", "step_size = 0.005", ""]
    masses = n // 2
    for i in range(1, masses + 1):
        left = [f"m{i - 1}.p", f"m{i - 1}.v"] if i > 1 else []
        right = [f"m{i + 1}.p", f"m{i + 1}.v"] if i < masses else ["u"]
        deps = left + [f"m{i}.p", f"m{i}.v"] + right
        lines += ["[[variable]]", f'name = "m{i}.p"', 'kind = "state"', "start = 0.0",
                  f'derivative_dependencies = ["m{i}.v"]', "",
                  "[[variable]]", f'name = "m{i}.v"', 'kind = "state"', "start = 0.0",
                  "derivative_dependencies = [" + ", ".join(f'"{d}"' for d in deps) + "]", ""]
    lines += ["[[variable]]", 'name = "u"', 'kind = "input"', "start = 0.0", "",
              "[[variable]]", 'name = "first"', 'kind = "output"', 'dependencies = ["m1.p"]', "",
              "[[variable]]", 'name = "last"', 'kind = "output"',
              f'dependencies = ["m{masses}.p"]', ""]
    for name, value in (("k", 1.0), ("c", 0.2), ("a", 0.5)):
        lines += ["[[variable]]", f'name = "{name}"', 'kind = "parameter"', f"start = {value}", ""]
    return "\n".join(lines)


def chain_fmu(n: int) -> Path:
    """Path of the built chain FMU with ``n`` states."""
    folder = cache_dir() / "plants" / f"chain{n}"
    folder.mkdir(parents=True, exist_ok=True)
    text = plant_toml(n)
    toml = folder / "plant.toml"
    if not toml.is_file() or toml.read_text() != text:
        toml.write_text(text)
    shutil.copyfile(MODEL_C, folder / "model.c")
    return build_fmu_from_dir(folder, 2)
