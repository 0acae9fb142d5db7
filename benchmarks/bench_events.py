"""A filter step on plants with events: fmukf's compiled core beside hand-written C.

Run: ``python benchmarks/bench_events.py [--quick]`` (about a minute on two cores);
``bench_engine.py`` prints the same table after its own.

Plants: the test FMUs with events (``tests/fmus``, FMI 2, Model Exchange, RK4):

om_shaped
    a damped pendulum shaped like an OpenModelica export: two event indicators that
    never cross, an event update that changes nothing, and no
    ``completedIntegratorStepNotNeeded`` (so ``fmi2CompletedIntegratorStep`` follows
    every integrator step); beside it ``om_no_indicators``, the same FMU with its
    indicators left out of the model description (``numberOfEventIndicators="0"``:
    still the CompletedIntegratorStep and the event update, so still each member alone
    through the protocol), and ``plain_pendulum``, the same equations without
    indicators, events or the call (the batched path).
bouncing_ball, kicked_ball
    state events with re-initialization, several per run (kicked_ball adds a time event
    between samples).
stick_slip
    a history-dependent mode (the reference FMU state follows the estimate).
time_event
    a time event inside the FMU at a time that is not a sample time.

Variants, same data, x0, P0, Q, R and Merwe points (alpha 1e-3, beta 2, kappa 0):

C ukf / C ekf
    ``c_reference.c``'s ``ref_ukf_events`` / ``ref_ekf_events``: the FMI 2 event protocol
    by hand (each member from the reference FMU state with its event iteration,
    indicators and CompletedIntegratorStep after every RK4 step, crossings located by
    the Illinois method, event mode, the reference state advanced along the mean), the
    EKF's F and H by central differences.
ukf / ekf
    ``run_filter`` on ``load_fmu_model(..., integrator="rk4")``: the compiled core.
python ukf / python ekf
    the same with ``FMUKF_ENGINE=off`` (the Python path), over fewer samples.

Interleaved as ``bench_engine.py`` does (a warm-up round, then 3 repetitions in shuffled
order, median). Microseconds per filter step (predict + update) and ratios; the last
column compares final means of the C reference and fmukf (not equal to the last bit:
the reference locates crossings by another method). Nothing is asserted.
"""

from __future__ import annotations

import argparse
import ctypes
import math
import os
import sys
import tempfile
import warnings
import zipfile
from ctypes import POINTER, c_double, c_int, c_uint, c_void_p
from pathlib import Path

import numpy as np
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Model

from bench_engine import ALPHA, BETA, KAPPA, Fmu, compile_reference, measure, run_header
from fmukf.examples import build_fmu_from_dir
from fmukf.filters import make_filter, run_filter
from fmukf.models import load_fmu_model

HERE = Path(__file__).parent
TEST_FMUS = HERE.parent / "tests" / "fmus"
PLANTS = {   # name: (RK4 step, sample interval)
    "plain_pendulum": (0.005, 0.02),
    "om_shaped": (0.005, 0.02),
    "om_no_indicators": (0.005, 0.02),
    "bouncing_ball": (0.005, 0.1),
    "kicked_ball": (0.005, 0.1),
    "stick_slip": (0.01, 0.05),
    "time_event": (0.005, 0.02),
}


def plant_fmu(name: str, folder: Path) -> Path:
    """The FMI 2 test FMU; om_shaped without completedIntegratorStepNotNeeded, as
    OpenModelica writes it, and om_no_indicators that FMU declaring no event indicators."""
    if name not in ("om_shaped", "om_no_indicators"):
        return build_fmu_from_dir(TEST_FMUS / name, 2)
    path = build_fmu_from_dir(TEST_FMUS / "om_shaped", 2)
    dst = folder / f"{name}.fmu"
    with zipfile.ZipFile(path) as zin, zipfile.ZipFile(dst, "w") as zout:
        for item in zin.infolist():
            data = zin.read(item)
            if item.filename == "modelDescription.xml":
                text = data.decode().replace(' completedIntegratorStepNotNeeded="false"', "", 1)
                if name == "om_no_indicators":
                    text = text.replace(' numberOfEventIndicators="2"', ' numberOfEventIndicators="0"', 1)
                data = text.encode()
            zout.writestr(item, data)
    return dst


class EventFmu(ctypes.Structure):
    _fields_ = [("fmu", Fmu), ("nu", c_int), ("nz", c_int), ("needs_completed", c_int),
                ("enter_event", c_void_p), ("enter_continuous", c_void_p),
                ("new_discrete", c_void_p), ("get_z", c_void_p), ("get_states", c_void_p),
                ("completed", c_void_p), ("set_state", c_void_p), ("get_state", c_void_p),
                ("snapshot", c_void_p)]


class Case:
    """One plant with simulated data, its fmukf model, and a kept-alive FMPy instance whose
    function pointers the C reference calls."""

    def __init__(self, name: str, folder: Path, samples: int):
        self.name = name
        self.path = plant_fmu(name, folder)
        self.step, self.dt = PLANTS[name]
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            self.model = m = load_fmu_model(self.path, integrator="rk4", step=self.step)
        self.nx, self.ny, self.nu = m.nx, m.ny, m.nu
        self.t = np.arange(samples) * self.dt
        self.u = 3.0 * np.sin(2.0 * self.t)[:, None] * np.ones((1, m.nu))
        rng = np.random.default_rng(3)
        x, y = m.initial_state.copy(), []
        for k in range(samples):
            if k:
                x = m.advance(x, self.u[k - 1], self.t[k - 1], self.t[k])
            y.append(m.output(x, self.u[k], self.t[k]) + rng.normal(0.0, 0.01, m.ny))
        self.y = np.array(y)
        m.close()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            self.model = load_fmu_model(self.path, integrator="rk4", step=self.step)
        self.x0 = self.model.initial_state + 0.01
        self.P0, self.Q = np.diag([0.01] * self.nx), np.diag([1e-6] * self.nx)
        self.R = np.eye(self.ny) * 1e-4
        self.nsub = max(1, math.ceil(self.dt / self.step - 1e-9))
        self._open_reference()

    def _open_reference(self) -> None:
        self.folder = folder = extract(str(self.path))
        md = read_model_description(folder)
        fmu = FMU2Model(guid=md.guid, unzipDirectory=folder,
                        modelIdentifier=md.modelExchange.modelIdentifier, instanceName="ref")
        fmu.instantiate()
        fmu.setupExperiment(startTime=0.0)
        fmu.enterInitializationMode()
        fmu.exitInitializationMode()
        while fmu.newDiscreteStates()[0]:
            pass
        fmu.enterContinuousTimeMode()
        self.fmu = fmu
        self.snapshot = fmu.getFMUstate()
        variables = md.modelVariables
        vr = [np.array([v.valueReference for v in variables if v.causality == c] or [0],
                       dtype=np.uint32) for c in ("input", "output")]
        vr += [np.array([d.variable.derivative.valueReference for d in md.derivatives],
                        dtype=np.uint32),
               np.array([d.variable.valueReference for d in md.derivatives], dtype=np.uint32)]
        self._vr = vr
        dll = fmu.dll

        def addr(name):
            return ctypes.cast(dll[name], c_void_p).value

        base = Fmu(fmu.component, addr("fmi2SetTime"), addr("fmi2SetContinuousStates"),
                   addr("fmi2GetDerivatives"), addr("fmi2SetReal"), addr("fmi2GetReal"),
                   addr("fmi2GetDirectionalDerivative"), self.nx, self.ny,
                   *[a.ctypes.data_as(POINTER(c_uint)) for a in vr])
        needs = not md.modelExchange.completedIntegratorStepNotNeeded
        self.struct = EventFmu(base, self.nu, md.numberOfEventIndicators, int(needs),
                               addr("fmi2EnterEventMode"), addr("fmi2EnterContinuousTimeMode"),
                               addr("fmi2NewDiscreteStates"), addr("fmi2GetEventIndicators"),
                               addr("fmi2GetContinuousStates"), addr("fmi2CompletedIntegratorStep"),
                               addr("fmi2SetFMUstate"), addr("fmi2GetFMUstate"),
                               self.snapshot.value)

    def reload(self) -> None:
        """A new fmukf model of the plant (the reference FMU state follows a filter's mean,
        so each run starts from one just initialized)."""
        self.model.close()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            self.model = load_fmu_model(self.path, integrator="rk4", step=self.step)

    def close(self) -> None:
        self.model.close()
        self.fmu.terminate()
        self.fmu.freeInstance()
        import shutil

        shutil.rmtree(self.folder, ignore_errors=True)


def fmukf_run(case: Case, alg: str, samples: int):
    opts = dict(alpha=ALPHA, beta=BETA, kappa=KAPPA) if alg == "ukf" else {}
    t, u, y = case.t[:samples], case.u[:samples], case.y[:samples]
    filters = []

    def prepare():   # a fresh model: its reference FMU state from initialization again
        case.reload()
        filters.append(make_filter(alg, case.model, x0=case.x0, P0=case.P0, Q=case.Q,
                                   R=case.R, **opts))

    def run():
        f = filters.pop()
        res = run_filter(f, t, u, y)
        return res.means[-1], samples - 1
    run.prepare = prepare
    return run


def reference_run(lib, case: Case, alg: str):
    t = np.ascontiguousarray(case.t)
    u = np.ascontiguousarray(case.u[:, 0] if case.nu else np.zeros(case.t.size))
    y = np.ascontiguousarray(case.y)
    Q, R = np.ascontiguousarray(case.Q), np.ascontiguousarray(case.R)
    d = c_double

    def run():
        x, P = case.x0.copy(), np.ascontiguousarray(case.P0.copy())
        ptr = [a.ctypes.data_as(c_void_p) for a in (t, u, y)]
        case.fmu.setFMUstate(case.snapshot)       # every run from the initial reference
        case.struct.snapshot = case.fmu.getFMUstate().value
        if alg == "ukf":
            lib.ref_ukf_events(ctypes.byref(case.struct), t.size, *ptr, case.nsub, d(ALPHA),
                               d(BETA), d(KAPPA), Q.ctypes.data_as(c_void_p),
                               R.ctypes.data_as(c_void_p), x.ctypes.data_as(c_void_p),
                               P.ctypes.data_as(c_void_p))
        else:
            lib.ref_ekf_events(ctypes.byref(case.struct), t.size, *ptr, case.nsub,
                               Q.ctypes.data_as(c_void_p), R.ctypes.data_as(c_void_p),
                               x.ctypes.data_as(c_void_p), P.ctypes.data_as(c_void_p))
        return x, t.size - 1
    return run


class PythonPath:
    """A variant run with ``FMUKF_ENGINE=off`` (the Python path)."""

    def __init__(self, run):
        self._run, self.prepare = run, run.prepare

    def __call__(self):
        before = os.environ.get("FMUKF_ENGINE")
        os.environ["FMUKF_ENGINE"] = "off"
        try:
            return self._run()
        finally:
            if before is None:
                del os.environ["FMUKF_ENGINE"]
            else:
                os.environ["FMUKF_ENGINE"] = before


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer samples (a smoke run)")
    args = ap.parse_args()
    print(run_header("bench_events.py"))
    event_table(args.quick)


def event_table(quick: bool = False) -> None:
    """Print the table of the module docstring (``bench_engine.py`` prints it too)."""
    samples = 201 if quick else 1001
    slow = 21 if quick else 61
    print(f"microseconds per filter step (predict + update), median of 3 interleaved runs; "
          f"fmukf and C over {samples - 1} steps, the Python path over {slow - 1}\n")
    print(f"{'plant (FMI 2, RK4)':18s} {'C ukf':>7s} {'ukf':>7s} {'py ukf':>8s} {'C ekf':>7s} "
          f"{'ekf':>7s} {'py ekf':>8s} | {'ukf/C':>6s} {'ekf/C':>6s} {'py/ukf':>7s} "
          f"{'py/ekf':>7s} {'events':>6s} {'|C-fmukf|/sd':>12s}")
    with tempfile.TemporaryDirectory() as tmp:
        lib = compile_reference(Path(tmp))
        for name in ("ref_ukf_events", "ref_ekf_events"):
            getattr(lib, name).restype = None
        plain = {}
        for name in PLANTS:
            case = Case(name, Path(tmp), samples)
            variants = [("C ukf", reference_run(lib, case, "ukf")),
                        ("C ekf", reference_run(lib, case, "ekf")),
                        ("ukf", fmukf_run(case, "ukf", samples)),
                        ("ekf", fmukf_run(case, "ekf", samples)),
                        ("py ukf", PythonPath(fmukf_run(case, "ukf", slow))),
                        ("py ekf", PythonPath(fmukf_run(case, "ekf", slow)))]
            med, final = measure(variants)
            us = {k: v * 1e6 for k, v in med.items()}
            case.reload()
            f = make_filter("ukf", case.model, x0=case.x0, P0=case.P0, Q=case.Q, R=case.R,
                            alpha=ALPHA, beta=BETA, kappa=KAPPA)
            res = run_filter(f, case.t, case.u, case.y)
            assert res.path == "compiled core" and res.path_reason is None, res.path_reason
            sd = np.sqrt(np.diag(np.atleast_2d(res.covs[-1])))
            gap = np.max(np.abs(final["C ukf"] - final["ukf"]) / sd)
            events = _count_events(case)
            plain[name] = us
            print(f"{name:18s} {us['C ukf']:7.1f} {us['ukf']:7.1f} {us['py ukf']:8.0f} "
                  f"{us['C ekf']:7.1f} {us['ekf']:7.1f} {us['py ekf']:8.0f} | "
                  f"{us['ukf'] / us['C ukf']:6.2f} {us['ekf'] / us['C ekf']:6.2f} "
                  f"{us['py ukf'] / us['ukf']:7.0f} {us['py ekf'] / us['ekf']:7.0f} "
                  f"{events:6d} {gap:12.1e}", flush=True)
            case.close()
    p, o, z = plain["plain_pendulum"], plain["om_shaped"], plain["om_no_indicators"]
    print(f"\nom_shaped / om_no_indicators (the indicators that never cross against none, "
          f"CompletedIntegratorStep in both): ukf {o['ukf'] / z['ukf']:.2f}x, "
          f"ekf {o['ekf'] / z['ekf']:.2f}x")
    print(f"om_shaped / plain_pendulum (indicators and CompletedIntegratorStep against neither): "
          f"ukf {o['ukf'] / p['ukf']:.2f}x, ekf {o['ekf'] / p['ekf']:.2f}x "
          f"(C reference: ukf {o['C ukf'] / p['C ukf']:.2f}x, ekf {o['C ekf'] / p['C ekf']:.2f}x)")
    print("events = events handled along the simulated truth; C = c_reference.c's event "
          "protocol by hand; py = the Python path (FMUKF_ENGINE=off).")


def _count_events(case: Case) -> int:
    """Events along the simulated truth (the model's record of each interval)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        m = load_fmu_model(case.path, integrator="rk4", step=case.step)
    x, n = m.initial_state.copy(), 0
    for k in range(1, case.t.size):
        x = m.advance(x, case.u[k - 1], case.t[k - 1], case.t[k])
        n += len(m.last_event_times)
    m.close()
    return n


if __name__ == "__main__":
    sys.path.insert(0, str(HERE))
    main()
