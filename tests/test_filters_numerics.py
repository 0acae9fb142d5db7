"""Shared numerics: PSD linear algebra, sigma points, estimate types, ill-conditioning."""

import logging
import re

import mpmath
import numpy as np
import pytest

from fmukf.errors import CovarianceError
from fmukf.filters import (
    EKF,
    UKF,
    GaussianEstimate,
    MerweScaledSigmaPoints,
    SqrtGaussianEstimate,
    SquareRootEKF,
    SquareRootUKF,
)
from fmukf.filters.linalg import (
    chol_downdate_columns,
    chol_rank_one,
    chol_solve_right,
    cholesky_lower,
    joseph_update,
    tria,
)
from fmukf.models.linear import LinearModel

RNG = np.random.default_rng(3)


def spd(n, cond=10.0):
    Qm, _ = np.linalg.qr(RNG.standard_normal((n, n)))
    return (Qm * np.geomspace(1.0, 1.0 / cond, n)) @ Qm.T


def test_tria_gives_lower_factor_of_a_at():
    A = RNG.standard_normal((4, 9))
    L = tria(A)
    assert np.allclose(np.triu(L, 1), 0) and np.all(np.diag(L) >= 0)
    np.testing.assert_allclose(L @ L.T, A @ A.T, rtol=1e-13, atol=1e-13)
    np.testing.assert_allclose(L, np.linalg.cholesky(A @ A.T), rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_rank_one_update_and_downdate(sign):
    P = spd(5) + np.eye(5)
    v = 0.3 * RNG.standard_normal(5)
    L1 = chol_rank_one(np.linalg.cholesky(P), v, sign)
    np.testing.assert_allclose(L1, np.linalg.cholesky(P + sign * np.outer(v, v)),
                               rtol=1e-12, atol=1e-12)


def test_downdate_losing_definiteness_raises_naming_the_matrix():
    L = np.linalg.cholesky(np.diag([1.0, 2.0]))
    with pytest.raises(CovarianceError, match=r"my factor: rank-one downdate .* \(pivot 0"):
        chol_rank_one(L, np.array([1.5, 0.0]), -1.0, what="my factor")
    U = np.column_stack([[0.5, 0.0], [0.0, 1.0]])
    np.testing.assert_allclose(chol_downdate_columns(L, U) @ chol_downdate_columns(L, U).T,
                               np.diag([0.75, 1.0]), atol=1e-14)


def test_cholesky_failure_names_the_matrix():
    with pytest.raises(CovarianceError, match="S at t = 3 is not positive definite.*-1.000e"):
        cholesky_lower(np.diag([1.0, -1.0]), "S at t = 3")
    with pytest.raises(CovarianceError, match="non-finite"):
        cholesky_lower(np.array([[np.nan]]), "P")


def test_gain_by_cholesky_solve_and_joseph_form():
    P = spd(4)
    H = RNG.standard_normal((2, 4))
    R = spd(2)
    S = H @ P @ H.T + R
    K = chol_solve_right(P @ H.T, np.linalg.cholesky(S))
    np.testing.assert_allclose(K, P @ H.T @ np.linalg.inv(S), rtol=1e-11, atol=1e-12)
    np.testing.assert_allclose(joseph_update(P, K, H, R), P - K @ S @ K.T, atol=1e-13)
    # a suboptimal gain tells the Joseph form from P - K S K^T and (I - K H) P: only it gives
    # the true error covariance (I - K H) P (I - K H)^T + K R K^T of that gain
    K2 = 0.7 * K
    IKH = np.eye(4) - K2 @ H
    joseph = joseph_update(P, K2, H, R)
    np.testing.assert_allclose(joseph, IKH @ P @ IKH.T + K2 @ R @ K2.T, atol=1e-13)
    assert np.abs(joseph - (P - K2 @ S @ K2.T)).max() > 1e-3
    assert np.abs(joseph - IKH @ P).max() > 1e-3


@pytest.mark.parametrize("alpha, beta, kappa", [(1e-3, 2.0, 0.0), (0.5, 2.0, 1.0), (1.0, 0.0, 3.0)])
def test_merwe_points_reproduce_mean_and_covariance(alpha, beta, kappa):
    n = 4
    pts = MerweScaledSigmaPoints(n, alpha, beta, kappa)
    lam = alpha**2 * (n + kappa) - n
    assert pts.Wm[0] == pytest.approx(lam / (n + lam))
    assert pts.Wc[0] == pytest.approx(lam / (n + lam) + 1 - alpha**2 + beta)
    assert pts.Wm.sum() == pytest.approx(1.0, abs=1e-9)
    m = RNG.standard_normal(n)
    P = spd(n)
    X = pts.sigma_points(m, np.linalg.cholesky(P))
    assert X.shape == (2 * n + 1, n)
    np.testing.assert_allclose(pts.Wm @ X, m, atol=1e-9)
    np.testing.assert_allclose(((X - m).T * pts.Wc) @ (X - m), P, atol=1e-9)


@pytest.mark.parametrize("kwargs, match", [
    ({"n": 0}, "positive integer"),
    ({"n": 3, "alpha": 0.0}, "alpha must be > 0"),
    ({"n": 3, "kappa": -3.0}, "n \\+ kappa must be > 0"),
    ({"n": 3, "beta": np.nan}, "beta must be finite"),
])
def test_bad_sigma_point_parameters(kwargs, match):
    with pytest.raises(ValueError, match=match):
        MerweScaledSigmaPoints(**kwargs)


def test_estimates_are_immutable_and_consistent():
    P = spd(3)
    L = np.linalg.cholesky(P)
    g = GaussianEstimate(np.zeros(3), P)
    s = SqrtGaussianEstimate(np.zeros(3), L)
    with pytest.raises(ValueError, match="read-only"):
        g.mean[0] = 1.0
    with pytest.raises(AttributeError, match="'mean'"):
        g.mean = np.ones(3)
    np.testing.assert_allclose(s.cov, P, atol=1e-14)
    np.testing.assert_allclose(s.std, np.sqrt(np.diag(P)), atol=1e-14)
    np.testing.assert_allclose(g.std, s.std, atol=1e-14)
    with pytest.raises(ValueError, match="lower triangular"):
        SqrtGaussianEstimate(np.zeros(3), L.T)
    with pytest.raises(ValueError, match="cov must have shape"):
        GaussianEstimate(np.zeros(2), P)


# ---- ill-conditioning: nearly collinear measurements with a very precise sensor -----------------
# P0 = I, H = [[1, 1, 1], [1, 1, 1 + d]], R = d^2 I (a classic example, cf. Grewal & Andrews,
# Kalman Filtering, sec. 6.2). The exact posterior's smallest eigenvalue is ~ d^2 / 6 (computed
# below in 60-digit arithmetic); P - K S K^T in double precision cancels it away.
DELTAS = (3e-7, 1e-7, 3e-8)


def ill_model(d):
    return LinearModel(np.eye(3), np.array([[1.0, 1.0, 1.0], [1.0, 1.0, 1.0 + d]]))


def exact_posterior_min_eig(d):
    mpmath.mp.dps = 60
    d = mpmath.mpf(d)
    H = mpmath.matrix([[1, 1, 1], [1, 1, 1 + d]])
    P = mpmath.inverse(mpmath.eye(3) + H.T * H / d**2)
    return float(min(mpmath.eigsy(P)[0]))


def update_ill(cls, d, **opts):
    f = cls(ill_model(d), np.zeros(3), np.ones(3), np.zeros(3), [d**2] * 2, **opts)
    f.update(np.array([1.0, 1.0]), None, 0.0)
    return f


@pytest.mark.parametrize("d", DELTAS)
def test_plain_covariance_update_goes_indefinite_in_floating_point(d):
    """Conventional (I - K H) P in double precision: a negative eigenvalue, the exact one > 0."""
    H = ill_model(d).C
    S = H @ H.T + d**2 * np.eye(2)
    K = np.linalg.solve(S, H).T
    assert np.linalg.eigvalsh(np.eye(3) - K @ H)[0] < 0 < exact_posterior_min_eig(d)


@pytest.mark.parametrize("cls, opts", [(EKF, {"joseph": False}), (UKF, {})])
def test_plain_filters_lose_definiteness_and_say_so(cls, opts):
    """Each d: a CovarianceError naming the update, or a smallest eigenvalue off by > 10x."""
    raised = 0
    for d in DELTAS:
        try:
            f = update_ill(cls, d, **opts)
        except CovarianceError as e:
            assert "update at t = 0.0: posterior covariance is not positive definite" in str(e)
            raised += 1
            continue
        ratio = np.linalg.eigvalsh(f.cov)[0] / exact_posterior_min_eig(d)
        assert not 0.1 < ratio < 10.0
    assert raised >= 1


@pytest.mark.parametrize("cls", [SquareRootEKF, SquareRootUKF])
@pytest.mark.parametrize("d", DELTAS)
def test_square_root_filters_stay_positive_definite(cls, d):
    """The factor's smallest eigenvalue against the 60-digit one: the SR-EKF's QR keeps it to
    ~1e-8 (observed); the SR-UKF (default alpha = 1) within the 20 % asserted, far from the
    plain forms' > 10x."""
    L = update_ill(cls, d).chol
    assert np.all(np.diag(L) > 0)
    min_eig = np.linalg.svd(L, compute_uv=False)[-1] ** 2   # of L L^T, without forming it
    rel = 1e-6 if cls is SquareRootEKF else 0.2
    assert min_eig == pytest.approx(exact_posterior_min_eig(d), rel=rel)


def test_repair_clip_is_logged(caplog):
    with caplog.at_level(logging.WARNING, logger="fmukf.filters.linalg"):
        f = update_ill(UKF, DELTAS[0], repair="clip")
    assert np.linalg.eigvalsh(f.cov)[0] > 0
    assert "posterior covariance is not positive definite" in caplog.text
    assert "eigenvalues clipped" in caplog.text


@pytest.mark.parametrize("alpha", [1e-300, 1e-170, 1e300])
def test_sigma_points_refuse_an_alpha_out_of_floating_point_range(alpha):
    # alpha^2 (n + kappa) underflows to 0 (weights 1 / 0) or overflows: a clear error
    # naming alpha, never a ZeroDivisionError or OverflowError
    from fmukf.filters.sigma_points import MerweScaledSigmaPoints

    with pytest.raises(ValueError, match=re.escape(f"alpha = {alpha!r} puts alpha^2 (n + kappa)")):
        MerweScaledSigmaPoints(6, alpha=alpha)
