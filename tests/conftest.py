"""Shared test fixtures: the example and test FMUs, built once per session.

FMUs are compiled from C by :mod:`fmukf.examples.build` and cached (see
``FMUKF_CACHE_DIR``), so only the first session on a machine pays for the
builds. ``tests/`` is on ``sys.path``: ``from crane_reference import crane_rhs``.
"""

from __future__ import annotations

import sys
from functools import lru_cache
from pathlib import Path

import pytest

TESTS_DIR = Path(__file__).parent
TEST_FMU_DIR = TESTS_DIR / "fmus"
if str(TESTS_DIR) not in sys.path:
    sys.path.insert(0, str(TESTS_DIR))

#: plant folders under tests/fmus
TEST_FMU_NAMES = tuple(sorted(p.name for p in TEST_FMU_DIR.iterdir() if (p / "plant.toml").is_file()))


@lru_cache(maxsize=None)
def build_test_fmu(name: str, fmi_version: int) -> Path:
    """Path of the test FMU ``tests/fmus/<name>`` built for FMI ``fmi_version`` (2 or 3)."""
    from fmukf.examples.build import build_fmu_from_dir

    if name not in TEST_FMU_NAMES:
        raise ValueError(f"no test FMU {name!r}; available: {TEST_FMU_NAMES}")
    return build_fmu_from_dir(TEST_FMU_DIR / name, fmi_version)


def rewrite_fmu(src: Path, dst: Path, *, edit_xml=None, rename=None, extra=()) -> Path:
    """Copy the FMU ``src`` to ``dst``: members renamed by ``rename(name)``,
    modelDescription.xml edited by ``edit_xml(text)``, the ``(name, data)`` of ``extra``
    added."""
    import zipfile

    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w") as zout:
        for info in zin.infolist():
            data = zin.read(info.filename)
            name = rename(info.filename) if rename else info.filename
            if info.filename == "modelDescription.xml" and edit_xml:
                data = edit_xml(data.decode()).encode()
            zout.writestr(name, data)
        for name, data in extra:
            zout.writestr(name, data)
    return dst


def replace_in_description(src: Path, dst: Path, old: str, new: str, count: int = 1) -> Path:
    """``src`` copied to ``dst`` with ``old`` in its modelDescription.xml (which it must
    hold) replaced by ``new`` (the first ``count`` times; -1: all)."""
    def edit(text: str) -> str:
        assert old in text, f"{src.name}: no {old!r} in modelDescription.xml"
        return text.replace(old, new, count)

    return rewrite_fmu(src, dst, edit_xml=edit)


def om_shaped_fmu(fmi_version: int, folder: Path) -> Path:
    """The om_shaped test FMU as OpenModelica writes it: FMI 2 without
    completedIntegratorStepNotNeeded (default false: the call is needed, a copy in
    ``folder``), FMI 3 with needsCompletedIntegratorStep="true" (as built)."""
    path = build_test_fmu("om_shaped", fmi_version)
    if fmi_version == 3:
        return path
    return replace_in_description(path, folder / path.name,
                                  ' completedIntegratorStepNotNeeded="false"', "")


def noisy_outputs(model, t, U, sd: float, seed: int = 3):
    """The model's outputs along its simulated truth from its initial state (the reference
    FMU state advanced along it), plus white noise of ``sd``: ``(len(t), ny)``."""
    import numpy as np

    x, Y = model.initial_state.copy(), []
    rng = np.random.default_rng(seed)
    for k in range(len(t)):
        if k:
            x = model.advance(x, U[k - 1], t[k - 1], t[k])
        Y.append(model.output(x, U[k], t[k]) + rng.normal(0.0, sd, model.ny))
    return np.array(Y)


def fmi2_status(slave, function: str, kind: int, ctype):
    """(status, value) of fmi2Get*Status(kind): FMPy raises on a status above fmi2Warning,
    whose status the exception holds (the value is then not defined)."""
    from ctypes import byref

    from fmpy.fmi1 import FMICallException

    value = ctype()
    try:
        return getattr(slave, function)(slave.component, kind, byref(value)), value.value
    except FMICallException as e:
        return e.status, None


def fmi2_status_table(slave) -> dict:
    """{(function, kind): (status, value)} of the five fmi2Get*Status functions of an FMPy
    FMU2Slave for FMI 2's four status kinds (0 to 3) and one it does not define (7)."""
    from ctypes import c_char_p, c_double, c_int

    functions = (("fmi2GetStatus", c_int), ("fmi2GetRealStatus", c_double),
                 ("fmi2GetIntegerStatus", c_int), ("fmi2GetBooleanStatus", c_int),
                 ("fmi2GetStringStatus", c_char_p))
    return {(f, k): fmi2_status(slave, f, k, ctype)
            for f, ctype in functions for k in (0, 1, 2, 3, 7)}


@pytest.fixture(params=["compiled", "python"])
def filter_path(request, monkeypatch) -> str:
    """Run a test on the compiled core (fmukf.engine) and on the Python path."""
    monkeypatch.setenv("FMUKF_ENGINE", "on" if request.param == "compiled" else "off")
    return request.param


@lru_cache(maxsize=None)
def _crane(fmi_version: int) -> Path:
    from fmukf.examples import double_pendulum

    return double_pendulum(fmi_version)


@pytest.fixture(scope="session", params=[2, 3], ids=["fmi2", "fmi3"])
def crane_fmu(request) -> Path:
    """The double pendulum crane FMU, for FMI 2 and FMI 3."""
    return _crane(request.param)


@pytest.fixture(scope="session")
def crane_fmu2() -> Path:
    return _crane(2)


@pytest.fixture(scope="session")
def crane_fmu3() -> Path:
    return _crane(3)


@pytest.fixture(scope="module")
def crane_exact(crane_fmu2):
    """The crane (FMI 2, RK4 at 5 ms) whose EKF takes F by sensitivities: the Python path's
    to rounding, where forward differences amplify an ulp (tests/test_engine_ekf_routes.py)."""
    from fmukf.models import load_fmu_model

    model = load_fmu_model(crane_fmu2, integrator="rk4", step=0.005, jacobian="sensitivity")
    yield model
    model.close()


@pytest.fixture(scope="session")
def export_work(tmp_path_factory, crane_fmu2, crane_fmu3) -> Path:
    """The folder the ``fmukf export`` tests share (``tests/export_setup.py``): crane.fmu
    (FMI 2) and crane3.fmu (FMI 3), a spec of each (base2.toml, base3.toml), 1 s of
    measured s and phi (phi missing in rows 5 and 17, s in row 9)."""
    from export_setup import make_export_work

    return make_export_work(tmp_path_factory.mktemp("export"), crane_fmu2, crane_fmu3)


@pytest.fixture(scope="session")
def c_host(tmp_path_factory) -> Path:
    """A plain C host of FMUs (tests/export_host/host.c), built once."""
    from export_setup import build_c_host

    host = build_c_host(tmp_path_factory.mktemp("host"))
    if host is None:
        pytest.skip("no C compiler")
    return host


def crane_cli_folder(folder: Path, algorithm: str, stop: float) -> Path:
    """``folder`` with crane.fmu, filter.toml (``algorithm`` at 0.05 s) and meas.csv
    (``stop`` s of simulated data: u = 1 N, s and phi with sd 0.01): what the command-line
    tests start from."""
    import shutil

    from fmukf.io import write_csv
    from fmukf.simulate import simulate
    from fmukf.spec import FilterSpec

    shutil.copy(_crane(2), folder / "crane.fmu")
    FilterSpec.from_fmu(folder / "crane.fmu", algorithm=algorithm, sample_time=0.05).save(
        folder / "filter.toml")
    table = simulate(folder / "crane.fmu", stop=stop, sample_time=0.05, inputs={"u": 1.0},
                     noise={"s": 0.01, "phi": 0.01}, seed=0)
    write_csv(folder / "meas.csv", table)
    return folder


class FmiInstance:
    """One FMU instance through FMPy, with the same calls for FMI 2 and FMI 3.

    ``kind`` is ``"ME"`` or ``"CS"``. Values go in and out as numpy arrays,
    variables by name. Used by the tests of the example FMUs only.
    """

    def __init__(self, path: Path, kind: str, instance_name: str = "test"):
        import numpy as np
        from fmpy import extract, read_model_description
        from fmpy.fmi2 import FMU2Model, FMU2Slave
        from fmpy.fmi3 import FMU3Model, FMU3Slave

        self._np = np
        self.path = Path(path)
        self.kind = kind
        self.md = read_model_description(str(path))
        self.version = 2 if self.md.fmiVersion == "2.0" else 3
        iface = self.md.modelExchange if kind == "ME" else self.md.coSimulation
        if iface is None:
            raise ValueError(f"{path} has no {kind} interface")
        self._unzipdir = extract(str(path))
        cls = {(2, "ME"): FMU2Model, (2, "CS"): FMU2Slave,
               (3, "ME"): FMU3Model, (3, "CS"): FMU3Slave}[(self.version, kind)]
        # FMPy passes FMI 3's instantiationToken as guid as well
        self.fmu = cls(guid=self.md.guid, unzipDirectory=self._unzipdir,
                       modelIdentifier=iface.modelIdentifier, instanceName=instance_name)
        self.fmu.instantiate()
        self.vr = {v.name: v.valueReference for v in self.md.modelVariables}
        self.state_names = [d.variable.derivative.name for d in self.md.derivatives]
        self.derivative_names = [d.variable.name for d in self.md.derivatives]
        self.nx = len(self.state_names)
        self.nz = self.md.numberOfEventIndicators or 0
        self.time = 0.0
        self.next_event_time = None

    # ---- values by name -------------------------------------------------------
    def get(self, names):
        vrs = [self.vr[n] for n in names]
        vals = self.fmu.getReal(vrs) if self.version == 2 else self.fmu.getFloat64(vrs)
        return self._np.array(vals, dtype=float)

    def set(self, names, values):
        vrs = [self.vr[n] for n in names]
        vals = [float(v) for v in values]
        if self.version == 2:
            self.fmu.setReal(vrs, vals)
        else:
            self.fmu.setFloat64(vrs, vals)

    # ---- life cycle ------------------------------------------------------------
    def initialize(self, start_time: float = 0.0, values: dict | None = None):
        """Enter and exit initialization (setting ``values`` there); ME: event iteration, continuous mode."""
        if self.version == 2:
            self.fmu.setupExperiment(startTime=start_time)
            self.fmu.enterInitializationMode()
        else:
            self.fmu.enterInitializationMode(startTime=start_time)
        if values:
            self.set(list(values), list(values.values()))
        self.fmu.exitInitializationMode()
        self.time = start_time
        if self.kind == "ME":
            self.event_update()
            self.fmu.enterContinuousTimeMode()
        return self

    def event_update(self):
        """ME event iteration; returns ``(states_changed, next_event_time or None)``."""
        if self.version == 2:
            info = self.fmu.newDiscreteStates()
        else:
            info = self.fmu.updateDiscreteStates()
        changed, defined, t_next = info[3], info[4], info[5]
        self.next_event_time = t_next if defined else None
        return changed, self.next_event_time

    def handle_event(self):
        """From continuous-time mode: enter event mode, update, back to continuous mode."""
        self.fmu.enterEventMode()
        out = self.event_update()
        self.fmu.enterContinuousTimeMode()
        return out

    def free(self):
        if self.fmu is not None:
            try:
                self.fmu.terminate()
            finally:
                self.fmu.freeInstance()
                self.fmu = None
            import shutil
            shutil.rmtree(self._unzipdir, ignore_errors=True)

    # ---- Model Exchange --------------------------------------------------------
    def set_time(self, t: float):
        self.fmu.setTime(float(t))
        self.time = float(t)

    def set_states(self, x):
        import ctypes
        arr = (ctypes.c_double * self.nx)(*[float(v) for v in x])
        self.fmu.setContinuousStates(arr, self.nx)

    def get_states(self):
        import ctypes
        arr = (ctypes.c_double * self.nx)()
        self.fmu.getContinuousStates(arr, self.nx)
        return self._np.array(arr)

    def derivatives(self, t: float | None = None, x=None):
        import ctypes
        if t is not None:
            self.set_time(t)
        if x is not None:
            self.set_states(x)
        arr = (ctypes.c_double * self.nx)()
        if self.version == 2:
            self.fmu.getDerivatives(arr, self.nx)
        else:
            self.fmu.getContinuousStateDerivatives(arr, self.nx)
        return self._np.array(arr)

    def event_indicators(self):
        import ctypes
        arr = (ctypes.c_double * self.nz)()
        self.fmu.getEventIndicators(arr, self.nz)
        return self._np.array(arr)

    def directional(self, unknowns, knowns, seed):
        u = [self.vr[n] for n in unknowns]
        k = [self.vr[n] for n in knowns]
        return self._np.array(self.fmu.getDirectionalDerivative(u, k, [float(s) for s in seed]))

    # ---- Co-Simulation ---------------------------------------------------------
    def do_step(self, h: float):
        self.fmu.doStep(currentCommunicationPoint=self.time, communicationStepSize=float(h))
        self.time += float(h)

    # ---- FMU state -------------------------------------------------------------
    def get_fmu_state(self):
        return self.fmu.getFMUstate() if self.version == 2 else self.fmu.getFMUState()

    def set_fmu_state(self, state):
        if self.version == 2:
            self.fmu.setFMUstate(state)
        else:
            self.fmu.setFMUState(state)

    def free_fmu_state(self, state):
        if self.version == 2:
            self.fmu.freeFMUstate(state)
        else:
            self.fmu.freeFMUState(state)

    def serialize(self, state) -> bytes:
        return self.fmu.serializeFMUstate(state) if self.version == 2 else self.fmu.serializeFMUState(state)

    def deserialize(self, data: bytes):
        return self.fmu.deSerializeFMUstate(data) if self.version == 2 else self.fmu.deserializeFMUState(data)


@pytest.fixture
def fmi_instance():
    """Factory ``fmi_instance(path, "ME" | "CS")`` of :class:`FmiInstance`; frees them afterwards."""
    made: list[FmiInstance] = []

    def make(path: Path, kind: str = "ME", instance_name: str = "test") -> FmiInstance:
        inst = FmiInstance(path, kind, instance_name)
        made.append(inst)
        return inst

    yield make
    for inst in made:
        inst.free()
