"""How much of a UKF step `threads = N` can share out, by callgrind's instruction counts.

Run: ``python benchmarks/instructions_threads.py [STATES...] [--steps K]`` (valgrind on the
path; about a minute per chain). The chain of masses (``chain_plant.py``, 20 ms sample, RK4
at 5 ms; default 50 and 100 states) runs a UKF on one thread over ``K`` steps (default 40)
under ``valgrind --tool=callgrind``, counting the instructions inside the core's run loop
(``run_rows``). The shared part is what the threads take (threads.c): the sigma points
through the RK stages (``fe_propagate_members``), their outputs (``fe_output_members``), the
predicted covariance's outer product (``fe_weighted_outer_rows`` called from the predict),
and the covariance factors with the sigma points made from them (``fe_chol`` called from the
predict and the update, ``fe_sigma_rows``), which on a pool the calling thread makes while
the workers run the members of the columns already done (``fe_threads_factored``); the rest
stays on the calling thread (the update's small products are counted there). The bound is Amdahl's: 1 / (serial + shared / N) for N free cores, before the
hand-offs and the data that crosses between cores. It does not depend on the machine's load.
"""

from __future__ import annotations

import argparse
import re
import subprocess
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).parent


def child(states: int, steps: int) -> None:
    """One run (what callgrind counts)."""
    from bench_engine import ALPHA, BETA, KAPPA, chain_case
    from fmukf.filters import make_filter, run_filter

    case = chain_case(states, steps + 1)
    f = make_filter("ukf", case.model, x0=case.x0, P0=case.P0, Q=case.Q, R=case.R,
                    alpha=ALPHA, beta=BETA, kappa=KAPPA)
    assert run_filter(f, case.t, case.u, case.y).path == "compiled core"
    case.model.close()


def _costs(text: str, pattern: str) -> int:
    return sum(int(m.group(1).replace(",", "")) for m in re.finditer(pattern, text, re.M))


def _call_cost(tree: str, caller: str, callee: str) -> int:
    """The instructions of callee's calls from caller in callgrind_annotate --tree=caller:
    each function's block lists its callers ("<" lines) before its own ("*") line."""
    pending = []
    for line in tree.splitlines():
        if re.search(r"\s<\s", line):
            pending.append(line)
        elif re.search(r"\s\*\s", line):
            if re.search(rf":{callee}\b", line):
                return sum(int(line_.split()[0].replace(",", "")) for line_ in pending
                           if re.search(rf":{caller}\b", line_))
            pending = []
        else:
            pending = []
    return 0


def split(states: int, steps: int, folder: Path) -> tuple[float, float]:
    """(instructions per step inside run_rows, the fraction the threads share)."""
    out = folder / f"cg.chain{states}"
    subprocess.run(["valgrind", "--tool=callgrind", f"--callgrind-out-file={out}",
                    "--toggle-collect=*run_rows*", sys.executable, __file__, "--child",
                    str(states), str(steps)], check=True, capture_output=True)
    inclusive = subprocess.run(["callgrind_annotate", "--inclusive=yes", "--threshold=100",
                                str(out)], check=True, capture_output=True, text=True).stdout
    callers = subprocess.run(["callgrind_annotate", "--tree=caller", "--threshold=100",
                              str(out)], check=True, capture_output=True, text=True).stdout
    total = _costs(inclusive, r"^\s*([\d,]+) .*:run_rows\b")
    batches = _costs(inclusive, r"^\s*([\d,]+) .*:fe_(?:propagate|output)_members\b")
    factors = sum(_call_cost(callers, phase, "fe_chol")
                  for phase in ("fe_ukf_predict_factors", "fe_ukf_update_factors"))
    points = _costs(inclusive, r"^\s*([\d,]+) .*:fe_sigma_rows\b")
    return total / steps, (batches + factors + points
                           + _call_cost(callers, "fe_ukf_predict_factors",
                                        "fe_weighted_outer_rows")) / total


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("states", type=int, nargs="*", default=[50, 100])
    ap.add_argument("--steps", type=int, default=40)
    args = ap.parse_args()
    print(f"UKF on one thread, {args.steps} steps, instructions inside the core's run loop "
          f"(callgrind)\n")
    print(f"{'case':18s} {'per step':>12s} {'shared':>8s} {'serial':>8s} "
          f"{'bound x2':>9s} {'bound x3':>9s}")
    with tempfile.TemporaryDirectory() as tmp:
        for n in args.states:
            per, shared = split(n, args.steps, Path(tmp))
            serial = 1.0 - shared
            print(f"chain {n:3d} states   {per:12.0f} {shared:8.1%} {serial:8.1%} "
                  f"{1 / (serial + shared / 2):9.2f} {1 / (serial + shared / 3):9.2f}",
                  flush=True)


if __name__ == "__main__":
    sys.path.insert(0, str(HERE))
    if len(sys.argv) > 1 and sys.argv[1] == "--child":
        child(int(sys.argv[2]), int(sys.argv[3]))
    else:
        main()
