"""The command line end to end, each command in its own process, on the crane FMU:
simulate -> init -> (edit) -> run with EKF and UKF -> report, and the demo."""

from __future__ import annotations

import shutil
import subprocess
import sys
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pytest
import tomlkit

from fmukf.io import read_csv

DT = 0.02
STOP = 6.0
NOISE = {"s": 0.005, "phi": 0.005}
GUESS_ERROR = {"prismatic.s": 0.2, "rev.phi": 0.15, "revolute2.phi": -0.15}
SETTLE = 2.0


def fmukf(*args, cwd, check=True):
    proc = subprocess.run([sys.executable, "-m", "fmukf", *map(str, args)], cwd=cwd,
                          capture_output=True, text=True, timeout=300)
    if check and proc.returncode != 0:
        raise AssertionError(f"fmukf {' '.join(map(str, args))} failed ({proc.returncode}):\n"
                             f"{proc.stdout}\n{proc.stderr}")
    return proc


@pytest.fixture(scope="module")
def work(tmp_path_factory):
    """A folder with the crane FMU, simulated measurements and two edited specs."""
    from fmukf.examples import double_pendulum

    d = tmp_path_factory.mktemp("cli")
    shutil.copy(double_pendulum(), d / "crane.fmu")
    fmukf("simulate", "crane.fmu", "--stop", STOP, "--sample-time", DT,
          "--input", "u=prbs(amplitude=5, period=0.5, seed=2, order=5)",
          *[a for k, v in NOISE.items() for a in ("--noise", f"{k}={v}")], "--seed", 3,
          "-o", "meas.csv", cwd=d)
    meas = read_csv(d / "meas.csv")
    for algorithm in ("ekf", "ukf"):
        fmukf("init", "crane.fmu", "-o", f"{algorithm}.toml", "--algorithm", algorithm,
              "--sample-time", DT, "--integrator", "rk4", "--step", 0.005, cwd=d)
        # the user's edit: a wrong initial guess with a P0 that covers it, R from the noise
        doc = tomlkit.parse((d / f"{algorithm}.toml").read_text())
        for name, table in doc["states"].items():
            error = GUESS_ERROR.get(name, 0.0)
            table["init"] = float(meas[f"{name}:true"][0]) + error
            table["P0"] = max((2 * error) ** 2, 0.01)
            table["Q"] = 1e-8 if name.endswith((".s", ".phi")) else 1e-5
        for name, table in doc["outputs"].items():
            table["R"] = NOISE[name] ** 2
        (d / f"{algorithm}.toml").write_text(tomlkit.dumps(doc))
        fmukf("run", f"{algorithm}.toml", "meas.csv", "-o", f"est-{algorithm}.csv", cwd=d)
    return d


def test_simulate_writes_the_documented_columns(work):
    meas = read_csv(work / "meas.csv")
    states = ["prismatic.s", "prismatic.v", "rev.phi", "rev.w", "revolute2.phi", "revolute2.w"]
    assert list(meas) == (["time", "u", "s", "phi"] + [f"{n}:true" for n in states]
                          + ["s:true", "phi:true"])
    np.testing.assert_allclose(meas["time"], np.arange(round(STOP / DT) + 1) * DT, atol=1e-12)
    np.testing.assert_array_equal(np.unique(meas["u"]), [-5.0, 5.0])
    # phi = rev.phi + pi/2, as the crane declares
    np.testing.assert_allclose(meas["phi:true"], meas["rev.phi:true"] + np.pi / 2, atol=1e-12)
    for name, sd in NOISE.items():
        e = meas[name] - meas[f"{name}:true"]
        assert 0.8 * sd < e.std() < 1.2 * sd  # 301 samples: sd of s/sd is about 0.04


@pytest.mark.parametrize("algorithm", ["ekf", "ukf"])
def test_estimates_converge_to_truth(work, algorithm):
    """After 2 s of settling, every state's RMSE is at most twice the filter's own mean
    reported sd: for a consistent filter the errors are N(0, sd^2), so RMSE ~ sd, and the
    factor 2 leaves room for the errors' time correlation over these 200 samples (observed:
    0.6-0.75 sd, the filters being slightly conservative). RMSE also falls to a fifth of
    the initial guess error, and the measured s and phi come out better than the sensor
    (RMSE below the noise sd; observed about 0.3 sd)."""
    est = read_csv(work / f"est-{algorithm}.csv")
    meas = read_csv(work / "meas.csv")
    np.testing.assert_array_equal(est["time"], meas["time"])
    after = est["time"] >= SETTLE
    for name in ["prismatic.s", "prismatic.v", "rev.phi", "rev.w", "revolute2.phi",
                 "revolute2.w"]:
        err = est[name][after] - meas[f"{name}:true"][after]
        rmse = float(np.sqrt(np.mean(err**2)))
        mean_sd = float(np.mean(est[f"{name}:sd"][after]))
        assert rmse <= 2 * mean_sd, (name, rmse, mean_sd)
        if name in GUESS_ERROR:
            assert rmse <= abs(GUESS_ERROR[name]) / 5, (name, rmse)
    for out, sd in NOISE.items():
        err = est[out][after] - meas[f"{out}:true"][after]
        assert np.sqrt(np.mean(err**2)) < sd
    # the columns `fmukf run` documents
    for col in ["nis", "nees", "s:innovation", "phi:innovation", "rev.phi:sd"]:
        assert col in est


class _Refs(HTMLParser):
    def __init__(self):
        super().__init__()
        self.refs = []

    def handle_starttag(self, tag, attrs):
        self.refs += [v for k, v in attrs if k in ("src", "href") and v]


def test_run_names_the_ekf_jacobian_route_and_the_threads(work):
    """The EKF's line names the route its plant chose when loaded (``jacobian_method``),
    the path line the threads the core ran on; neither for a UKF on one thread."""
    from fmukf.cli.run import JACOBIAN_ROUTES
    from fmukf.models import load_fmu_model

    model = load_fmu_model(work / "crane.fmu", integrator="rk4", step=0.005)
    method = model.jacobian_method
    model.close()
    ekf = fmukf("run", "ekf.toml", "meas.csv", "-o", "e.csv", cwd=work).stdout.splitlines()
    assert ekf[1] == "path: compiled core"
    assert ekf[2] == f"EKF Jacobians: {JACOBIAN_ROUTES[method]}"
    ukf = fmukf("run", "ukf.toml", "meas.csv", "-o", "u.csv", "--threads", 2,
                cwd=work).stdout.splitlines()
    assert ukf[1] == "path: compiled core on 2 threads"
    assert not any(line.startswith("EKF Jacobians") for line in ukf)
    one = fmukf("run", "ukf.toml", "meas.csv", "-o", "u1.csv", cwd=work).stdout.splitlines()
    assert one[1] == "path: compiled core"


def test_a_reader_that_stops_reading_does_not_stop_the_command(work, tmp_path):
    """``fmukf run ... | head -1``: stdout closed before the first line (on a supervised
    worker and in process); the run goes on, writes the estimates it writes without the
    pipe, says nothing on stderr and exits 0."""
    for extra in ([], ["--no-isolate"]):
        out = tmp_path / f"est{len(extra)}.csv"
        proc = subprocess.Popen([sys.executable, "-m", "fmukf", "run", *extra, "ukf.toml",
                                 "meas.csv", "-o", str(out)], cwd=work,
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE)
        proc.stdout.close()   # the reader has left
        err = proc.stderr.read().decode()
        assert proc.wait(timeout=300) == 0 and err == ""
        assert out.read_bytes() == (work / "est-ukf.csv").read_bytes()


def test_report_references_only_existing_files(work):
    proc = fmukf("report", "est-ukf.csv", "--measurements", "meas.csv", "-o", "report",
                 "--settle-time", SETTLE, cwd=work)
    assert "index.html" in proc.stdout and "RMSE" in proc.stdout
    parser = _Refs()
    parser.feed((work / "report" / "index.html").read_text())
    assert {"outputs.png", "states.png", "errors.png", "consistency.png"} <= set(parser.refs)
    for ref in parser.refs:
        assert (work / "report" / ref).is_file(), ref


def test_help_on_every_command(tmp_path, capsys):
    from fmukf.cli import main

    assert fmukf("--help", cwd=tmp_path).stdout.startswith("usage: fmukf [-h]")
    for cmd in ["init", "simulate", "run", "report", "demo"]:
        with pytest.raises(SystemExit) as info:
            main([cmd, "--help"])
        assert info.value.code == 0
        text = capsys.readouterr().out
        assert text.startswith(f"usage: fmukf {cmd}")
        if cmd == "simulate":  # the signal syntax is documented where it is used
            assert "sine(amplitude, frequency [Hz]" in " ".join(text.split())


def _option_help(command: str, option: str) -> str:
    from fmukf.cli import build_parser

    sub = next(a for a in build_parser()._actions if a.dest == "command").choices[command]
    action = next(a for a in sub._actions if option in a.option_strings)
    return " ".join(action.help.split())


def test_help_says_the_defaults_and_names_pages_not_paths(tmp_path):
    """What the options do when left out, as the code does it: init's integrator, simulate's
    step (not used by its default integrator, cvode) and seed (new noise every run); the
    export help names its documentation page by its title, no help a repository path."""
    from fmukf.cli import build_parser
    from fmukf.examples import double_pendulum
    from fmukf.simulate import simulate
    from fmukf.spec import FilterSpec

    assert "(default: rk4 for an FMU with Model Exchange, else fmu)" in _option_help(
        "init", "--integrator")
    assert FilterSpec.from_fmu(double_pendulum()).integrator.method == "rk4"
    step = _option_help("simulate", "--step")
    assert "cvode, the default, chooses its own steps and ignores it" in step
    assert "default: cvode" in _option_help("simulate", "--integrator")
    assert "(default: none, so every run draws new noise)" in _option_help("simulate", "--seed")
    noisy = [simulate(double_pendulum(), stop=0.1, sample_time=0.05, noise={"s": 0.01},
                      seed=seed)["s"] for seed in (None, None, 4, 4)]
    assert not np.array_equal(noisy[0], noisy[1]) and np.array_equal(noisy[2], noisy[3])
    export = " ".join(next(a for a in build_parser()._actions if a.dest == "command")
                      .choices["export"].description.split())
    pages = (Path(__file__).parents[1] / "docs").rglob("*.md")   # the page exists
    assert any(p.read_text().startswith("# The filter as an FMU") for p in pages)
    assert "the documentation's page \"The filter as an FMU\"" in export
    for command in ("init", "simulate", "run", "tune", "report", "demo", "export"):
        text = fmukf(command, "--help", cwd=tmp_path).stdout
        assert "docs/" not in text and ".md" not in text, command


def autocorrelation(x: np.ndarray, lag: int) -> float:
    d = x - x.mean()
    return float(d[:-lag] @ d[lag:] / (d @ d))


def autocorrelation_time(x: np.ndarray) -> float:
    """tau = 1 + 2 sum_k rho(k), summed up to the first lag with rho(k) <= 0."""
    tau, lag = 1.0, 1
    while lag < x.size // 2 and (rho := autocorrelation(x, lag)) > 0:
        tau += 2 * rho
        lag += 1
    return tau


def test_demo_end_to_end(tmp_path):
    """The demo writes its files and summary. Its truth carries the process noise its
    filters' Q describes, so after settling the NIS is white (lag-1 autocorrelation within
    3 / sqrt(K) of 0) and its mean lies within the chi-square(K n) / K bounds of K independent
    samples; the NEES is not white (the estimation error decays over ~20 samples), so its
    mean is held to the bounds of K / tau independent samples, tau its integrated
    autocorrelation time (Sokal's estimator). Every state's error stays inside +-3 sd at
    least 99 % of the time (checked from the CSV files, independently of the report, whose
    verdicts must agree)."""
    from scipy.stats import chi2

    from fmukf.demo import SETTLE_TIME

    proc = fmukf("demo", "-o", "demo", cwd=tmp_path)
    out = tmp_path / "demo"
    for name in ["measurements.csv", "filter-ekf.toml", "filter-ukf.toml", "estimates-ekf.csv",
                 "estimates-ukf.csv", "report-ekf/index.html", "report-ukf/index.html",
                 "index.html"]:
        assert (out / name).is_file(), name
    parser = _Refs()
    parser.feed((out / "index.html").read_text())
    assert all((out / r).is_file() for r in parser.refs) and len(parser.refs) == 2
    assert "EKF RMSE" in proc.stdout and "UKF RMSE" in proc.stdout
    assert "revolute2.w" in proc.stdout and "mean NEES" in proc.stdout
    meas = read_csv(out / "measurements.csv")
    for algorithm in ("ekf", "ukf"):
        est = read_csv(out / f"estimates-{algorithm}.csv")
        after = est["time"] >= SETTLE_TIME
        K = int(after.sum())
        nis = est["nis"][after]
        assert abs(autocorrelation(nis, 1)) < 3 / np.sqrt(K), algorithm
        for column, dof, samples in (("nees", 6, K / autocorrelation_time(est["nees"][after])),
                                     ("nis", 2, K)):
            lo, hi = chi2.ppf([0.025, 0.975], samples * dof) / samples
            assert lo < est[column][after].mean() < hi, (algorithm, column, samples)
        for name in ["prismatic.s", "prismatic.v", "rev.phi", "rev.w", "revolute2.phi",
                     "revolute2.w"]:
            z = (est[name] - meas[f"{name}:true"])[after] / est[f"{name}:sd"][after]
            assert np.mean(np.abs(z) <= 3) >= 0.99, (algorithm, name)
        report = (out / f"report-{algorithm}" / "index.html").read_text()
        assert "outside bounds" not in report and report.count(">consistent<") == 2


def test_demo_loads_the_compiled_core_before_it_times_the_filters(tmp_path, monkeypatch):
    """The first demo on a machine builds the compiled core: before the filters' timed runs
    (and says so), not inside the first filter's run time. Seen from ``Estimator.run``: the
    core is loaded whenever it is called."""
    from fmukf import engine
    from fmukf.demo import run_demo
    from fmukf.estimator import Estimator

    if not engine.enabled():
        pytest.skip("FMUKF_ENGINE turns the compiled core off")
    monkeypatch.setattr(engine, "_LIB", None)     # as in a fresh process
    monkeypatch.setattr(engine, "_FAILED", None)
    loaded, run = [], Estimator.run

    def watched(self, *args, **kwargs):
        loaded.append(engine._LIB is not None)
        return run(self, *args, **kwargs)

    monkeypatch.setattr(Estimator, "run", watched)
    lines: list[str] = []
    run_demo(tmp_path / "demo", echo=lines.append)
    assert loaded == [True, True]
    assert [ln for ln in lines if ln.startswith("compiled filter core: ready in ")]


def _rmse_after(est, meas, settle):
    keep = est["time"] >= settle
    names = ["prismatic.s", "prismatic.v", "rev.phi", "rev.w", "revolute2.phi", "revolute2.w"]
    return np.array([np.sqrt(np.mean((est[n][keep] - meas[f"{n}:true"][keep]) ** 2))
                     for n in names])


@pytest.mark.parametrize("fault", ["spike", "offset"])
def test_outliers_are_gated_and_the_run_keeps_its_accuracy(work, fault):
    """One s = 1e30 at t = 3 s, or phi stuck 1000 rad off for 0.5 s from t = 2.5 s: the run
    completes, reports the gated rows, and the RMSE after 2 s stays within 1.2x of the clean
    run's (the gate skips exactly the bad samples, so the filter sees one (or 25) fewer)."""
    from fmukf.io import write_csv

    meas = read_csv(work / "meas.csv")
    bad = {k: np.array(v, copy=True) for k, v in meas.items()}
    if fault == "spike":
        rows = [int(round(3.0 / DT))]
        bad["s"][rows[0]] = 1e30
    else:
        rows = list(range(int(round(2.5 / DT)), int(round(3.0 / DT))))
        bad["phi"][rows] += 1000.0
    write_csv(work / f"meas-{fault}.csv", bad)
    proc = fmukf("run", "ukf.toml", f"meas-{fault}.csv", "-o", f"est-{fault}.csv", cwd=work)
    assert f"skipped {len(rows)} implausible measurement(s), data rows {rows[0] + 1} (" in \
        proc.stdout
    est = read_csv(work / f"est-{fault}.csv")
    column = "s:gated" if fault == "spike" else "phi:gated"
    assert np.flatnonzero(est[column]).tolist() == rows
    clean = _rmse_after(read_csv(work / "est-ukf.csv"), meas, SETTLE)
    got = _rmse_after(est, meas, SETTLE)
    assert np.all(got <= 1.2 * clean), (got / clean)
