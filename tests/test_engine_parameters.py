"""Estimated tunable parameters in the compiled core (fmukf.engine) against the Python path.

The crane (FMI 2 and 3, RK4) with one parameter appended to the state, as
fmukf.models.parameters.ParameterAugmentedModel does: m_load with a lower bound (log
transform), m_load with an upper bound only, d_prismatic in [0, 10] (logit). Each filter
runs the same data with ``FMUKF_ENGINE=off`` (the reference) and on the core, which
must have run every predict and update and give the same numbers. The UKFs agree to
1e-10 over the run, as without parameters. The EKFs' parameter columns are central
differences (FMI offers no directional derivatives with respect to parameters): as
for the finite-difference Jacobians in tests/test_engine.py, h ~ eps^(1/3) turns a
1-ulp difference of the mean into ~eps/h ~ 1e-11 in F, so the EKFs are held to 1e-9
(measured: 1.3e-10). d_prismatic moves the states by only ~1e-3 of their size per unit
of zeta, so the same ulp is ~eps |x| / (h |dx/dzeta|) ~ 2e-8 of its column: 1e-8 there
(measured: 3e-9).
Both paths write every member's value into the FMU in event mode (the example FMUs
refuse a tunable parameter in continuous-time mode) and keep one account of the values
written.
"""

import numpy as np
import pytest

from conftest import build_test_fmu
from fmukf.filters import make_filter, run_filter
from fmukf.models import load_fmu_model
from fmukf.models.parameters import ParameterAugmentedModel, ParameterTransform
from test_engine import crane_push_data

X_TRUE = np.array([0.0, 0.0, np.deg2rad(-80), 0.0, np.deg2rad(10), 0.0])
Q = [1e-8, 1e-6] * 3
R = [0.005**2] * 2
CASES = {   # FMI version, parameter, initial value, P0, transform, Q of zeta, EKF tolerance
    "m_load-min-fmi2": (2, "m_load", 15.0, 25.0, ParameterTransform(min=1.0), 1e-6, 1e-9),
    "m_load-max-fmi2": (2, "m_load", 15.0, 25.0, ParameterTransform(max=60.0), 0.0, 1e-9),
    "d_prismatic-logit-fmi3": (3, "d_prismatic", 4.0, 4.0, ParameterTransform(0.0, 10.0), 1e-6,
                               1e-8),
}
RUNS = [(c, alg) for c in CASES for alg in ("ukf", "ukf-sr", "ekf", "ekf-sr")]


@pytest.fixture(scope="module")
def data(crane_fmu2):
    """1 s at 20 ms of the crane (m_load 20 kg, d_prismatic 2 N.s/m) under a push, noisy s
    and phi, one phi missing."""
    return crane_push_data(crane_fmu2, {"m_load": 20.0, "d_prismatic": 2.0}, u_after=-2.0)


def _augmented(case, crane_fmu2, crane_fmu3):
    fmi, name, *_ = CASES[case]
    base = load_fmu_model(crane_fmu2 if fmi == 2 else crane_fmu3, integrator="rk4",
                          step=0.005, jacobian="sensitivity")   # dx1/dx to rounding
    return ParameterAugmentedModel(base, [name], [CASES[case][4]])


def _filter(alg, model, case):
    _, _, init, p0, _, q, _ = CASES[case]
    z0 = model.unconstrained([init])
    var_z = p0 / model.derivative(z0)[0] ** 2
    x0 = np.concatenate([X_TRUE + [0.05, 0, 0.05, 0, 0, 0], z0])
    return make_filter(alg, model, x0=x0, P0=[1e-2] * 6 + [var_z], Q=Q + [q], R=R)


def _rel(a, b):
    a, b = np.asarray(a), np.asarray(b)
    return float(np.max(np.abs(a - b)) / np.max(np.abs(a)))


@pytest.mark.parametrize("case,alg", RUNS)
def test_compiled_parameter_estimation_equals_python(monkeypatch, crane_fmu2, crane_fmu3, data,
                                                     case, alg):
    out = {}
    for path in ("python", "compiled"):
        monkeypatch.setenv("FMUKF_ENGINE", "on" if path == "compiled" else "off")
        with _augmented(case, crane_fmu2, crane_fmu3) as model:
            f = _filter(alg, model, case)
            run = run_filter(f, *data)
            out[path] = (f, run, model.base.parameter_range_written, model.base.n_parameter_writes)
    (fp, ref, range_p, writes_p), (fc, fast, range_c, writes_c) = out["python"], out["compiled"]
    n = data[0].size
    assert fp.engine_steps == 0
    assert fc.engine_steps == 2 * (n - 1) + 1          # every predict and update
    tol = CASES[case][6] if alg.startswith("ekf") else 1e-10
    for what in ("means", "stds", "log_likelihood"):
        assert _rel(getattr(ref, what), getattr(fast, what)) < tol, what
    ok = ~np.isnan(ref.nis)
    assert np.array_equal(ok, ~np.isnan(fast.nis))
    assert _rel(ref.nis[ok], fast.nis[ok]) < 100 * tol
    # the core's writes are counted and ranged on the model as the Python path's are
    tr = CASES[case][4]
    np.testing.assert_allclose(range_c, range_p, rtol=10 * tol)
    assert (tr.min is None or range_c[0][0] > tr.min) and (tr.max is None or range_c[1][0] < tr.max)
    assert writes_c > n and abs(writes_c - writes_p) <= 0.1 * writes_p


def test_output_stds_with_parameter_columns(monkeypatch, crane_fmu2, crane_fmu3, data):
    # Estimator.run's sqrt(diag(H P H^T)) with H = [dh/dx, dh/dzeta]: the core's loop
    # against the augmented model's output_jacobian
    t, u, _ = data
    with _augmented("m_load-min-fmi2", crane_fmu2, crane_fmu3) as model:
        kernel = model.compiled_kernel()
        assert kernel is not None
        rng = np.random.default_rng(4)
        means = np.concatenate([X_TRUE, model.unconstrained([18.0])]) + rng.normal(0, 0.01, (5, 7))
        A = rng.normal(size=(5, 7, 7))
        covs = 1e-3 * np.einsum("kij,klj->kil", A, A)
        fast = kernel.output_stds(t[:5], u[:5], means, covs)
        ref = np.empty_like(fast)
        for k in range(5):
            _, H = model.output_jacobian(means[k], u[k], float(t[k]))
            ref[k] = np.sqrt(np.einsum("ij,jk,ik->i", H, covs[k], H))
    assert np.max(np.abs(fast - ref) / ref) < 1e-10


def test_fixed_parameters_keep_the_python_path(monkeypatch):
    # a fixed parameter is set only before initialization (a re-initialized instance per
    # value): no core; the tunable FMU with the same model takes it
    import warnings

    from fmukf.fmu.probe import FmuCapabilityWarning

    monkeypatch.setenv("FMUKF_ENGINE", "on")
    kinds = {}
    for fmu in ("gain_fixed", "gain_tunable"):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", FmuCapabilityWarning)
            base = load_fmu_model(build_test_fmu(fmu, 2), integrator="rk4", step=0.01)
            model = ParameterAugmentedModel(base, ["b"], [ParameterTransform()])
        with model:
            f = make_filter("ukf", model, x0=[0.0, 1.5], P0=[0.1, 0.5], Q=[1e-4, 1e-6], R=[1e-4])
            f.predict([1.0], 0.0, 0.1)
            kinds[fmu] = (model.compiled_kernel() is not None, f.engine_steps)
    assert kinds == {"gain_fixed": (False, 0), "gain_tunable": (True, 1)}
