"""Instructions of the compiled core per filter step on the plants with events, by callgrind.

Run: ``python benchmarks/instructions_events.py [STEPS]`` (valgrind on the path; about two
minutes). Each plant of ``bench_events.py`` (FMI 2, RK4, the same data and filter settings)
runs a UKF and an EKF over ``STEPS`` steps (default 200) under ``valgrind
--tool=callgrind``; the figure is the instructions spent inside the core's run loop
(``run_rows``, its FMU calls included) per step, so it does not depend on the machine's
load, unlike ``bench_events.py``'s times. The last lines give the plant shaped like an
OpenModelica export against the same FMU declaring no indicators and against its twin
without indicators, events or CompletedIntegratorStep.
"""

from __future__ import annotations

import re
import subprocess
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).parent


def child(name: str, alg: str, steps: int) -> None:
    """One run (what callgrind counts)."""
    sys.path.insert(0, str(HERE))
    from bench_events import ALPHA, BETA, KAPPA, Case
    from fmukf.filters import make_filter, run_filter

    with tempfile.TemporaryDirectory() as tmp:
        case = Case(name, Path(tmp), steps + 1)
        case.reload()
        opts = dict(alpha=ALPHA, beta=BETA, kappa=KAPPA) if alg == "ukf" else {}
        f = make_filter(alg, case.model, x0=case.x0, P0=case.P0, Q=case.Q, R=case.R, **opts)
        res = run_filter(f, case.t, case.u, case.y)
        assert res.path == "compiled core" and res.path_reason is None, res.path_reason
        case.close()


def count(name: str, alg: str, steps: int, folder: Path) -> float:
    """Instructions inside run_rows per step."""
    out = folder / f"cg.{name}.{alg}"
    subprocess.run(["valgrind", "--tool=callgrind", f"--callgrind-out-file={out}",
                    sys.executable, __file__, "--child", name, alg, str(steps)],
                   check=True, capture_output=True)
    text = subprocess.run(["callgrind_annotate", "--inclusive=yes", "--threshold=100", str(out)],
                          check=True, capture_output=True, text=True).stdout
    total = sum(int(m.group(1).replace(",", "")) for m in
                re.finditer(r"^\s*([\d,]+) .*:run_rows\b", text, re.M))
    return total / steps


def main() -> None:
    from bench_events import PLANTS

    steps = int(sys.argv[1]) if len(sys.argv) > 1 else 200
    print(f"instructions per filter step inside the compiled core's run loop (callgrind), "
          f"{steps} steps, FMI 2, RK4\n")
    print(f"{'plant':18s} {'ukf':>10s} {'ekf':>10s}")
    per = {}
    with tempfile.TemporaryDirectory() as tmp:
        for name in PLANTS:
            per[name] = {alg: count(name, alg, steps, Path(tmp)) for alg in ("ukf", "ekf")}
            print(f"{name:18s} {per[name]['ukf']:10.0f} {per[name]['ekf']:10.0f}", flush=True)
    p, o, z = per["plain_pendulum"], per["om_shaped"], per["om_no_indicators"]
    print(f"\nom_shaped / om_no_indicators (the indicators' cost): ukf {o['ukf'] / z['ukf']:.2f}x, "
          f"ekf {o['ekf'] / z['ekf']:.2f}x")
    print(f"om_shaped / plain_pendulum (indicators and CompletedIntegratorStep): "
          f"ukf {o['ukf'] / p['ukf']:.2f}x, ekf {o['ekf'] / p['ekf']:.2f}x")


if __name__ == "__main__":
    sys.path.insert(0, str(HERE))
    if len(sys.argv) > 1 and sys.argv[1] == "--child":
        child(sys.argv[2], sys.argv[3], int(sys.argv[4]))
    else:
        main()
