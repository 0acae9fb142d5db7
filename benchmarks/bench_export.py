"""Cost of one ``doStep`` of the exported estimator FMU (FMI 2 and FMI 3), driven by FMPy,
beside ``fmukf run``.

Exports the crane's UKF (20 ms sample, RK4 at 5 ms, the FMI 2 crane as plant) with
``fmukf export`` as FMI 2 and as FMI 3, steps each with FMPy (``FMU2Slave`` / ``FMU3Slave``)
over the same simulated data (one ``doStep`` per sample, inputs and measurements set before
each), and times the in-process ``Estimator.run`` on the same data (the compiled core's
whole-run loop). The three interleaved, five repetitions, median; CPU time per sample.

Run: ``python benchmarks/bench_export.py``
"""

from __future__ import annotations

import os
import shutil
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave
from fmpy.fmi3 import FMU3Slave

from fmukf.cli import main
from fmukf.estimator import Estimator
from fmukf.examples import double_pendulum
from fmukf.export import export_fmu
from fmukf.io import read_csv

DT = 0.02
STOP = 40.0
REPEATS = 5


def _drive(fmu: Path, data: dict) -> float:
    """CPU seconds for stepping the exported FMU (FMI 2 or 3) over ``data``."""
    md = read_model_description(str(fmu))
    fmi3 = md.fmiVersion.startswith("3")
    vr = {v.name: v.valueReference for v in md.modelVariables}
    where = extract(str(fmu))
    s = (FMU3Slave if fmi3 else FMU2Slave)(guid=md.guid, unzipDirectory=where,
                                           modelIdentifier=md.coSimulation.modelIdentifier,
                                           instanceName="estimator")
    s.instantiate()
    if fmi3:
        s.enterInitializationMode(startTime=0.0)
    else:
        s.setupExperiment(startTime=0.0)
        s.enterInitializationMode()
    s.exitInitializationMode()
    refs = [vr["u"], vr["m_s"], vr["m_phi"]]
    rows = np.column_stack([data["u"], data["s"], data["phi"]])
    set_inputs = s.setFloat64 if fmi3 else s.setReal
    start = time.process_time()
    for k, t in enumerate(data["time"]):
        set_inputs(refs, list(rows[k]))
        s.doStep(float(t), DT)
    elapsed = time.process_time() - start
    s.terminate()
    s.freeInstance()
    shutil.rmtree(where, ignore_errors=True)
    return elapsed


def _run(spec: Path, data: dict) -> float:
    est = Estimator.from_spec(spec)
    start = time.process_time()
    est.run(data)
    elapsed = time.process_time() - start
    est.model.close()
    return elapsed


def main_bench() -> None:
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        crane = d / "crane.fmu"
        shutil.copy(double_pendulum(2), crane)
        assert main(["simulate", str(crane), "--stop", str(STOP), "--sample-time", str(DT),
                     "--input", "u=prbs(amplitude=5, period=0.5, seed=2, order=5)",
                     "--noise", "s=0.005", "--noise", "phi=0.005", "--seed", "1",
                     "-o", str(d / "meas.csv")], isolate=False) == 0
        assert main(["init", str(crane), "-o", str(d / "ukf.toml"), "--sample-time", str(DT),
                     "--integrator", "rk4", "--step", "0.005"], isolate=False) == 0
        export_fmu(d / "ukf.toml", d / "crane_ukf.fmu")
        export_fmu(d / "ukf.toml", d / "crane_ukf3.fmu", fmi_version=3)
        data = read_csv(d / "meas.csv")
        n = data["time"].size
        fmi2, fmi3, offline = [], [], []
        load_before = os.getloadavg()[0]
        for _ in range(REPEATS):   # interleaved
            fmi2.append(_drive(d / "crane_ukf.fmu", data))
            fmi3.append(_drive(d / "crane_ukf3.fmu", data))
            offline.append(_run(d / "ukf.toml", data))
        fmi2_us, fmi3_us, run_us = (statistics.median(v) / n * 1e6 for v in (fmi2, fmi3, offline))
        print(f"crane UKF, {n} samples at {DT} s, RK4 5 ms, FMI 2 plant "
              f"(CPU time per sample, median of {REPEATS})")
        print(f"  exported FMI 2 FMU, FMPy doStep + setReal    : {fmi2_us:8.1f} us")
        print(f"  exported FMI 3 FMU, FMPy doStep + setFloat64 : {fmi3_us:8.1f} us")
        print(f"  Estimator.run (compiled core)                : {run_us:8.1f} us")
        print(f"  ratio FMI 2 / run, FMI 3 / run               : {fmi2_us / run_us:8.2f}x "
              f"{fmi3_us / run_us:5.2f}x")
        print(f"  load average (1 min) before, after           : {load_before:8.2f} "
              f"{os.getloadavg()[0]:5.2f}")

if __name__ == "__main__":
    main_bench()
