"""A filter step of fmukf beside hand-written ones, side by side in one process.

Run: ``python benchmarks/bench_engine.py [--quick]`` (a few minutes on two cores);
``--cpu``: only the C UKF, fmukf's UKF and ``ukf@50`` (and the C UKF over the same 50
steps) by CPU time over 200 repetitions, with and without the collector before each run
(crane A, B, chain of 2; about three minutes).

Plants: the crane (``fmukf.examples.double_pendulum(2)``, 6 states) at config A (20 ms
sample, RK4 at 5 ms: 4 sub-steps) and config B (1 kHz sample, one RK4 step per
sample), and the chain of masses (``chain_plant.py``) with n = 2, 6, 20, 50 states at
config A. Same data, x0, P0, Q, R and Merwe points (alpha 1e-3, beta 2, kappa 0)
for every variant:

C reference
    ``c_reference.c``, compiled by this script: the same FMU calls (FMI 2 function
    pointers of one kept-alive instance) and the same linear algebra in plain C.
fmukf ukf / ukf-sr / ekf / ekf-sr
    ``make_filter`` + ``run_filter`` on ``load_fmu_model(..., integrator="rk4")``:
    the compiled core where it applies (it does here).
filterpy UKF / EKF (kept-alive)
    filterpy's filters over one FMPy ``FMU2Model`` with a hand-written RK4 loop; the
    EKF's F and H by central finite differences of that loop, as a user would.
filterpy UKF (simulate_fmu)
    ``fmpy.simulate_fmu`` per sigma point (crane, config A, a few steps only).

The variants run interleaved: one untimed warm-up round, then 3 repetitions, each in
its own shuffled order (no variant is always first, or always right after the same
other one), the garbage collector run before each variant's set-up, median. fmukf and the C reference run ``STEPS`` = 1000 filter steps per run (the
crane at 20 ms: 20 s of data), so a run's fixed cost (checks, a fresh filter's set-up,
the result arrays) weighs as it does on a realistic log; the ``ukf@50`` column is the
fmukf UKF over a 50-step run (the fixed cost over few steps). The filterpy variants run
fewer steps (their per-step cost dwarfs any fixed cost). The table gives microseconds
per filter step (predict + update) and ratios. Last, 10 s of 1 kHz crane data through
``run_filter`` and through ``Estimator.run`` (what ``fmukf run`` does after start-up).
Then the plants with events (``bench_events.py``'s table, left out with ``--no-events``).
Nothing is asserted.
"""

from __future__ import annotations

import argparse
import ctypes
import datetime
import gc
import math
import os
import platform
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from ctypes import POINTER, c_double, c_int, c_uint, c_void_p
from pathlib import Path

import numpy as np
from filterpy.kalman import ExtendedKalmanFilter, MerweScaledSigmaPoints, UnscentedKalmanFilter
from fmpy import extract, read_model_description, simulate_fmu
from fmpy.fmi2 import FMU2Model

from chain_plant import chain_fmu
from fmukf.estimator import Estimator
from fmukf.examples import double_pendulum
from fmukf.filters import make_filter, run_filter
from fmukf.models import load_fmu_model
from fmukf.spec import FilterSpec

HERE = Path(__file__).parent
ALPHA, BETA, KAPPA = 1e-3, 2.0, 0.0
REPEATS = 3
STEPS = 1000
"""filter steps per timed run of fmukf and the C reference"""
SHORT = 50
"""filter steps of the short-run column (ukf@50)"""


# ---- the cases -----------------------------------------------------------------------
class Case:
    """One plant at one sample time / RK4 step, with simulated data."""

    def __init__(self, label, path, dt, step, samples, x_true, x0, P0, Q, noise, u_of_t):
        self.label, self.path, self.dt, self.step = label, path, dt, step
        self.model = load_fmu_model(path, integrator="rk4", step=step)
        m = self.model
        self.nx, self.ny = m.nx, m.ny
        self.t = np.arange(samples) * dt
        self.u = np.array([[u_of_t(t)] for t in self.t])
        rng = np.random.default_rng(1)
        x, y = np.array(x_true, dtype=float), []
        for k in range(samples):
            if k:
                x = m.propagate(x, self.u[k - 1], self.t[k - 1], self.t[k])
            y.append(m.output(x, self.u[k], self.t[k]) + rng.normal(0.0, noise, m.ny))
        self.y = np.array(y)
        self.x0, self.P0 = np.asarray(x0, float), np.diag(P0)
        self.Q, self.R = np.diag(Q), np.eye(m.ny) * noise**2
        self.nsub = max(1, math.ceil(dt / step - 1e-9))


def crane_case(label, dt, step, samples):
    return Case(label, double_pendulum(2), dt, step, samples,
                [0.0, 0.0, np.deg2rad(-80), 0.0, np.deg2rad(10), 0.0],
                [0.2, 0.0, np.deg2rad(-70), 0.0, 0.0, 0.0], [0.1] * 6, [1e-8, 1e-6] * 3, 0.005,
                lambda t: 5.0 if t < 0.5 else -3.0)


def chain_case(n, samples):
    x_true = np.zeros(n)
    x_true[0::2] = 0.1 * np.sin(np.arange(n // 2))
    return Case(f"chain n={n} (A)", chain_fmu(n), 0.02, 0.005, samples, x_true, np.zeros(n),
                [0.05] * n, [1e-8, 1e-6] * (n // 2), 0.005,
                lambda t: 1.0 if t < 0.5 else -0.5)


# ---- fmukf ----------------------------------------------------------------------------
def fmukf_run(case, alg, online=False, samples=None):
    """A fresh filter per repetition; its construction is not timed (see :func:`measure`).

    ``online``: one ``filter.step`` call per sample (the controller's form) instead of
    ``run_filter`` (the offline form, one compiled loop). ``samples``: the first that
    many samples only (default: all).
    """
    opts = dict(alpha=ALPHA, beta=BETA, kappa=KAPPA) if alg.startswith("ukf") else {}
    filters = []
    K = case.t.size if samples is None else samples
    t, u, y = case.t[:K], case.u[:K], case.y[:K]

    def prepare():
        filters.append(make_filter(alg, case.model, x0=case.x0, P0=case.P0, Q=case.Q, R=case.R,
                                   **opts))

    def run():
        f = filters.pop()
        if online:
            f.update(y[0], u[0], t[0])
            for k in range(1, K):
                f.step(t[k - 1], t[k], u[k - 1], y[k], u[k])
            mean = f.mean
        else:
            mean = run_filter(f, t, u, y).means[-1]
        assert f.engine_steps == 2 * K - 1, "the compiled core was not taken"
        return mean, K - 1
    run.prepare = prepare
    return run


def estimator_run(case, alg):
    """``Estimator.run`` on the case's data with a spec generated for the case's FMU."""
    est = Estimator(FilterSpec.from_fmu(case.path, algorithm=alg, sample_time=case.dt,
                                        integrator="rk4", step=case.step))
    data = {"time": case.t, **dict(zip(est.input_names, case.u.T)),
            **dict(zip(case.model.output_names, case.y.T))}

    def run():
        return est.run(data).result.means[-1], case.t.size - 1
    return run


# ---- the C reference ------------------------------------------------------------------
class Fmu(ctypes.Structure):
    _fields_ = [("c", c_void_p), ("set_time", c_void_p), ("set_states", c_void_p),
                ("get_der", c_void_p), ("set_real", c_void_p), ("get_real", c_void_p),
                ("dd", c_void_p), ("nx", c_int), ("ny", c_int),
                ("u_vr", POINTER(c_uint)), ("y_vr", POINTER(c_uint)),
                ("x_vr", POINTER(c_uint)), ("dx_vr", POINTER(c_uint))]


def compile_reference(folder: Path) -> ctypes.CDLL:
    cc = os.environ.get("CC", "cc")
    lib = folder / "c_reference.so"
    subprocess.run([cc, "-O2", "-shared", "-fPIC", "-o", str(lib), str(HERE / "c_reference.c"),
                    "-lm"], check=True)
    return ctypes.CDLL(str(lib))


class KeptAlive:
    """One FMPy ``FMU2Model`` (Model Exchange), initialized once, with a hand-written RK4."""

    def __init__(self, path, step):
        self.folder = folder = extract(str(path))
        md = read_model_description(folder)
        self.fmu = FMU2Model(guid=md.guid, unzipDirectory=folder,
                             modelIdentifier=md.modelExchange.modelIdentifier, instanceName="x")
        self.fmu.instantiate()
        self.fmu.setupExperiment(startTime=0.0)
        self.fmu.enterInitializationMode()
        self.fmu.exitInitializationMode()
        while self.fmu.newDiscreteStates()[0]:
            pass
        self.fmu.enterContinuousTimeMode()
        self.nx = md.numberOfContinuousStates
        outputs = [v for v in md.modelVariables if v.causality == "output"]
        inputs = [v for v in md.modelVariables if v.causality == "input"]
        self.vr_u = [v.valueReference for v in inputs]
        self.vr_y = [v.valueReference for v in outputs]
        self.vr_x = [d.variable.derivative.valueReference for d in md.derivatives]
        self.vr_dx = [d.variable.valueReference for d in md.derivatives]
        self.step = step
        self._x, self._dx = np.empty(self.nx), np.empty(self.nx)
        self._px = self._x.ctypes.data_as(POINTER(c_double))
        self._pdx = self._dx.ctypes.data_as(POINTER(c_double))

    def f(self, t, x):
        self._x[:] = x
        self.fmu.setTime(t)
        self.fmu.setContinuousStates(self._px, self.nx)
        self.fmu.getDerivatives(self._pdx, self.nx)
        return self._dx.copy()

    def fx(self, x, dt, u, t0):
        self.fmu.setReal(self.vr_u, [u])
        n = max(1, math.ceil(dt / self.step - 1e-9))
        h = dt / n
        x = np.array(x, dtype=float)
        for i in range(n):
            t = t0 + i * h
            k1 = self.f(t, x)
            k2 = self.f(t + h / 2, x + h / 2 * k1)
            k3 = self.f(t + h / 2, x + h / 2 * k2)
            k4 = self.f(t + h, x + h * k3)
            x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        return x

    def hx(self, x):
        self._x[:] = x
        self.fmu.setContinuousStates(self._px, self.nx)
        return np.array(self.fmu.getReal(self.vr_y))

    def reference_struct(self):
        dll = self.fmu.dll
        addr = {n: ctypes.cast(dll[n], c_void_p).value for n in (
            "fmi2SetTime", "fmi2SetContinuousStates", "fmi2GetDerivatives", "fmi2SetReal",
            "fmi2GetReal", "fmi2GetDirectionalDerivative")}
        vr = [np.array(v, dtype=np.uint32) for v in (self.vr_u, self.vr_y, self.vr_x, self.vr_dx)]
        p = [a.ctypes.data_as(POINTER(c_uint)) for a in vr]
        self._keep = getattr(self, "_keep", []) + vr
        return Fmu(self.fmu.component, addr["fmi2SetTime"], addr["fmi2SetContinuousStates"],
                   addr["fmi2GetDerivatives"], addr["fmi2SetReal"], addr["fmi2GetReal"],
                   addr["fmi2GetDirectionalDerivative"], self.nx, len(self.vr_y), *p)

    def close(self):
        self.fmu.terminate()
        self.fmu.freeInstance()
        shutil.rmtree(self.folder, ignore_errors=True)


def reference_run(lib, plant, case, alg, samples=None):
    """``samples``: the first that many samples only (default: all)."""
    fmu = plant.reference_struct()
    K = case.t.size if samples is None else samples
    t = np.ascontiguousarray(case.t[:K])
    u = np.ascontiguousarray(case.u[:K, 0])
    y = np.ascontiguousarray(case.y[:K])
    Q, R = np.ascontiguousarray(case.Q), np.ascontiguousarray(case.R)
    d = ctypes.c_double

    def run():
        x, P = case.x0.copy(), np.ascontiguousarray(case.P0.copy())
        ptr = [a.ctypes.data_as(c_void_p) for a in (t, u, y)]
        if alg == "ukf":
            lib.ref_ukf(ctypes.byref(fmu), t.size, *ptr, case.nsub, d(ALPHA), d(BETA), d(KAPPA),
                        Q.ctypes.data_as(c_void_p), R.ctypes.data_as(c_void_p),
                        x.ctypes.data_as(c_void_p), P.ctypes.data_as(c_void_p))
        else:
            lib.ref_ekf(ctypes.byref(fmu), t.size, *ptr, case.nsub, Q.ctypes.data_as(c_void_p),
                        R.ctypes.data_as(c_void_p), x.ctypes.data_as(c_void_p),
                        P.ctypes.data_as(c_void_p))
        return x, t.size - 1
    return run


# ---- filterpy -------------------------------------------------------------------------
def filterpy_ukf_run(case, fx, hx, samples):
    def run():
        n = case.nx
        pts = MerweScaledSigmaPoints(n, alpha=ALPHA, beta=BETA, kappa=KAPPA)
        f = UnscentedKalmanFilter(dim_x=n, dim_z=case.ny, dt=case.dt, hx=hx, fx=fx, points=pts)
        f.x, f.P, f.Q, f.R = case.x0.copy(), case.P0.copy(), case.Q.copy(), case.R.copy()
        f.sigmas_f = pts.sigma_points(f.x, f.P)
        f.update(case.y[0])
        for k in range(1, samples):
            f.predict(dt=case.dt, u=case.u[k - 1, 0], t0=case.t[k - 1])
            f.update(case.y[k])
        return f.x, samples - 1
    return run


def _fd(fun, x, n_out):
    h = (np.finfo(float).eps ** (1 / 3)) * np.maximum(np.abs(x), 1.0)
    J = np.empty((n_out, x.size))
    for i in range(x.size):
        e = np.zeros(x.size)
        e[i] = h[i]
        J[:, i] = (fun(x + e) - fun(x - e)) / (2 * h[i])
    return J


def filterpy_ekf_run(case, plant, samples):
    def run():
        n = case.nx
        f = ExtendedKalmanFilter(dim_x=n, dim_z=case.ny)
        f.x, f.P, f.Q, f.R = case.x0.copy()[:, None], case.P0.copy(), case.Q.copy(), case.R.copy()

        def hj(x):
            return _fd(plant.hx, x[:, 0], case.ny)

        def hx(x):
            return plant.hx(x[:, 0])[:, None]

        f.update(case.y[0][:, None], hj, hx)
        for k in range(1, samples):
            args = (case.dt, case.u[k - 1, 0], case.t[k - 1])
            x = f.x[:, 0]
            f.F = _fd(lambda z: plant.fx(z, *args), x, n)
            f.x = plant.fx(x, *args)[:, None]
            f.P = f.F @ f.P @ f.F.T + f.Q
            f.update(case.y[k][:, None], hj, hx)
        return f.x[:, 0], samples - 1
    return run


class SimulateFmu:
    """``fmpy.simulate_fmu`` over one sample per sigma point: with ``extracted``, on a folder
    extracted once and its model description read once; without, on the ``.fmu`` file
    itself, as FMPy's documentation calls it (extracted and read again on every call)."""

    def __init__(self, path, step, extracted: bool = True):
        self.folder = extract(str(path))
        self.md = read_model_description(self.folder)
        self.states = [d.variable.derivative.name for d in self.md.derivatives]
        self.step = step
        self.target, self.given_md = (self.folder, self.md) if extracted else (str(path), None)

    def fx(self, x, dt, u, t0):
        start = dict(zip(self.states, map(float, x)), u=u, cs_step=self.step)
        res = simulate_fmu(self.target, model_description=self.given_md, fmi_type="CoSimulation",
                           start_time=t0, stop_time=t0 + dt, output_interval=dt,
                           start_values=start, output=self.states)
        return np.array(res[-1].tolist()[1:])


# ---- the table --------------------------------------------------------------------------
def measure(variants, clock=time.perf_counter, repeats=REPEATS, collect=True):
    """An untimed warm-up round, then ``repeats`` interleaved repetitions timed by ``clock``;
    ``{label: median seconds per step}`` and the final means.

    Each repetition runs the variants in its own shuffled order (seeded; a variant that
    was first before is not first again), so no variant always runs first or always
    after the same other one. Before each variant's untimed set-up (a new fmukf filter)
    the garbage collector runs (unless ``collect`` is false), so that no variant pays for a
    collection of the garbage the ones before it left; it also leaves the caches cold.
    """
    times = {label: [] for label, _ in variants}
    final = {}
    rng = np.random.default_rng(len(variants))
    firsts = set()
    for rep in range(-1, repeats):
        order = list(range(len(variants)))
        if rep >= 0:
            order = [int(i) for i in rng.permutation(len(variants))]
            while order[0] in firsts and len(firsts) < len(variants):
                order = order[1:] + order[:1]
            firsts.add(order[0])
        for label, run in (variants[i] for i in order):
            if collect:
                gc.collect()
            if hasattr(run, "prepare"):
                run.prepare()
            t = clock()
            x, steps = run()
            if rep >= 0:
                times[label].append((clock() - t) / steps)
            final[label] = x
    return {k: statistics.median(v) for k, v in times.items()}, final


def run_header(script: str) -> str:
    """The first line a benchmark prints: the script, the time, the machine and its load."""
    return (f"{script}, {datetime.datetime.now(datetime.timezone.utc):%Y-%m-%d %H:%M} UTC, "
            f"{platform.node()} ({os.cpu_count()} CPUs, "
            f"{platform.processor() or platform.machine()}), Python {platform.python_version()}, "
            f"load {os.getloadavg()[0]:.1f}")


CPU_REPEATS = 200
"""Repetitions of the ``--cpu`` table (``ukf@50`` is a few hundred microseconds a run)."""


def short_run_table(lib, repeats: int = CPU_REPEATS) -> None:
    """``--cpu``: the C reference's UKF step over ``STEPS`` and over ``SHORT`` steps beside
    the fmukf UKF over as many (``ukf@50``: a fresh filter per run, made untimed), by CPU
    time (``time.process_time``: other processes' load does not count), ``repeats``
    interleaved repetitions in shuffled order, median; crane A, crane B, chain of 2. Each
    case twice: with the garbage collector run before each variant (as in the main table:
    caches cold) and without."""
    print(f"CPU microseconds per filter step (time.process_time), median of {repeats} "
          f"interleaved runs in shuffled order after a warm-up round; C ukf and ukf over "
          f"{STEPS} steps per run, C@50 and ukf@50 over {SHORT} (ukf@50: a fresh filter per "
          f"run); gc: the garbage collector run before each run (as in the main table), or "
          f"not\n")
    print(f"{'case':28s} {'gc':>3s} {'C ukf':>8s} {'C@50':>8s} {'ukf':>8s} {'ukf@50':>8s} | "
          f"{'ukf/C':>6s} {'@50/C':>6s} {'@50/C@50':>8s}")
    cases = [crane_case("crane (A) 20 ms / RK4 5 ms", 0.02, 0.005, STEPS + 1),
             crane_case("crane (B) 1 kHz / RK4 1 ms", 0.001, 0.001, STEPS + 1),
             chain_case(2, STEPS + 1)]
    for case in cases:
        plant = KeptAlive(case.path, case.step)
        variants = [("C ukf", reference_run(lib, plant, case, "ukf")),
                    ("C@50", reference_run(lib, plant, case, "ukf", samples=SHORT + 1)),
                    ("ukf", fmukf_run(case, "ukf")),
                    ("ukf@50", fmukf_run(case, "ukf", samples=SHORT + 1))]
        for collect in (True, False):
            med, _ = measure(variants, clock=time.process_time, repeats=repeats,
                             collect=collect)
            us = {k: v * 1e6 for k, v in med.items()}
            print(f"{case.label:28s} {'yes' if collect else 'no':>3s} {us['C ukf']:8.2f} "
                  f"{us['C@50']:8.2f} {us['ukf']:8.2f} {us['ukf@50']:8.2f} | "
                  f"{us['ukf'] / us['C ukf']:6.2f} {us['ukf@50'] / us['C ukf']:6.2f} "
                  f"{us['ukf@50'] / us['C@50']:8.2f}", flush=True)
        plant.close()
        case.model.close()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer samples (a smoke run)")
    ap.add_argument("--no-events", action="store_true",
                    help="leave out the plants with events (bench_events.py's table)")
    ap.add_argument("--cpu", action="store_true",
                    help="only C ukf, ukf and ukf@50 by CPU time over many repetitions "
                         "(crane A, B, chain of 2; about three minutes)")
    args = ap.parse_args()
    scale = 0.2 if args.quick else 1.0
    print(run_header("bench_engine.py"))
    if args.cpu:
        with tempfile.TemporaryDirectory() as tmp:
            lib = compile_reference(Path(tmp))
            lib.ref_ukf.restype = None
            short_run_table(lib)
        return
    steps = max(SHORT, int(STEPS * scale))
    print(f"microseconds per filter step (predict + update), median of {REPEATS} interleaved "
          f"runs in shuffled order after a warm-up round; fmukf and C over {steps} steps per run, "
          f"ukf@50 over {SHORT}\n")
    with tempfile.TemporaryDirectory() as tmp:
        lib = compile_reference(Path(tmp))
        for name in ("ref_ukf", "ref_ekf"):
            getattr(lib, name).restype = None
        cases = [crane_case("crane (A) 20 ms / RK4 5 ms", 0.02, 0.005, steps + 1),
                 crane_case("crane (B) 1 kHz / RK4 1 ms", 0.001, 0.001, steps + 1)]
        cases += [chain_case(n, steps + 1) for n in (2, 6, 20, 50)]
        header = (f"{'case':28s} {'C ukf':>8s} {'ukf':>8s} {'ukf@50':>8s} {'ukf-sr':>8s} "
                  f"{'C ekf':>8s} {'ekf':>8s} {'ekf-sr':>8s} {'step()':>8s} {'fp ukf':>9s} "
                  f"{'fp ekf':>9s} {'sim_fmu':>9s} {'sim_file':>9s} | {'ukf/C':>6s} {'@50/C':>6s} "
                  f"{'ekf/C':>6s} {'fp/ukf':>7s} {'fpE/ekf':>7s} {'sim/ukf':>7s} {'simF/ukf':>8s} "
                  f"{'ekf/ukf':>7s} {'1kHz x':>7s}")
        print(header)
        for case in cases:
            plant = KeptAlive(case.path, case.step)
            few = max(3, min(case.t.size, int(2000 / case.nx / case.nsub)))
            variants = [("C ukf", reference_run(lib, plant, case, "ukf")),
                        ("C ekf", reference_run(lib, plant, case, "ekf"))]
            variants += [(alg, fmukf_run(case, alg)) for alg in ("ukf", "ukf-sr", "ekf", "ekf-sr")]
            variants.append(("ukf@50", fmukf_run(case, "ukf", samples=SHORT + 1)))
            variants.append(("ukf step()", fmukf_run(case, "ukf", online=True)))
            variants += [("fp ukf", filterpy_ukf_run(case, plant.fx, plant.hx, few)),
                         ("fp ekf", filterpy_ekf_run(case, plant, few))]
            sims = []
            if case.label.startswith("crane (A)"):
                sims = [SimulateFmu(case.path, case.step), SimulateFmu(case.path, case.step, False)]
                variants += [(label, filterpy_ukf_run(case, sim.fx, plant.hx, 3))
                             for label, sim in zip(("sim_fmu", "sim_file"), sims)]
            med, _ = measure(variants)
            us = {k: v * 1e6 for k, v in med.items()}
            simcol = (f"{us['sim_fmu']:9.0f} {us['sim_file']:9.0f}" if sims
                      else f"{'-':>9s} {'-':>9s}")
            simratio = (f"{us['sim_fmu'] / us['ukf']:7.0f} {us['sim_file'] / us['ukf']:8.0f}"
                        if sims else f"{'-':>7s} {'-':>8s}")
            head = (f"{min(us['ukf'], us['ekf']) and 1000.0 / max(us['ukf'], us['ekf']):7.1f}"
                    if "1 kHz" in case.label else f"{'-':>7s}")
            print(f"{case.label:28s} {us['C ukf']:8.1f} {us['ukf']:8.1f} {us['ukf@50']:8.1f} "
                  f"{us['ukf-sr']:8.1f} {us['C ekf']:8.1f} {us['ekf']:8.1f} {us['ekf-sr']:8.1f} "
                  f"{us['ukf step()']:8.1f} {us['fp ukf']:9.0f} "
                  f"{us['fp ekf']:9.0f} {simcol} | {us['ukf'] / us['C ukf']:6.2f} "
                  f"{us['ukf@50'] / us['C ukf']:6.2f} {us['ekf'] / us['C ekf']:6.2f} {us['fp ukf'] / us['ukf']:7.1f} "
                  f"{us['fp ekf'] / us['ekf']:7.1f} {simratio} {us['ekf'] / us['ukf']:7.2f} {head}",
                  flush=True)
            plant.close()
            for sim in sims:
                shutil.rmtree(sim.folder, ignore_errors=True)
            case.model.close()
        long = crane_case("crane 10 s at 1 kHz", 0.001, 0.001, 10001)
        med, _ = measure([(alg, fmukf_run(long, alg)) for alg in ("ukf", "ekf")])
        print(f"\nrun_filter over 10 s of 1 kHz crane data ({long.t.size} samples): "
              + ", ".join(f"{alg} {v * (long.t.size - 1):.3f} s" for alg, v in med.items()))
        med, _ = measure([(alg, estimator_run(long, alg)) for alg in ("ukf", "ekf")])
        print(f"Estimator.run (what `fmukf run` does after start-up: the filter plus the output "
              f"standard deviations) over the same data, spec defaults: "
              + ", ".join(f"{alg} {v * (long.t.size - 1):.3f} s" for alg, v in med.items()))
        long.model.close()
    print(f"\nukf, ukf-sr, ekf, ekf-sr = run_filter (one compiled loop) over {steps} steps; ukf@50 "
          f"= the same UKF over {SHORT} steps; step() = the UKF by one filter.step call per sample "
          f"(online form);")
    print("C = c_reference.c (same FMU calls and linear algebra, plain C); fp = filterpy over "
          "one kept-alive FMPy instance with a hand-written RK4 (EKF: central differences);\n"
          "sim_fmu = filterpy UKF with fmpy.simulate_fmu per sigma point (3 steps) on a folder "
          "extracted once; sim_file = the same on the .fmu file (extracted on every call);\n"
          "1kHz x = 1 ms / slower of the fmukf UKF and EKF steps (real-time headroom).")
    if not args.no_events:
        from bench_events import event_table

        print("\nPlants with events (bench_events.py: the compiled core beside c_reference.c's "
              "event protocol and the Python path):")
        event_table(args.quick)


if __name__ == "__main__":
    sys.path.insert(0, str(HERE))
    main()
