"""The inverse-iteration smallest eigenvector of the pixel-conic fits' scatter matrices
(``me_conic_jit._smallest_eigvec_psd``) against LAPACK (``np.linalg.eigh``), and each of its
fallback branches against the Jacobi solver it falls back to."""

import numpy as np
import pytest

from catavs.image.me_conic_jit import _smallest_eigvec, _smallest_eigvec_psd


def _check(S, v):
    lam, V = np.linalg.eigh(S)
    gap = (lam[1] - lam[0]) / lam[-1]
    sgn = 1.0 if v @ V[:, 0] >= 0 else -1.0
    assert abs(np.linalg.norm(v) - 1.0) < 1e-14
    # an eigenvector's accuracy is eps ||S|| / gap in both solvers
    assert np.abs(sgn * v - V[:, 0]).max() * gap < 1e-13


@pytest.mark.parametrize("n", [3, 4, 6])
def test_inverse_iteration_matches_lapack_up_to_sign(n):
    rng = np.random.default_rng(100 + n)
    for _ in range(3000):
        m = int(rng.integers(n, 60))
        X = rng.normal(size=(m, n)) * 10.0 ** rng.uniform(-3, 3, n)
        r = rng.random()
        if r < 0.3:  # nearly rank-deficient: one direction at rounding level (a near-exact fit)
            X[:, -1] = X[:, :-1] @ rng.normal(size=n - 1) + rng.normal(0, 1e-9, m)
        elif r < 0.4:  # exactly rank-deficient: fewer points than unknowns
            X = X[: n - 1]
        w = rng.random(X.shape[0])
        S = (X * w[:, None]).T @ X
        _check(S, _smallest_eigvec_psd(S))


def test_on_the_scatter_matrices_of_conic_arcs():
    # what the tracker fits: (x^2, y^2, 2xy, 2x, 2y, 1) of noisy points on ellipse arcs, normalised
    rng = np.random.default_rng(3)
    for _ in range(2000):
        a, b = rng.uniform(20, 400, 2)
        t = np.sort(rng.uniform(0, rng.uniform(0.3, 2 * np.pi), int(rng.integers(6, 60))))
        P = np.c_[a * np.cos(t), b * np.sin(t)] @ np.linalg.qr(rng.normal(size=(2, 2)))[0]
        P += rng.normal(0, rng.choice([0.0, 0.1, 1.0]), P.shape)
        P = (P - P.mean(0)) * (np.sqrt(2) / np.linalg.norm(P - P.mean(0), axis=1).mean())
        x, y = P.T
        D = np.c_[x * x, y * y, 2 * x * y, 2 * x, 2 * y, np.ones_like(x)]
        S = (D * rng.random(len(x))[:, None]).T @ D
        S /= S[0, 0] + S[1, 1] + S[5, 5]
        _check(S, _smallest_eigvec_psd(S))


@pytest.mark.parametrize("n", [3, 4, 6])
def test_each_fallback_gives_the_jacobi_result(n):
    d = np.ones(n)
    d[1] = d[-1] = 0.5
    rng = np.random.default_rng(9)
    X = rng.normal(size=(20, n))
    indefinite = X.T @ X
    indefinite[0, 0] = -1.0
    cases = {
        "zero trace": np.zeros((n, n)),
        "ties (identity)": np.eye(n),
        "ties (two equal smallest)": np.diag(d),
        "indefinite": indefinite,
        "a negative trace": -np.eye(n),
    }
    for name, S in cases.items():
        np.testing.assert_array_equal(_smallest_eigvec_psd(S), _smallest_eigvec(S)[0], err_msg=name)
    S = X.T @ X
    S[1, 0] = np.nan
    assert np.isnan(_smallest_eigvec_psd(S)).all()
    S[1, 0] = np.inf
    assert np.isnan(_smallest_eigvec_psd(S)).all()


def test_only_the_lower_triangle_is_read():
    rng = np.random.default_rng(7)
    X = rng.normal(size=(20, 6))
    S = X.T @ X
    T = np.tril(S) + np.triu(rng.normal(size=(6, 6)), 1)
    u = np.linalg.eigh(S)[1][:, 0]
    assert abs(abs(_smallest_eigvec_psd(T) @ u) - 1.0) < 1e-12
