"""What the tests of ``fmukf export`` share: the crane plants and specs of the
``export_work`` fixture (conftest.py), an exported FMU stepped by FMPy (:class:`Driven`) and the
``Estimator.run`` it must equal (:func:`reference_of`)."""

from __future__ import annotations

import os
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
import tomlkit
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave
from fmpy.fmi3 import FMU3Slave

from fmukf.cli import main
from fmukf.estimator import Estimator
from fmukf.io import read_csv, write_csv

DT = 0.01
ALGORITHMS = ("ekf", "ekf-sr", "ukf", "ukf-sr")
FMI = pytest.mark.parametrize("fmi", [2, 3], ids=["fmi2", "fmi3"])
SANITIZING = "-fsanitize=address" in os.environ.get("CFLAGS", "")
"""Under tests/sanitize.sh (AddressSanitizer in CFLAGS)."""


def write_measurements(d, stop: float, name: str) -> None:
    assert main(["simulate", str(d / "crane.fmu"), "--stop", str(stop), "--sample-time", str(DT),
                 "--input", "u=prbs(amplitude=5, period=0.5, seed=2, order=5)",
                 "--noise", "s=0.005", "--noise", "phi=0.005", "--seed", "3",
                 "-o", str(d / name)], isolate=False) == 0
    data = read_csv(d / name)
    data["phi"][[5, 17]] = np.nan
    data["s"][9] = np.nan
    write_csv(d / name, data)


def make_export_work(d: Path, crane_fmu2: Path, crane_fmu3: Path) -> Path:
    """Fill folder d as the ``export_work`` fixture has it."""
    shutil.copy(crane_fmu2, d / "crane.fmu")
    shutil.copy(crane_fmu3, d / "crane3.fmu")
    write_measurements(d, 1.0, "meas.csv")
    for plant, fmu in ((2, "crane.fmu"), (3, "crane3.fmu")):
        assert main(["init", str(d / fmu), "-o", str(d / f"base{plant}.toml"), "--sample-time",
                     str(DT), "--integrator", "rk4", "--step", "0.005"], isolate=False) == 0
    return d


def spec_for(export_work, algorithm: str, factor: int, plant: int = 2, **integrator) -> str:
    doc = tomlkit.parse((export_work / f"base{plant}.toml").read_text())
    doc["filter"]["algorithm"] = algorithm
    doc["filter"]["sample_factor"] = factor
    doc["states"]["prismatic.s"]["init"] = 0.1  # a wrong initial guess the filter corrects
    for k, v in integrator.items():
        doc["integrator"][k] = v
    path = export_work / f"{algorithm}-{factor}-p{plant}-{'-'.join(map(str, integrator.values()))}.toml"
    path.write_text(tomlkit.dumps(doc))
    return str(path)


class Driven:
    """The exported FMU (FMI 2 or 3) in FMPy, one doStep per data row (the host's clock)."""

    def __init__(self, fmu, parameters=None, unzipdir=None):
        self.md = read_model_description(fmu)
        self.fmi3 = self.md.fmiVersion.startswith("3")
        self.vr = {v.name: v.valueReference for v in self.md.modelVariables}
        self.dir = extract(fmu, unzipdir=None if unzipdir is None else str(unzipdir))
        cls = FMU3Slave if self.fmi3 else FMU2Slave
        self.slave = cls(guid=self.md.guid, unzipDirectory=self.dir,
                         modelIdentifier=self.md.coSimulation.modelIdentifier,
                         instanceName="estimator")
        self.slave.instantiate()
        self.initialize(parameters)
        self.outputs = [v.name for v in self.md.modelVariables if v.causality == "output"]

    def initialize(self, parameters=None):
        s = self.slave
        if self.fmi3:
            s.enterInitializationMode(startTime=0.0)
        else:
            s.setupExperiment(startTime=0.0)
            s.enterInitializationMode()
        for name, value in (parameters or {}).items():
            self.set([self.vr[name]], [value])
        s.exitInitializationMode()

    def set(self, refs, values):
        (self.slave.setFloat64 if self.fmi3 else self.slave.setReal)(refs, values)

    def get(self, refs):
        return np.array((self.slave.getFloat64 if self.fmi3 else self.slave.getReal)(refs))

    def do_step(self, t, h):
        self.slave.doStep(t, h)

    def step(self, data, k):
        vr = self.vr
        self.set([vr["u"], vr["m_s"], vr["m_phi"]], [data["u"][k], data["s"][k], data["phi"][k]])
        self.do_step(float(data["time"][k]), DT)
        return self.get([vr[n] for n in self.outputs])

    def run(self, data, rows):
        return np.array([self.step(data, k) for k in rows])

    def state_calls(self):
        """(get, set, free, serialize, deserialize) of the FMU state."""
        s = self.slave
        if self.fmi3:
            return (s.getFMUState, s.setFMUState, s.freeFMUState, s.serializeFMUState,
                    s.deserializeFMUState)
        return (s.getFMUstate, s.setFMUstate, s.freeFMUstate, s.serializeFMUstate,
                s.deSerializeFMUstate)

    def close(self):
        self.slave.terminate()
        self.slave.freeInstance()
        shutil.rmtree(self.dir, ignore_errors=True)


def driven_run(fmu, data, parameters=None) -> np.ndarray:
    """Every row of ``data`` through the exported FMU in FMPy (:class:`Driven`, initialized
    with ``parameters``): its outputs, one row per doStep."""
    drv = Driven(fmu, parameters)
    try:
        return drv.run(data, range(data["time"].shape[0]))
    finally:
        drv.close()


def reference_of(spec, data):
    """Columns of ``fmukf run`` in the order of the exported FMU's first outputs (the
    posterior: x, sd, y, sd y, nis; the FMU's nis is 0 where ``fmukf run``'s is NaN, no
    update), per filter row."""
    est = Estimator.from_spec(spec)
    try:
        table = est.run(data).to_table()
    finally:
        est.model.close()
    states = list(est.state_names)
    outputs = list(est.output_names)
    cols = states + [n + ":sd" for n in states] + outputs + [n + ":sd" for n in outputs] + ["nis"]
    ref = np.column_stack([table[c] for c in cols])
    ref[:, -1] = np.nan_to_num(ref[:, -1], nan=0.0)
    return ref


def estimating_spec_for(export_work, algorithm: str, fmi_plant: int = 2) -> str:
    """The spec of ``spec_for`` estimating m_load (true 20 kg) from 15 kg, min = 1."""
    doc = tomlkit.parse(Path(spec_for(export_work, algorithm, 1, fmi_plant)).read_text())
    entry = tomlkit.table()
    entry.update({"init": 15.0, "P0": 25.0, "Q": 1e-4, "min": 1.0})
    doc.setdefault("parameters", tomlkit.table())["m_load"] = entry
    path = export_work / f"estimating-{algorithm}-p{fmi_plant}.toml"
    path.write_text(tomlkit.dumps(doc))
    return str(path)


def build_c_host(folder: Path) -> Path | None:
    """tests/export_host/host.c built with the C compiler here into folder (under
    tests/sanitize.sh with its CFLAGS, so that the host's runs check leaks); None without
    a compiler."""
    import fmpy

    cc = shutil.which("cc") or shutil.which("gcc")
    if cc is None:
        return None
    host = folder / "host"
    here = Path(__file__).parent / "export_host"
    flags = os.environ["CFLAGS"].split() if SANITIZING else ["-O2"]
    subprocess.run([cc, *flags, "-o", str(host), str(here / "host.c"),
                    f"-I{Path(fmpy.__file__).parent / 'c-code'}", "-ldl"], check=True)
    return host
