"""The EKF's Jacobian routes beside the UKF and both C EKFs, side by side in one process.

Run: ``python benchmarks/bench_ekf_routes.py [--quick]`` (a minute or two on two cores).

Plants and data as in ``bench_engine.py`` (the crane at 20 ms / RK4 5 ms and at 1 kHz,
the chain of masses with 6, 20 and 50 states), timed the same way (its :func:`measure`:
a warm-up round, then interleaved repetitions in shuffled order, median). Variants:

C ukf, C ekf, C ekf_fd
    ``c_reference.c``: the UKF, the EKF with F by the sensitivity through RK4
    (``ref_ekf``) and with F by forward differences of the whole step (``ref_ekf_fd``).
ukf, ekf
    fmukf's ``run_filter`` on the compiled core, the EKF on the route the plant gets by
    default (``jacobian_method``, printed);
ekf sens, ekf fwd, ekf cent
    the same EKF with the route forced (``load_fmu_model(..., jacobian=...)``).

Microseconds per filter step (predict + update) and the ratios the targets name: the EKF
against the UKF and against the cheaper C EKF. Nothing is asserted.
"""

from __future__ import annotations

import argparse
import copy
import ctypes
import sys
import tempfile
from pathlib import Path

import numpy as np

HERE = Path(__file__).parent
sys.path.insert(0, str(HERE))

from bench_engine import (KeptAlive, STEPS, chain_case, compile_reference,  # noqa: E402
                          crane_case, fmukf_run, measure, reference_run, run_header)
from fmukf.models import load_fmu_model  # noqa: E402

ROUTES = {"ekf sens": "sensitivity", "ekf fwd": "forward", "ekf cent": "central"}


def reference_fd_run(lib, plant, case):
    """``ref_ekf_fd`` over the case's data (the arguments of ``ref_ekf``)."""
    fmu = plant.reference_struct()
    t, u = np.ascontiguousarray(case.t), np.ascontiguousarray(case.u[:, 0])
    y, Q, R = (np.ascontiguousarray(a) for a in (case.y, case.Q, case.R))

    def run():
        x, P = case.x0.copy(), np.ascontiguousarray(case.P0.copy())
        lib.ref_ekf_fd(ctypes.byref(fmu), t.size, *(a.ctypes.data_as(ctypes.c_void_p)
                                                     for a in (t, u, y)),
                       case.nsub, *(a.ctypes.data_as(ctypes.c_void_p) for a in (Q, R, x, P)))
        return x, t.size - 1
    return run


def forced(case, how):
    """A copy of ``case`` whose model takes the EKF Jacobian route ``how``."""
    c = copy.copy(case)
    c.model = load_fmu_model(case.path, integrator="rk4", step=case.step, jacobian=how)
    return c


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer samples (a smoke run)")
    args = ap.parse_args()
    steps = int(STEPS * (0.2 if args.quick else 1.0))
    print(run_header("bench_ekf_routes.py"))
    print(f"microseconds per filter step (predict + update) over {steps} steps, median of "
          f"interleaved runs in shuffled order after a warm-up round\n")
    labels = ["C ukf", "C ekf", "C ekf_fd", "ukf", "ekf", *ROUTES]
    print(f"{'case':28s} {'route':>11s} " + " ".join(f"{v:>9s}" for v in labels)
          + f" | {'ekf/ukf':>7s} {'ekf/Cmin':>8s} {'Cfd/Cs':>7s}")
    with tempfile.TemporaryDirectory() as tmp:
        lib = compile_reference(Path(tmp))
        for name in ("ref_ukf", "ref_ekf", "ref_ekf_fd"):
            getattr(lib, name).restype = None
        cases = [crane_case("crane (A) 20 ms / RK4 5 ms", 0.02, 0.005, steps + 1),
                 crane_case("crane (B) 1 kHz / RK4 1 ms", 0.001, 0.001, steps + 1)]
        cases += [chain_case(n, steps + 1) for n in (6, 20, 50)]
        for case in cases:
            plant = KeptAlive(case.path, case.step)
            routes = {label: forced(case, how) for label, how in ROUTES.items()}
            variants = [("C ukf", reference_run(lib, plant, case, "ukf")),
                        ("C ekf", reference_run(lib, plant, case, "ekf")),
                        ("C ekf_fd", reference_fd_run(lib, plant, case)),
                        ("ukf", fmukf_run(case, "ukf")), ("ekf", fmukf_run(case, "ekf"))]
            variants += [(label, fmukf_run(c, "ekf")) for label, c in routes.items()]
            med, _ = measure(variants)
            us = {k: v * 1e6 for k, v in med.items()}
            c_min = min(us["C ekf"], us["C ekf_fd"])
            print(f"{case.label:28s} {case.model.jacobian_method:>11s} "
                  + " ".join(f"{us[v]:9.1f}" for v in labels)
                  + f" | {us['ekf'] / us['ukf']:7.2f} {us['ekf'] / c_min:8.2f} "
                  f"{us['C ekf_fd'] / us['C ekf']:7.2f}", flush=True)
            plant.close()
            case.model.close()
            for c in routes.values():
                c.model.close()
    print("\nroute = the EKF Jacobian route the plant gets by default (jacobian_method); "
          "ekf/Cmin = the default EKF over the cheaper C EKF; Cfd/Cs = C ekf_fd over C ekf")


if __name__ == "__main__":
    main()
