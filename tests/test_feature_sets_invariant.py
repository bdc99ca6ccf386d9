"""The study's third feature set, ``invariant``: the pairwise products n_i . n_j of the lines'
interpretation-plane normals (invariant to the camera's rotation), their interaction matrix L_I
against finite differences, and the rotation estimated from the normals (Wahba)."""

from __future__ import annotations

import numpy as np
import pytest

from catavs.feature_sets import interaction_matrix_invariant, invariant_features, line_pairs, rotation_from_normals
from catavs.geometry import so3_exp
from catavs.lines import PluckerLine
from catavs.scenario import load_scenario
from catavs.study import run_convergence_study, starts_behind_line
from tests.test_feature_sets import MIRRORS, N_LINES, _n_of_pose, _random_lines, _xi

K = 4  # lines per group


def _groups(mirror: str) -> PluckerLine:
    """3000 random lines (a third with n_z = 0 exactly), plus degenerate groups: two lines in the
    same interpretation plane (n_i = +-n_j: a zero row) and two parallel lines."""
    rng = np.random.default_rng(100 + MIRRORS.index(mirror))
    lines = _random_lines(rng, N_LINES, _xi(mirror))
    P = np.cross(lines.u, lines.h[:, None] * lines.n)  # closest points
    u = lines.u.copy()
    # groups 0..49: line 1 in line 0's interpretation plane (another point and direction in it)
    for g in range(50):
        a, b = K * g, K * g + 1
        d = rng.normal(size=2)
        u_in = d[0] * u[a] + d[1] * np.cross(lines.n[a], u[a])
        P[b] = P[a] + rng.uniform(0.5, 2.0) * np.cross(lines.n[a], u[a]) * np.sign(rng.normal())
        u[b] = u_in / np.linalg.norm(u_in)
    # groups 50..99: line 1 parallel to line 0
    for g in range(50, 100):
        u[K * g + 1] = u[K * g]
    return PluckerLine.from_point_direction(P, u)


@pytest.mark.parametrize("mirror", MIRRORS)
def test_invariant_interaction_matrix_matches_finite_differences(mirror):
    """L_I against central differences of n_i . n_j along each twist direction, 750 groups of 4
    lines (3000 lines) per mirror type, degenerate ones included: relative error <= 1e-6; the
    rotation columns vanish (the features do not see the camera's rotation)."""
    lines = _groups(mirror)
    assert np.sum(np.abs(lines.n[:, 2]) < 1e-12) >= N_LINES // 3 - 60
    G = N_LINES // K
    n, u, h = (lines.n.reshape(G, K, 3), lines.u.reshape(G, K, 3), lines.h.reshape(G, K))
    same_plane = np.abs(np.abs(np.sum(n[:50, 0] * n[:50, 1], axis=-1)) - 1.0)
    assert same_plane.max() < 1e-9  # the degenerate groups are what they claim
    L = interaction_matrix_invariant(n, u, h)
    assert L.shape == (G, 6, 6)
    def central(j: int, eps: float) -> np.ndarray:
        d = np.zeros(6)
        d[j] = eps
        plus = invariant_features(_n_of_pose(lines, d).reshape(G, K, 3))
        minus = invariant_features(_n_of_pose(lines, -d).reshape(G, K, 3))
        return (plus - minus) / (2 * eps)

    # Richardson-extrapolated central differences (O(eps^4)): lines close to the centre (small h)
    # have large third derivatives, which plain central differences leave at ~1e-6
    eps = 1e-5
    fd = np.empty_like(L)
    for j in range(6):
        fd[..., j] = (4.0 * central(j, eps / 2) - central(j, eps)) / 3.0
    scale = np.maximum(np.abs(L).max(axis=(1, 2)), 1.0)
    rel = np.abs(fd - L).max(axis=(1, 2)) / scale
    assert rel.max() <= 1e-6, rel.max()
    assert np.all(L[..., 3:] == 0.0)
    # pair (0, 1) in one plane (to the 1e-10 of the construction): a zero row (a maximum of n_i . n_j)
    assert np.abs(L[:50, 0]).max() < 1e-8 and np.abs(L[100:, 0]).max() > 1e-3


def test_invariant_features_ignore_rotation_and_follow_signs():
    rng = np.random.default_rng(3)
    n = rng.normal(size=(20, 5, 3))
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    R = so3_exp(rng.normal(size=(20, 3)))
    s = invariant_features(n)
    assert s.shape == (20, 10)
    assert np.allclose(invariant_features(np.einsum("rji,rkj->rki", R, n)), s, atol=1e-14)
    i, j = line_pairs(5)
    assert np.allclose(s[:, 0], np.sum(n[:, i[0]] * n[:, j[0]], axis=-1))
    flipped = n.copy()
    flipped[:, 0] *= -1  # the other normal of plane 0: its pairs change sign, the others not
    sf = invariant_features(flipped)
    assert np.allclose(sf[:, i == 0], -s[:, i == 0]) and np.allclose(sf[:, i != 0], s[:, i != 0])


def test_rotation_from_normals_known_answers():
    rng = np.random.default_rng(4)
    n_star = rng.normal(size=(200, 4, 3))
    n_star /= np.linalg.norm(n_star, axis=-1, keepdims=True)
    angles = rng.uniform(0, np.pi, 200)
    angles[:10] = np.pi  # half turns: the quaternion branch of the log, still exact
    axis = rng.normal(size=(200, 3))
    R = so3_exp(angles[:, None] * axis / np.linalg.norm(axis, axis=1, keepdims=True))
    n = np.einsum("rji,rkj->rki", R, n_star)  # n = R^T n*
    R_hat = rotation_from_normals(n, n_star)
    assert np.abs(R_hat - R).max() < 1e-9
    assert np.allclose(np.linalg.det(R_hat), 1.0)
    # coplanar normals (all in one plane): the SVD's reflection is fixed, still the rotation
    planar = n_star.copy()
    planar[:, :, 2] = 0.0
    planar /= np.linalg.norm(planar, axis=-1, keepdims=True)
    R2 = rotation_from_normals(np.einsum("rji,rkj->rki", R, planar), planar)
    assert np.abs(R2 - R).max() < 1e-9
    with pytest.raises(Exception, match="expected"):
        rotation_from_normals(n[:, :3], n_star)


def test_study_invariant_set_on_the_same_draws():
    sc = load_scenario("arm-eye-in-hand")
    a = run_convergence_study(sc, 24, 11, steps=400, feature_set="sphere")
    b = run_convergence_study(sc, 24, 11, steps=400, feature_set="invariant")
    assert np.array_equal(a.T_initial, b.T_initial)
    sb = b.summary()
    assert sb["feature_set"] == "invariant" and sb["lost_fraction"]["degenerate"] == 0.0
    assert sb["starts_behind_line_fraction"] == a.summary()["starts_behind_line_fraction"]
    for model in ("current", "mean"):
        c = run_convergence_study(sc, 8, 11, steps=50, feature_set="invariant", interaction=model)
        assert c.summary()["lost_fraction"]["degenerate"] == 0.0


def test_study_invariant_small_displacements_converge():
    sc = load_scenario("arm-eye-in-hand")
    r = run_convergence_study(sc, 16, 1, max_scale=0.3, focal_error=0, center_error_px=0, direction_error=0,
                              h_error=0, steps=600, feature_set="invariant")
    assert r.converged.all(), r.summary()


def test_starts_behind_line_geometry():
    """A camera moved from the goal past a line's closest point (along the foot direction
    u x n*, beyond h*) is behind that line; one moved the other way is not."""
    sc = load_scenario("arm-eye-in-hand")
    from catavs.runner.arm import build_lines

    L = build_lines(sc).canonical()
    foot = np.cross(L.u[0], L.n[0])  # the closest point of line 0 is h* foot
    T = np.broadcast_to(np.eye(4), (3, 4, 4)).copy()
    T[0, :3, 3] = 1.2 * L.h[0] * foot
    T[1, :3, 3] = -1.2 * L.h[0] * foot
    flags = starts_behind_line(sc, T)
    assert flags[0] and not flags[2]
    assert flags[1] == bool(np.any(T[1, :3, 3] @ np.cross(L.u, L.n).T > L.h))
