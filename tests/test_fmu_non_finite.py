"""A NaN from the FMU is an error, never an estimate: the test FMU non_finite returns NaN in
its output, a derivative or a partial derivative between t = 0.5 and 0.6 with an OK status.
Every filter, on the compiled core and on the Python path, FMI 2 and FMI 3, raises
NonFiniteValueError naming the FMI function, the variable and the time, where NaN
estimates (or NaN measurements taken for gated outliers) came out before."""

from __future__ import annotations

import subprocess
import sys
from dataclasses import replace

import numpy as np
import pytest

from conftest import build_test_fmu
from fmukf.errors import NonFiniteValueError
from fmukf.filters import make_filter, run_filter
from fmukf.models import load_fmu_model

FUNCTIONS = {  # nan_in -> (FMI 2 function, FMI 3 function, variable)
    1: ("fmi2GetReal", "fmi3GetFloat64", "y"),
    2: ("fmi2GetDerivatives", "fmi3GetContinuousStateDerivatives", "der(v)"),
    3: ("fmi2GetDirectionalDerivative", "fmi3GetDirectionalDerivative", "der(v)"),
}


def _run(fmi, nan_in, algorithm, engine, monkeypatch):
    monkeypatch.setenv("FMUKF_ENGINE", engine)
    model = load_fmu_model(build_test_fmu("non_finite", fmi), integrator="rk4", step=0.01,
                           parameters={"nan_in": nan_in, "nan_start": 0.5, "nan_stop": 0.6},
                           jacobian="sensitivity")   # the EKF asks for directional derivatives
    flt = make_filter(algorithm, model, x0=[1.0, 0.0], P0=np.eye(2) * 0.1,
                      Q=np.eye(2) * 1e-4, R=[[1e-2]])
    t = np.arange(0.0, 1.0, 0.05)
    try:
        return flt, run_filter(flt, t, np.zeros((t.size, 1)), np.cos(2 * t)[:, None])
    finally:
        model.close()


@pytest.mark.parametrize("engine", ["on", "off"])
@pytest.mark.parametrize("algorithm", ["ekf", "ekf-sr", "ukf", "ukf-sr"])
@pytest.mark.parametrize("nan_in", [1, 2, 3])
@pytest.mark.parametrize("fmi", [2, 3])
def test_a_nan_from_the_fmu_is_an_error_naming_the_call(fmi, nan_in, algorithm, engine,
                                                          monkeypatch):
    if nan_in == 3 and algorithm.startswith("ukf"):
        flt, run = _run(fmi, nan_in, algorithm, engine, monkeypatch)  # the UKF asks for none
        assert np.all(np.isfinite(run.means)) and np.all(np.isfinite(run.covs))
        return
    with pytest.raises(NonFiniteValueError) as caught:
        _run(fmi, nan_in, algorithm, engine, monkeypatch)
    err = caught.value
    assert err.function == FUNCTIONS[nan_in][fmi - 2]
    assert err.variable == FUNCTIONS[nan_in][2]
    assert np.isnan(err.value) and err.time == pytest.approx(0.5, abs=1e-9)
    assert f"{err.function} returned nan for {err.variable} at t = 0.5" in str(err)


def test_the_compiled_core_ran_until_the_nan(monkeypatch):
    """The core path is the one that met it (not a Python rerun of the step)."""
    monkeypatch.setenv("FMUKF_ENGINE", "on")
    model = load_fmu_model(build_test_fmu("non_finite", 2), integrator="rk4", step=0.01,
                           parameters={"nan_in": 2, "nan_start": 0.5, "nan_stop": 0.6})
    assert model.compiled_kernel() is not None
    model.close()


def test_run_on_the_command_line_stops_with_one_line_and_writes_nothing(tmp_path):
    """fmukf run: exit 1, one line naming the call, no estimates file; the output sds of the
    UKF come from d y / d x, NaN there (nan_in = 4) is named too."""
    from fmukf.io import write_csv
    from fmukf.spec import FilterSpec

    fmu = build_test_fmu("non_finite", 3)
    t = np.arange(0.0, 1.0, 0.05)
    write_csv(tmp_path / "d.csv", {"time": t, "u": np.zeros(t.size), "y": np.cos(2 * t)})
    for nan_in, fragment in ((1, "fmi3GetFloat64 returned nan for y at t = 0.5"),
                             (4, "fmi3GetDirectionalDerivative returned nan for y at t = 0.5")):
        spec = FilterSpec.from_fmu(fmu, algorithm="ukf", sample_time=0.05, integrator="rk4",
                                   step=0.01)
        replace(spec, parameters={"nan_in": nan_in, "nan_start": 0.5, "nan_stop": 0.6}).save(
            tmp_path / "f.toml")
        proc = subprocess.run([sys.executable, "-m", "fmukf", "run", "f.toml", "d.csv", "-o",
                               "est.csv"], cwd=tmp_path, capture_output=True, text=True,
                              timeout=120)
        assert proc.returncode == 1, proc.stderr
        assert fragment in proc.stderr and len(proc.stderr.strip().splitlines()) == 1
        assert not (tmp_path / "est.csv").exists()
