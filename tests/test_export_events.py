"""``fmukf export`` of plants with events: state events, time events, step events from
CompletedIntegratorStep and history-dependent discrete state.

The exported FMU runs the compiled core's event protocol as ``fmukf run`` does: every
batch member from the plant's reference FMU state (taken after the plant's
initialization) with the event iteration at its own (t0, x), the reference state
advanced along the filter's mean each sample. Stepped by FMPy over a simulated run
(an outlier in row 5 for the innovation gate), its outputs equal ``Estimator.run``'s (the
code of ``fmukf run``) to 1e-9 of each state's largest sd, with the same number of
measurements used per sample (``updated``) and the same gated samples. Every test plant
runs at least once, and every pairing of an FMI 2 or FMI 3 estimator with an FMI 2 or FMI 3
plant. The estimator's FMU state carries the plant's reference state: a run resumed from a
saved state (the state itself, its serialized bytes, a fresh instance) equals the
uninterrupted run to the bit, and where the plant does not declare canSerializeFMUstate
the export says so and serializing fails with a message naming it.
"""

import shutil
import warnings
from pathlib import Path

import numpy as np
import pytest
import tomlkit
from fmpy import read_model_description

from conftest import build_test_fmu, noisy_outputs, om_shaped_fmu, replace_in_description
from fmukf.cli import main
from fmukf.errors import FMUError
from fmukf.estimator import Estimator
from fmukf.export import ExportError, export_fmu
from fmukf.models import load_fmu_model
from export_setup import Driven

TOL = 1e-9

# plant: (integrator step, sample interval, samples, measurement sd)
PLANTS = {
    "om_shaped": (0.005, 0.02, 50, 0.01),
    "bouncing_ball": (0.005, 0.1, 40, 0.01),
    "stick_slip": (0.01, 0.05, 60, 0.01),
    "time_event": (0.005, 0.02, 40, 0.01),
    "kicked_ball": (0.005, 0.1, 30, 0.01),
}


def _plant_fmu(name: str, fmi: int, folder):
    """The test FMU; om_shaped as OpenModelica writes it: FMI 2 without
    completedIntegratorStepNotNeeded (the call is needed), FMI 3 with
    needsCompletedIntegratorStep="true"."""
    if name == "om_shaped" and fmi == 2:
        return om_shaped_fmu(2, folder)
    path = build_test_fmu(name, fmi)
    dst = folder / path.name
    shutil.copy(path, dst)
    return dst


def _simulated(fmu, name: str) -> dict:
    """A run of the plant (the inputs 3 sin(2 t)) with measurement noise, an outlier in row 5:
    the data table fmukf run reads."""
    step, dt, K, sd = PLANTS[name]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model = load_fmu_model(fmu, integrator="rk4", step=step)
    try:
        t = np.arange(K) * dt
        U = 3.0 * np.sin(2.0 * t)[:, None] * np.ones((1, model.nu))
        Y = noisy_outputs(model, t, U, sd)
        Y[5] = 50.0
        data = {"time": t}
        data.update({n: U[:, i] for i, n in enumerate(model.input_names)})
        data.update({n: Y[:, i] for i, n in enumerate(model.output_names)})
        return data
    finally:
        model.close()


def _spec(fmu, name: str, algorithm: str, estimate: bool = False) -> str:
    """The spec ``fmukf init`` writes for the plant, with ``algorithm``; ``estimate``: the
    restitution e estimated from 0.6 (truth 0.8) within [0, 1]."""
    step, dt, _, _ = PLANTS[name]
    spec = fmu.parent / f"{name}-{algorithm}{'-e' if estimate else ''}.toml"
    assert main(["init", str(fmu), "-o", str(spec), "--sample-time", str(dt), "--integrator",
                 "rk4", "--step", str(step)] + (["--estimate", "e"] if estimate else []),
                isolate=False) == 0
    doc = tomlkit.parse(spec.read_text())
    doc["filter"]["algorithm"] = algorithm
    if estimate:
        doc["parameters"]["e"].update({"init": 0.6, "P0": 0.04, "Q": 1e-6, "min": 0.0,
                                       "max": 1.0})
    spec.write_text(tomlkit.dumps(doc))
    return str(spec)


def _reference(spec, data):
    """``fmukf run``'s estimates (states and their sd), the measurements each row's update
    used and the gated marks, with the path it took."""
    est = Estimator.from_spec(spec)
    try:
        res = est.run(data)
        table = res.to_table()
    finally:
        est.model.close()
    states, outputs = list(est.state_names), [c for c in table if c.endswith(":gated")]
    x = np.column_stack([table[n] for n in states])
    sd = np.column_stack([table[n + ":sd"] for n in states])
    measured = np.column_stack([np.isfinite(data[n]) for n in est.output_names])
    gated = np.column_stack([np.asarray(table[c], dtype=bool) for c in outputs])
    return x, sd, (measured & ~gated).sum(axis=1), gated, res.path, states


def _inputs(drv, data, k):
    """The plant inputs and the measurements of row k into the exported FMU."""
    names = [n for n in data if n != "time"]
    refs = [drv.vr[n] if n in drv.vr else drv.vr["m_" + n] for n in names]
    drv.set(refs, [data[n][k] for n in names])


def _driven(drv, data, states, rows):
    """x_, sd_ of every state and updated after each row's doStep."""
    refs = ([drv.vr["x_" + n] for n in states] + [drv.vr["sd_" + n] for n in states]
            + [drv.vr["updated"]])
    dt = float(data["time"][1] - data["time"][0])
    out = []
    for k in rows:
        _inputs(drv, data, k)
        drv.do_step(float(data["time"][k]), dt)
        out.append(drv.get(refs))
    return np.array(out)


def _equals_fmukf_run(tmp_path, name, plant_fmi, fmi, algorithm, estimate=False):
    fmu = _plant_fmu(name, plant_fmi, tmp_path)
    data = _simulated(fmu, name)
    spec = _spec(fmu, name, algorithm, estimate)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        exported = export_fmu(spec, tmp_path / f"est{fmi}.fmu", fmi_version=fmi)
        x, sd, updated, gated, path, states = _reference(spec, data)
    assert path == "compiled core"
    drv = Driven(exported)
    try:
        got = _driven(drv, data, states, range(data["time"].shape[0]))
    finally:
        drv.close()
    n = len(states)
    scale = np.max(sd, axis=0)
    err = np.max(np.abs(got[:, :n] - x) / scale)
    err_sd = np.max(np.abs(got[:, n:2 * n] - sd) / scale)
    assert err <= TOL and err_sd <= TOL, (err, err_sd)
    np.testing.assert_array_equal(got[:, -1], updated)
    assert gated[5].all() and got[5, -1] == 0   # the outlier: gated by both
    return got, states


# every plant at least twice (both plant FMI versions), each pairing of estimator and plant
# FMI versions, and every algorithm on several plants
CASES = [
    ("om_shaped", 2, 2, "ukf"), ("om_shaped", 3, 3, "ekf"),
    ("bouncing_ball", 2, 3, "ukf-sr"), ("bouncing_ball", 3, 2, "ekf"),
    ("stick_slip", 2, 2, "ekf-sr"), ("stick_slip", 3, 3, "ukf"),
    ("time_event", 2, 3, "ekf"), ("time_event", 3, 2, "ukf-sr"),
    ("kicked_ball", 2, 2, "ukf"), ("kicked_ball", 3, 3, "ekf-sr"),
]


@pytest.mark.parametrize("name, plant_fmi, fmi, algorithm", CASES,
                         ids=[f"{n}-plant{p}-fmi{f}-{a}" for n, p, f, a in CASES])
def test_exported_fmu_on_an_event_plant_equals_fmukf_run(tmp_path, name, plant_fmi, fmi,
                                                         algorithm):
    _equals_fmukf_run(tmp_path, name, plant_fmi, fmi, algorithm)


@pytest.mark.parametrize("plant_fmi, fmi, algorithm", [(2, 3, "ukf"), (3, 2, "ekf")],
                         ids=["plant2-fmi3-ukf", "plant3-fmi2-ekf"])
def test_exported_fmu_estimates_a_parameter_across_state_and_time_events(tmp_path, plant_fmi,
                                                                         fmi, algorithm):
    """The kicked ball (bounces and a kick at 0.73 s, between samples) with its tunable
    restitution e estimated from 0.6: the exported FMU equals fmukf run, and x_e moves
    towards the truth (0.8)."""
    got, states = _equals_fmukf_run(tmp_path, "kicked_ball", plant_fmi, fmi, algorithm,
                                    estimate=True)
    assert states == ["h", "v", "e"]
    assert abs(got[-1, 2] - 0.8) < abs(0.6 - 0.8) / 2


def _resumed(drv, data, states, half):
    """(the run to row half, from there on, the same after restoring the state saved at
    half, after restoring its serialized bytes) of one instance, and the bytes."""
    get_state, set_state, free_state, serialize, deserialize = drv.state_calls()
    n = data["time"].shape[0]
    before = _driven(drv, data, states, range(half))
    saved = get_state()
    blob = bytes(serialize(saved))
    first = _driven(drv, data, states, range(half, n))
    set_state(saved)
    again = _driven(drv, data, states, range(half, n))
    restored = deserialize(blob)
    set_state(restored)
    third = _driven(drv, data, states, range(half, n))
    free_state(saved)
    free_state(restored)
    return before, first, again, third, blob


@pytest.mark.parametrize("name, plant_fmi, fmi, half", [("kicked_ball", 2, 2, 10),
                                                        ("stick_slip", 3, 3, 30)],
                         ids=["kicked_ball-plant2-fmi2", "stick_slip-plant3-fmi3"])
def test_fmu_state_round_trip_mid_run_on_an_event_plant(tmp_path, name, plant_fmi, fmi, half):
    """Saved mid-run, where the plant's reference state is no longer the one after its
    initialization (the kick at 0.73 s done; the stick-slip mode history), the run continued,
    restored (the state, its serialized bytes, and those bytes in a fresh instance that was
    only instantiated): the same outputs to the bit as the uninterrupted run, which equals
    fmukf run; after a reset and a new initialization the whole run again, to the bit."""
    from fmpy.fmi2 import FMU2Slave
    from fmpy.fmi3 import FMU3Slave

    fmu = _plant_fmu(name, plant_fmi, tmp_path)
    data = _simulated(fmu, name)
    spec = _spec(fmu, name, "ukf")
    exported = export_fmu(spec, tmp_path / f"est{fmi}.fmu", fmi_version=fmi)
    md = read_model_description(str(exported))
    assert md.coSimulation.canGetAndSetFMUstate and md.coSimulation.canSerializeFMUstate
    states = {"kicked_ball": ["h", "v"], "stick_slip": ["x", "v"]}[name]
    drv = Driven(exported)
    try:
        before, first, again, third, blob = _resumed(drv, data, states, half)
        drv.slave.reset()   # the reference state back to the one after initialization
        drv.initialize()
        rerun = _driven(drv, data, states, range(data["time"].shape[0]))
    finally:
        drv.close()
    fresh = Driven(exported)   # for its folder; the instance resumed is only instantiated
    try:
        cls = FMU3Slave if fresh.fmi3 else FMU2Slave
        blank = cls(guid=fresh.md.guid, unzipDirectory=fresh.dir,
                    modelIdentifier=fresh.md.coSimulation.modelIdentifier, instanceName="resumed")
        blank.instantiate()
        deserialize = blank.deserializeFMUState if fresh.fmi3 else blank.deSerializeFMUstate
        state = deserialize(blob)
        (blank.setFMUState if fresh.fmi3 else blank.setFMUstate)(state)
        (blank.freeFMUState if fresh.fmi3 else blank.freeFMUstate)(state)
        fresh.slave.terminate()
        fresh.slave.freeInstance()
        fresh.slave = blank
        resumed = _driven(fresh, data, states, range(half, data["time"].shape[0]))
    finally:
        fresh.close()
    reference = _driven_reference(spec, data, states)
    np.testing.assert_allclose(first, reference[half:], rtol=0, atol=1e-9 * np.max(first))
    assert np.array_equal(first, again)
    assert np.array_equal(first, third)
    assert np.array_equal(first, resumed)
    assert np.array_equal(np.vstack([before, first]), rerun)


def _driven_reference(spec, data, states):
    x, sd, updated, _, _, _ = _reference(spec, data)
    return np.column_stack([x, sd, updated])


@pytest.mark.parametrize("fmi", [2, 3], ids=["fmi2", "fmi3"])
def test_a_plant_that_cannot_serialize_its_state_exports_with_get_and_set_only(tmp_path,
                                                                                capfd, fmi):
    """A plant with events that declares canSerializeFMUstate="false": the exported FMU
    declares it too; getting and setting its state works (a resumed run equals the
    uninterrupted one), serializing it is an FMI error whose message names the attribute."""
    from fmpy.fmi1 import FMICallException

    attribute = "canSerializeFMUState" if fmi == 3 else "canSerializeFMUstate"
    src = build_test_fmu("bouncing_ball", fmi)
    plant = replace_in_description(src, tmp_path / src.name, f'{attribute}="true"',
                                   f'{attribute}="false"')
    data = _simulated(plant, "bouncing_ball")
    spec = _spec(plant, "bouncing_ball", "ekf")
    exported = export_fmu(spec, tmp_path / f"est{fmi}.fmu", fmi_version=fmi)
    assert not read_model_description(str(exported)).coSimulation.canSerializeFMUstate
    drv = Driven(exported)
    get_state, set_state, free_state, serialize, _ = drv.state_calls()
    try:
        _driven(drv, data, ["h", "v"], range(10))
        saved = get_state()
        first = _driven(drv, data, ["h", "v"], range(10, 20))
        set_state(saved)
        again = _driven(drv, data, ["h", "v"], range(10, 20))
        capfd.readouterr()
        with pytest.raises(FMICallException):
            serialize(saved)
        free_state(saved)
    finally:
        drv.close()
    assert np.array_equal(first, again)
    assert (f'the plant does not declare {attribute}="true": the state can be got and set, '
            f'not serialized') in capfd.readouterr().out


@pytest.mark.parametrize("fmi", [2, 3], ids=["fmi2", "fmi3"])
def test_a_plant_with_events_but_no_fmu_state_is_refused_naming_why(tmp_path, fmi):
    """The thermostat declaring canGetAndSetFMUstate="false": refused, naming its event
    indicators, its discrete variable and the attribute; nothing is written."""
    shutil.copy(build_test_fmu("no_fmu_state", fmi), tmp_path / "plant.fmu")
    assert main(["init", str(tmp_path / "plant.fmu"), "-o", str(tmp_path / "f.toml"),
                 "--integrator", "rk4"], isolate=False) == 0
    with pytest.raises(ExportError) as refused, warnings.catch_warnings():
        warnings.simplefilter("ignore")
        export_fmu(tmp_path / "f.toml", tmp_path / "never.fmu", fmi_version=fmi)
    message = str(refused.value)
    attribute = "canGetAndSetFMUState" if fmi == 3 else "canGetAndSetFMUstate"
    for text in ('numberOfEventIndicators="1"', "discrete local or output variables heater",
                 f'declares {attribute}="false"', "reference FMU state"):
        assert text in message, message
    assert "time event" not in message and "CompletedIntegratorStep" not in message
    assert not (tmp_path / "never.fmu").exists()


@pytest.mark.parametrize("fmi", [2, 3], ids=["fmi2", "fmi3"])
def test_plain_c_host_on_an_event_plant_reproduces_fmpy_bit_for_bit(tmp_path, c_host, fmi):
    """The C host of tests/export_host (dlopen, a second instance alongside, an FMU state
    round trip through serialization after row 10) over the stick-slip export: FMPy's
    outputs to the bit; under tests/sanitize.sh with leak detection, so the plant's
    reference states are freed on every path."""
    import os
    import subprocess

    import fmpy
    from fmpy import extract

    from export_setup import SANITIZING

    fmu = _plant_fmu("stick_slip", fmi, tmp_path)
    data = _simulated(fmu, "stick_slip")
    exported = export_fmu(_spec(fmu, "stick_slip", "ukf"), tmp_path / f"est{fmi}.fmu",
                          fmi_version=fmi)
    md = read_model_description(str(exported))
    outputs = [v.name for v in md.modelVariables if v.causality == "output"]
    drv = Driven(exported)
    try:
        dt = float(data["time"][1] - data["time"][0])
        by_fmpy = []
        for k in range(data["time"].shape[0]):
            _inputs(drv, data, k)
            drv.do_step(float(data["time"][k]), dt)
            by_fmpy.append(drv.get([drv.vr[n] for n in outputs]))
    finally:
        drv.close()
    rows = np.column_stack([data["time"], data["F"], data["y"]])
    rows.astype("<f8").tofile(tmp_path / "rows.bin")
    unzipped = Path(extract(str(exported), unzipdir=str(tmp_path / "unzipped")))
    folder = fmpy.platform if fmi == 2 else fmpy.platform_tuple
    binary = unzipped / "binaries" / folder / f"est{fmi}{fmpy.sharedLibraryExtension}"
    resources = (unzipped / "resources").as_uri() if fmi == 2 else f"{unzipped / 'resources'}/"
    env = dict(os.environ)
    if SANITIZING:
        env["ASAN_OPTIONS"] = "detect_leaks=1:halt_on_error=1"
    proc = subprocess.run([str(c_host), str(fmi), str(binary), resources, md.guid, "2",
                           str(len(outputs)), repr(dt), str(tmp_path / "rows.bin"),
                           str(tmp_path / "out.bin")],
                          capture_output=True, text=True, env=env, timeout=60)
    assert "LeakSanitizer" not in proc.stderr, proc.stderr[-3000:]
    assert proc.returncode == 0, proc.stderr[-2000:]
    by_c = np.fromfile(tmp_path / "out.bin", dtype="<f8").reshape(-1, len(outputs))
    assert np.array_equal(by_c, np.array(by_fmpy))


def test_a_plant_instantiated_only_once_per_process_makes_the_export_declare_it(tmp_path):
    """Each estimator instance instantiates one plant, so the exported FMU declares the
    plant's canBeInstantiatedOnlyOncePerProcess="true"; without it, it declares nothing."""
    src = build_test_fmu("bouncing_ball", 2)
    plant = replace_in_description(src, tmp_path / src.name, "<ModelExchange ",
                                   '<ModelExchange canBeInstantiatedOnlyOncePerProcess="true" ')
    once = export_fmu(_spec(plant, "bouncing_ball", "ukf"), tmp_path / "once.fmu")
    assert read_model_description(str(once)).coSimulation.canBeInstantiatedOnlyOncePerProcess
    (tmp_path / "plain").mkdir()
    plain = _plant_fmu("bouncing_ball", 2, tmp_path / "plain")
    many = export_fmu(_spec(plain, "bouncing_ball", "ukf"), tmp_path / "many.fmu")
    assert not read_model_description(str(many)).coSimulation.canBeInstantiatedOnlyOncePerProcess


@pytest.mark.parametrize("fmi", [2, 3], ids=["fmi2", "fmi3"])
def test_too_many_events_stop_run_and_export_naming_max_events(tmp_path, capfd, fmi):
    """The spec's [integrator] max_events = 3 on the bouncing ball (two events a bounce:
    the impact and the one right after its re-initialization): the sample interval that
    holds two bounces stops `fmukf run`'s estimator with the Python path's error naming
    the key, and the exported FMU's doStep with fmiError and a log naming that cause."""
    from fmpy.fmi1 import FMICallException

    fmu = _plant_fmu("bouncing_ball", 2, tmp_path)
    data = _simulated(fmu, "bouncing_ball")
    spec = _spec(fmu, "bouncing_ball", "ukf")
    doc = tomlkit.parse(Path(spec).read_text())
    doc["integrator"]["max_events"] = 3
    Path(spec).write_text(tomlkit.dumps(doc))
    est = Estimator.from_spec(spec)
    try:
        with pytest.raises(FMUError, match=r"more than 3 events .*\[integrator\] max_events"):
            est.run(data)
    finally:
        est.model.close()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        drv = Driven(export_fmu(spec, tmp_path / "est.fmu", fmi_version=fmi))
    dt = float(data["time"][1] - data["time"][0])
    try:
        with pytest.raises(FMICallException, match=f"fmi{fmi}DoStep"):
            for k in range(data["time"].shape[0]):
                _inputs(drv, data, k)
                drv.do_step(float(data["time"][k]), dt)
    finally:
        drv.slave.freeInstance()
        shutil.rmtree(drv.dir, ignore_errors=True)
    out = capfd.readouterr().out
    assert ("met a plant event that the compiled core does not handle itself: more events "
            "in one step than max_events allows") in out and "max_events = 3)" in out, out
