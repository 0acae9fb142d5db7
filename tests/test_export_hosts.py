"""The exported estimator FMU in other hosts: a plain C host, FMI++, a Python without
fmukf, and a closed loop of three FMUs."""

import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
from fmpy import extract, read_model_description

from fmukf.export import export_fmu
from fmukf.io import read_csv
from export_setup import DT, FMI, SANITIZING, Driven, reference_of, spec_for


def _run_c_host(c_host, fmu, tmp_path, fmi, rows, *extra, check=True):
    """The C host over the unzipped ``fmu``: rows (time, u, m_s, m_phi) in, the outputs
    back (n rows x outputs), with the completed process; under the sanitizers with leak
    detection."""
    import os

    import fmpy

    md = read_model_description(str(fmu))
    nout = sum(v.causality == "output" for v in md.modelVariables)
    unzipped = Path(extract(str(fmu), unzipdir=str(tmp_path / "unzipped")))
    rows.astype("<f8").tofile(tmp_path / "rows.bin")
    folder = fmpy.platform if fmi == 2 else fmpy.platform_tuple
    binary = (unzipped / "binaries" / folder
              / f"{md.coSimulation.modelIdentifier}{fmpy.sharedLibraryExtension}")
    # FMI 2 takes the resources as a URI, FMI 3 as a path ending in a separator
    resources = (unzipped / "resources").as_uri() if fmi == 2 else f"{unzipped / 'resources'}/"
    env = dict(os.environ)
    if SANITIZING:
        env["ASAN_OPTIONS"] = "detect_leaks=1:halt_on_error=1"
    proc = subprocess.run([str(c_host), str(fmi), str(binary), resources, md.guid, "3",
                           str(nout), repr(DT), str(tmp_path / "rows.bin"),
                           str(tmp_path / "out.bin"), *extra],
                          capture_output=True, text=True, env=env, timeout=60)
    assert "LeakSanitizer" not in proc.stderr, proc.stderr[-3000:]
    if check:
        assert proc.returncode == 0, proc.stderr[-2000:]
    return np.fromfile(tmp_path / "out.bin", dtype="<f8").reshape(-1, nout), proc


@FMI
def test_plain_c_host_reproduces_fmpy_bit_for_bit(export_work, tmp_path, c_host, fmi):
    """A C program built here loads the binary with dlopen: the same outputs as FMPy."""
    fmu = export_fmu(spec_for(export_work, "ukf", 2), export_work / f"host_ukf{fmi}.fmu", fmi_version=fmi)
    data = read_csv(export_work / "meas.csv")
    drv = Driven(fmu)
    try:
        by_fmpy = drv.run(data, range(data["time"].shape[0]))
    finally:
        drv.close()
    rows = np.column_stack([data["time"], data["u"], data["s"], data["phi"]])
    by_c, _ = _run_c_host(c_host, fmu, tmp_path, fmi, rows)
    assert np.array_equal(by_c, by_fmpy, equal_nan=True)


def test_plain_c_host_refuses_variable_counts_out_of_its_arrays(c_host, tmp_path):
    """A negative input count (which made the row read take 0 doubles, forever) or an output
    count outside 1 to 256 is a usage error naming both counts, before the binary is opened."""
    for nin, nout in (("-1", "5"), ("3", "0"), ("65", "5"), ("3", "257")):
        proc = subprocess.run([str(c_host), "2", str(tmp_path / "none.so"), "file:///r", "g",
                               nin, nout, "0.01", "in.bin", "out.bin"],
                              capture_output=True, text=True, timeout=30)
        assert proc.returncode == 2
        assert (f"<n inputs> must be 0 to 64 and <n outputs> 1 to 256, got {nin} and {nout}"
                in proc.stderr), proc.stderr


@FMI
def test_plain_c_host_frees_the_first_instance_when_the_second_fails(export_work, tmp_path, c_host,
                                                                     fmi):
    """The second instance given a wrong token: its instantiate fails, the host exits 3 after
    freeing the first (under tests/sanitize.sh the leak check of the host's run says so)."""
    fmu = export_fmu(spec_for(export_work, "ukf", 2), export_work / f"host_ukf{fmi}.fmu", fmi_version=fmi)
    wrong = "{00000000-0000-0000-0000-000000000000}"
    out, proc = _run_c_host(c_host, fmu, tmp_path, fmi, np.zeros((1, 4)), wrong, check=False)
    assert proc.returncode == 3, proc.stderr[-2000:]
    assert f"instantiate: the token {wrong} is not this FMU's" in proc.stderr
    assert out.size == 0


FMIPP_MISSING = ("FMI++ (fmipp) is not installed: its PyPI sdist builds only with swig, Boost "
                 "and SUNDIALS 3 (Debian has 6.4), or patched to build without SUNDIALS "
                 "(docs/export.md, 'A second importer')")


def test_second_importer_fmipp_agrees_with_fmukf_run_and_fmpy(export_work, tmp_path):
    """FMI++'s Python interface, an importer independent of FMPy (its own C++ loader, name
    look-ups and FMI 2 calls), steps the FMI 2 export over the same rows: ``fmukf run``'s
    estimates to 1e-9, and FMPy's outputs bit for bit when FMPy is given FMI++'s clock."""
    try:
        import fmipp
    except ImportError:
        pytest.skip(FMIPP_MISSING)
    spec = spec_for(export_work, "ukf-sr", 2)
    fmu = export_fmu(spec, export_work / "fmipp_ukf.fmu")
    data = read_csv(export_work / "meas.csv")
    n = data["time"].shape[0]
    (tmp_path / "x").mkdir()
    uri = fmipp.extractFMU(str(fmu), str(tmp_path / "x"))
    slave = fmipp.FMUCoSimulationV2(uri, "fmipp_ukf", False, 1e-9)
    assert slave.instantiate("estimator", 0.0, False, False) == 0   # fmi2OK
    assert slave.initialize(0.0, False, 0.0) == 0
    outputs = [v.name for v in read_model_description(str(fmu)).modelVariables
               if v.causality == "output"]
    by_fmipp = np.empty((n, len(outputs)))
    for k in range(n):
        slave.setRealValue("u", float(data["u"][k]))
        slave.setRealValue("m_s", float(data["s"][k]))
        slave.setRealValue("m_phi", float(data["phi"][k]))
        assert slave.doStep(float(data["time"][k]), DT, True) == 0
        by_fmipp[k] = [slave.getRealValue(name) for name in outputs]
    # no slave.terminate(): FMI++ 2.1 frees the instance there and again when deleted
    del slave
    ref = reference_of(spec, data)
    np.testing.assert_allclose(by_fmipp[::2, :ref.shape[1]], ref, rtol=1e-9, atol=1e-300)
    # FMI++ passes its own clock to fmi2DoStep (the sum of the step sizes), not the caller's
    drv = Driven(fmu)
    try:
        t, by_fmpy = 0.0, np.empty_like(by_fmipp)
        for k in range(n):
            drv.set([drv.vr["u"], drv.vr["m_s"], drv.vr["m_phi"]],
                    [data["u"][k], data["s"][k], data["phi"][k]])
            drv.do_step(t, DT)
            t += DT
            by_fmpy[k] = drv.get([drv.vr[name] for name in outputs])
    finally:
        drv.close()
    assert np.array_equal(by_fmipp, by_fmpy, equal_nan=True)


FRESH_SCRIPT = """
import sys
import numpy as np
try:
    import fmukf
except ImportError:
    pass
else:
    sys.exit("fmukf is importable here")
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave
from fmpy.fmi3 import FMU3Slave
fmu, rows, out, dt = sys.argv[1], np.load(sys.argv[2]), sys.argv[3], float(sys.argv[4])
md = read_model_description(fmu)
fmi3 = md.fmiVersion.startswith("3")
s = (FMU3Slave if fmi3 else FMU2Slave)(guid=md.guid, unzipDirectory=extract(fmu),
    modelIdentifier=md.coSimulation.modelIdentifier, instanceName="fresh")
s.instantiate()
if fmi3:
    s.enterInitializationMode(startTime=0.0)
else:
    s.setupExperiment(startTime=0.0)
    s.enterInitializationMode()
s.exitInitializationMode()
outs = [v.valueReference for v in md.modelVariables if v.causality == "output"]
set_, get = (s.setFloat64, s.getFloat64) if fmi3 else (s.setReal, s.getReal)
got = []
for row in rows:
    set_([0, 1, 2], list(row[1:]))
    s.doStep(float(row[0]), dt)
    got.append(get(outs))
np.save(out, np.array(got))
"""


@FMI
def test_runs_in_a_python_without_fmukf(export_work, tmp_path, fmi):
    """Only FMPy (and its dependencies) on the path, no site-packages processing: fmukf is
    not importable there, and the FMU gives the outputs it gives here."""
    import os
    import sys

    import fmpy

    fmu = export_fmu(spec_for(export_work, "ekf-sr", 1, plant=fmi), export_work / f"fresh{fmi}.fmu",
                     fmi_version=fmi)
    data = read_csv(export_work / "meas.csv")
    rows = np.column_stack([data["time"], data["u"], data["s"], data["phi"]])
    np.save(tmp_path / "rows.npy", rows)
    drv = Driven(fmu)
    try:
        here = np.array([drv.step(data, k) for k in range(rows.shape[0])])
    finally:
        drv.close()
    site = str(Path(fmpy.__file__).parents[1])
    env = {k: v for k, v in os.environ.items() if not k.startswith("PYTHON")}
    env["PYTHONPATH"] = site
    (tmp_path / "fresh.py").write_text(FRESH_SCRIPT)
    proc = subprocess.run([sys.executable, "-S", str(tmp_path / "fresh.py"), str(fmu),
                           str(tmp_path / "rows.npy"), str(tmp_path / "out.npy"), repr(DT)],
                          capture_output=True, text=True, env=env, cwd=tmp_path, timeout=120)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert np.array_equal(np.load(tmp_path / "out.npy"), here, equal_nan=True)


@FMI
def test_closed_loop_of_three_fmus_moves_the_trolley_and_kills_the_sway(tmp_path, fmi):
    """FMPy steps the crane (its own Co-Simulation), the exported EKF and the LQR of
    examples/crane_antisway.py as a host-side gain on the estimator's outputs only; crane
    and estimator both FMI 2 or both FMI 3."""
    import importlib.util
    from pathlib import Path

    from fmukf.examples import double_pendulum
    from fmukf.models import load_fmu_model
    from fmukf.spec import FilterSpec

    where = Path(__file__).resolve().parents[1] / "examples" / "crane_antisway.py"
    loader = importlib.util.spec_from_file_location("crane_antisway", where)
    ex = importlib.util.module_from_spec(loader)
    loader.loader.exec_module(ex)
    dt = ex.SAMPLE_TIME
    shutil.copy(double_pendulum(fmi), tmp_path / "crane.fmu")
    spec = FilterSpec.from_fmu(tmp_path / "crane.fmu", algorithm="ekf", sample_time=dt)
    spec = spec.with_outputs(**{n: {"R": sd ** 2} for n, sd in ex.NOISE_SD.items()})
    spec.save(tmp_path / "ekf.toml")
    estimator = export_fmu(tmp_path / "ekf.toml", tmp_path / "crane_ekf.fmu", fmi_version=fmi)
    model = load_fmu_model(tmp_path / "crane.fmu", integrator="rk4", step=dt / 10,
                           parameters=dict(spec.parameters))
    names = model.state_names
    x_eq = ex.hanging_equilibrium(model)
    F, G = ex.linearize(model, x_eq, dt)
    model.close()
    x_ref = x_eq.copy()
    x_ref[names.index("prismatic.s")] = ex.TARGET
    Rc = np.array([[ex.FORCE_WEIGHT]])
    K = ex.lqr(F, G, np.diag([ex.ANTI_SWAY_WEIGHTS[n] for n in names]), Rc)
    trolley = np.array([names.index("prismatic.s"), names.index("prismatic.v")])
    K_trolley = ex.lqr(F[np.ix_(trolley, trolley)], G[trolley],
                       np.diag([ex.SERVO_WEIGHTS[names[i]] for i in trolley]), Rc)
    lengths = ex._link_lengths(spec)

    def run(gain, feedback):
        plant = Driven(tmp_path / "crane.fmu", dict(zip(names, x_eq)))   # at rest, hanging down
        est = Driven(estimator)
        x_hat_refs = [est.vr["x_" + n.replace(".", "_")] for n in names]
        rng = np.random.default_rng(1)
        x_hat = est.get(x_hat_refs)
        n = int(round(ex.DURATION / dt)) + 1
        sway, s_true = np.empty(n), np.empty(n)
        for k in range(n):
            t = k * dt
            y = plant.get([plant.vr["s"], plant.vr["phi"]])
            y += [ex.NOISE_SD["s"] * rng.standard_normal(), ex.NOISE_SD["phi"] * rng.standard_normal()]
            # the estimate of the previous sample: the host reads it after that doStep
            u = float(-(gain @ (x_hat - x_ref)[feedback])[0])
            plant.set([plant.vr["u"]], [u])
            est.set([est.vr["u"], est.vr["m_s"], est.vr["m_phi"]], [u, y[0], y[1]])
            x = plant.get([plant.vr[n] for n in names])
            sway[k], s_true[k] = ex.load_offset(x, names, lengths), x[0]
            est.do_step(t, dt)
            plant.do_step(t, dt)
            x_hat = est.get(x_hat_refs)
        plant.close()
        est.close()
        return sway, s_true

    late = np.arange(int(round(ex.DURATION / dt)) + 1) * dt >= ex.SETTLE_TIME
    sway, s_true = run(K, np.arange(len(names)))
    sway_plain, _ = run(K_trolley, trolley)
    assert abs(s_true[-1] - ex.TARGET) < 0.05
    assert np.abs(sway_plain[late]).max() > 0.1         # the comparison really swings
    assert np.abs(sway[late]).max() < 0.1 * np.abs(sway_plain[late]).max()
