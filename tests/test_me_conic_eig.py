"""The pixel-conic kernels' small eigen-solvers (catavs.image.me_conic_jit) against LAPACK's
(np.linalg.eigh, the numpy reference's): the closed-form 2x2 with LAPACK's eigenvector signs (the
line fit's l is returned with that sign), the cyclic Jacobi smallest eigenvector of 3x3/4x4/6x6
scatter matrices up to sign (its callers fix the sign), degenerate matrices included."""

import numpy as np
import pytest

from catavs.image.me_conic_jit import _eigh2, _smallest_eigvec


def _sym2(rng, kind):
    a, b, c = rng.normal(size=3) * 10.0 ** rng.integers(-8, 9)
    if kind == "equal_diagonal":
        c = a
    elif kind == "diagonal":
        b = 0.0
    elif kind == "negligible_offdiagonal":  # dsteqr splits it: treated as diagonal
        b = np.sqrt(abs(a * c)) * 1e-17
    elif kind == "zero_diagonal":
        a = c = 0.0
    elif kind == "psd_rank_one":
        a, c = abs(a), abs(c)
        b = np.sqrt(a * c) * rng.choice([-1.0, 1.0])
    elif kind == "covariance":
        d = rng.normal(size=(int(rng.integers(2, 30)), 2)) * rng.uniform(0.01, 100, 2)
        C = d.T @ d / len(d)
        return C
    return np.array([[a, b], [b, c]])


_KINDS = ["random", "equal_diagonal", "diagonal", "negligible_offdiagonal", "zero_diagonal", "psd_rank_one",
          "covariance"]


@pytest.mark.parametrize("kind", _KINDS)
def test_eigh2_is_lapacks_with_its_signs(kind):
    rng = np.random.default_rng(_KINDS.index(kind))
    for _ in range(2000):
        C = _sym2(rng, kind)
        lam, V = np.linalg.eigh(C)
        v, l = _eigh2(C)
        scale = max(np.abs(C).max(), 1e-300)
        np.testing.assert_allclose(v, V[:, 0], rtol=0, atol=1e-12)  # same sign, not only direction
        np.testing.assert_allclose(l / scale, lam / scale, rtol=0, atol=1e-14)


def test_eigh2_exact_special_matrices_and_nan():
    for C in (np.zeros((2, 2)), np.eye(2), np.diag([2.0, 1.0]), np.diag([1.0, 2.0]), np.array([[0.0, 1.0], [1.0, 0.0]]),
              np.array([[1.0, -1.0], [-1.0, 1.0]])):
        lam, V = np.linalg.eigh(C)
        v, l = _eigh2(C)
        np.testing.assert_allclose(v, V[:, 0], rtol=0, atol=1e-15)
        np.testing.assert_allclose(l, lam, rtol=0, atol=1e-15)
    C = np.array([[1.0, np.nan], [np.nan, 1.0]])
    assert np.isnan(_eigh2(C)[0]).all() and np.isnan(_eigh2(C)[1]).all()


@pytest.mark.parametrize("n", [3, 4, 6])
def test_jacobi_smallest_eigvec_matches_lapack_up_to_sign(n):
    rng = np.random.default_rng(n)
    for _ in range(1500):
        m = int(rng.integers(n, 60))
        X = rng.normal(size=(m, n)) * 10.0 ** rng.uniform(-3, 3, n)
        if rng.random() < 0.3:  # nearly rank-deficient: one direction at rounding level
            X[:, -1] = X[:, :-1] @ rng.normal(size=n - 1) + rng.normal(0, 1e-9, m)
        w = rng.random(m)
        S = (X * w[:, None]).T @ X
        lam, V = np.linalg.eigh(S)
        v, l = _smallest_eigvec(S)
        gap = (lam[1] - lam[0]) / lam[-1]
        sgn = 1.0 if v @ V[:, 0] >= 0 else -1.0
        # an eigenvector's accuracy is eps ||S|| / gap in both solvers
        assert np.abs(sgn * v - V[:, 0]).max() * gap < 1e-13
        assert abs(np.linalg.norm(v) - 1.0) < 1e-14
        np.testing.assert_allclose(l / lam[-1], lam / lam[-1], rtol=0, atol=1e-14)


@pytest.mark.parametrize("n", [3, 4, 6])
def test_jacobi_degenerate_matrices(n):
    # zero, identity, diagonal with ties: LAPACK's choice (the first of the equal smallest), exactly
    d = np.ones(n)
    d[1] = d[-1] = 0.5
    for S in (np.zeros((n, n)), np.eye(n), np.diag(d), np.diag(np.arange(n, 0, -1.0))):
        lam, V = np.linalg.eigh(S)
        v, l = _smallest_eigvec(S)
        np.testing.assert_array_equal(v, V[:, 0])
        np.testing.assert_array_equal(l, lam)
    # only the lower triangle is read, as LAPACK's (UPLO="L")
    rng = np.random.default_rng(7)
    X = rng.normal(size=(20, n))
    S = X.T @ X
    T = np.tril(S) + np.triu(rng.normal(size=(n, n)), 1)
    v, _ = _smallest_eigvec(T)
    u = np.linalg.eigh(S)[1][:, 0]
    assert np.abs(abs(v @ u) - 1.0) < 1e-12
    S[0, 1] = np.inf
    assert np.isnan(_smallest_eigvec(S)[0]).all()
