"""The sphere feature set (unit normal n, L_n of eq. (12)), its sign handling, and the online depth
estimator (catavs.depth): finite differences, degenerate configurations, known answers."""

from __future__ import annotations

import numpy as np
import pytest

from catavs.camera import CentralCamera, mirror_xi_phi
from catavs.conics import sample_line_image
from catavs.depth import DepthEstimator, depth_measurement
from catavs.estimation import fit_great_circle
from catavs.feature_sets import (
    feature_set,
    interaction_matrix_sphere,
    model_lines_sphere,
    orient_normals,
    oriented_directions,
)
from catavs.features import eye_to_hand_interaction_matrix
from catavs.geometry import pose, se3_exp, so3_exp
from catavs.lines import PluckerLine

MIRRORS = ["parabolic", "hyperbolic", "elliptical", "planar", "perspective"]
N_LINES = 3000


def _xi(mirror: str) -> float:
    if mirror in ("planar", "perspective"):
        return mirror_xi_phi(mirror)[0]
    return mirror_xi_phi(mirror, d=0.3, p=0.2)[0]


def _random_lines(rng: np.random.Generator, count: int, xi: float) -> PluckerLine:
    """Random lines in front of the mirror (z of the closest point > -xi, as its field of view
    allows), a third of them degenerate: n_z = 0 exactly (images through the principal point),
    some nearly (|n_z| ~ 1e-9), the rest general."""
    u = rng.normal(size=(count, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    P = rng.normal(size=(count, 3))
    P[:, 2] = np.abs(P[:, 2]) + 0.2 if xi < 0.9 else P[:, 2]
    third = count // 3
    # n_z = 0: the line's moment horizontal: put the line in a plane containing the Z axis
    a = rng.uniform(0, 2 * np.pi, third)
    e = np.stack([np.cos(a), np.sin(a), np.zeros(third)], axis=1)  # a direction in the XY plane
    z = np.array([0.0, 0.0, 1.0])
    lam = rng.uniform(0.3, 2.0, (third, 2))
    P[:third] = lam[:, :1] * e + rng.uniform(-1, 1, (third, 1)) * z
    u_deg = lam[:, 1:] * e + rng.uniform(-1, 1, (third, 1)) * z - P[:third]
    u[:third] = u_deg / np.linalg.norm(u_deg, axis=1, keepdims=True)
    lines = PluckerLine.from_point_direction(P, u)
    return lines


def _n_of_pose(lines: PluckerLine, twist: np.ndarray) -> np.ndarray:
    """Normals of the lines seen by a camera displaced by se3_exp(twist) (body twist)."""
    T = se3_exp(twist)  # camera in the old camera frame
    T_new_old = np.linalg.inv(T)
    m = lines.h[:, None] * lines.n
    R, t = T_new_old[:3, :3], T_new_old[:3, 3]
    u_new = lines.u @ R.T
    m_new = m @ R.T + np.cross(t, u_new)
    return m_new / np.linalg.norm(m_new, axis=1, keepdims=True)


@pytest.mark.parametrize("mirror", MIRRORS)
def test_sphere_interaction_matrix_matches_finite_differences(mirror):
    """L_n (eq. (12)) against central differences of n along each twist direction, 3000 random
    lines per mirror type (a third with n_z = 0 exactly), relative error <= 1e-6."""
    rng = np.random.default_rng(MIRRORS.index(mirror))
    lines = _random_lines(rng, N_LINES, _xi(mirror))
    assert np.sum(np.abs(lines.n[:, 2]) < 1e-12) >= N_LINES // 3 - 5
    L = interaction_matrix_sphere(lines.n, lines.u, lines.h)
    eps = 1e-6
    fd = np.empty_like(L)
    for j in range(6):
        d = np.zeros(6)
        d[j] = eps
        fd[..., j] = (_n_of_pose(lines, d) - _n_of_pose(lines, -d)) / (2 * eps)
    scale = np.maximum(np.abs(L).max(axis=(1, 2)), 1.0)
    rel = np.abs(fd - L).max(axis=(1, 2)) / scale
    assert rel.max() <= 1e-6, rel.max()
    # rank 2 per line, n^T L_n = 0
    assert np.abs(np.einsum("ki,kij->kj", lines.n, L)).max() < 1e-12
    assert np.all(np.linalg.matrix_rank(L[:200]) == 2)


@pytest.mark.parametrize("mirror", MIRRORS)
def test_sphere_normal_measured_through_each_mirror_even_at_nz_zero(mirror):
    """The measured normal (exact image points lifted, plane fitted) equals the line's n for
    every mirror, images through the principal point (n_z = 0) included."""
    xi = _xi(mirror)
    cam = CentralCamera.from_generalized_focal(xi, 200.0, 200.0, 320.0, 240.0, 640, 480)
    rng = np.random.default_rng(10 + MIRRORS.index(mirror))
    lines = _random_lines(rng, 90, xi)
    checked = degenerate = 0
    for i in range(len(lines)):
        pts, _ = sample_line_image(lines[i], cam, 10.0)
        if pts.shape[0] < 8:
            continue
        X, ok = cam.lift(pts)
        n, _ = fit_great_circle(X[ok])
        assert min(np.linalg.norm(n - lines.n[i]), np.linalg.norm(n + lines.n[i])) < 1e-9
        checked += 1
        degenerate += abs(lines.n[i, 2]) < 1e-12
    assert checked >= 20 and degenerate >= 5


def test_eye_to_hand_sphere_matrix_matches_finite_differences():
    """Eq. (21)'s form for L_n: s_dot = -L_n cVb tau for the object's spatial twist in the base."""
    rng = np.random.default_rng(5)
    lines_c = _random_lines(rng, 300, 0.5)
    T_c_b = pose(so3_exp(np.array([0.3, -0.2, 0.5])), np.array([0.2, -0.1, 0.7]))
    Le = eye_to_hand_interaction_matrix(interaction_matrix_sphere(lines_c.n, lines_c.u, lines_c.h), T_c_b)
    T_b_c = np.linalg.inv(T_c_b)
    eps = 1e-6
    for j in range(6):
        d = np.zeros(6)
        d[j] = eps

        def n_after(tw):
            # the object moves by exp(tau) in the base frame: lines_c -> T_c_b exp(tau) T_b_c lines_c
            M = T_c_b @ se3_exp(tw) @ T_b_c
            moved = lines_c.transformed(M)
            return moved.n

        fd = (n_after(d) - n_after(-d)) / (2 * eps)
        assert np.abs(fd - Le[..., j]).max() < 1e-6


def test_orientation_helpers_keep_the_plucker_pair_consistent():
    rng = np.random.default_rng(1)
    lines = _random_lines(rng, 500, 1.0)
    flip = rng.random(500) < 0.5
    n_meas = np.where(flip[:, None], -lines.n, lines.n)
    assert np.allclose(orient_normals(n_meas, lines.n), lines.n)
    u = oriented_directions(n_meas, lines.u + 0.01 * rng.normal(size=(500, 3)), lines.n, lines.u)
    assert np.all(np.abs(np.sum(u * n_meas, axis=1)) < 1e-12)
    # (n_meas, u) consistent: u agrees with the true u where n was not flipped, opposes it where it was
    agree = np.sum(u * lines.u, axis=1) > 0
    assert np.array_equal(agree, ~flip)
    # the matrix from a flipped pair is minus the unflipped one (n and n_dot both flip)
    L_flip = model_lines_sphere(n_meas, lines.u, lines.h, lines.n, lines.u)
    L_true = interaction_matrix_sphere(lines.n, lines.u, lines.h)
    assert np.allclose(np.where(flip[:, None, None], -L_flip, L_flip), L_true)


def test_feature_set_lookup_and_paper_degenerate_branch():
    paper, sphere = feature_set("paper"), feature_set("sphere")
    assert (paper.dim, sphere.dim) == (2, 3)
    n = np.array([[1.0, 0.0, 0.0], [0.0, 0.6, 0.8]])
    s, valid = paper.features(n)
    assert list(valid) == [False, True] and np.isnan(s[0]).all()
    f, valid = sphere.features(n)
    assert valid.all() and np.allclose(f, n)
    from catavs.errors import ScenarioError

    with pytest.raises(ScenarioError):
        feature_set("plucker")


# ------------------------------------------------------------------------------ depth estimator
def _trajectory(lines: PluckerLine, twist: np.ndarray, dt: float, steps: int):
    """Normals and distances of lines seen by a camera moving with a constant body twist."""
    ns, hs, us = [], [], []
    T = np.eye(4)
    for _ in range(steps + 1):
        moved = lines.transformed(np.linalg.inv(T))
        ns.append(moved.n)
        hs.append(moved.h)
        us.append(moved.u)
        T = T @ se3_exp(dt * twist)
    return np.array(ns), np.array(hs), np.array(us)


def test_depth_measurement_is_linear_in_inverse_depth():
    """z = rho phi holds to second order in dt on exact motion (eq. (12))."""
    rng = np.random.default_rng(2)
    lines = _random_lines(rng, 200, 0.5)
    twist = np.array([0.1, -0.05, 0.08, 0.05, -0.1, 0.07])
    dt = 1e-4
    ns, hs, us = _trajectory(lines, twist, dt, 1)
    z, phi = depth_measurement(ns[0], ns[1], us[0], twist, dt)
    pred = phi / hs[0][:, None]
    assert np.abs(z - pred).max() < 1e-4 * max(1.0, np.abs(pred).max())


@pytest.mark.parametrize("guess", [0.5, 1.5])
def test_depth_estimator_converges_to_the_true_distance(guess):
    """Known answer: a camera translating (and rotating) at a constant twist, exact normals, the
    filter started 50 % off: the estimates reach the true, moving h to 1e-3 (relative; what is
    left is the midpoint discretisation of n's motion over dt = 40 ms, O(dt^2))."""
    rng = np.random.default_rng(3)
    lines = PluckerLine.from_point_direction(rng.uniform(-1, 1, (4, 3)) + [0, 0, 1.5],
                                             rng.normal(size=(4, 3)))
    twist = np.array([0.05, -0.04, 0.06, 0.02, -0.03, 0.01])
    dt = 0.04
    ns, hs, us = _trajectory(lines, twist, dt, 300)
    est = DepthEstimator(guess * hs[0], sigma_n=1e-6, q=0.0)
    for t in range(300):
        est.step(ns[t], ns[t + 1], us[t], twist, dt)
    assert np.abs(est.h_hat / hs[-1] - 1).max() < 1e-3
    assert np.all(est.h_sigma < 1e-3 * hs[-1])
    assert np.all(est.information() > 0)


def test_depth_estimator_without_translation_is_not_updated():
    """Pure rotation: n's motion does not depend on h; the estimate stays at the guess."""
    rng = np.random.default_rng(4)
    lines = PluckerLine.from_point_direction(rng.uniform(-1, 1, (3, 3)) + [0, 0, 1.5], rng.normal(size=(3, 3)))
    twist = np.array([0.0, 0.0, 0.0, 0.1, -0.2, 0.05])
    ns, hs, us = _trajectory(lines, twist, 0.04, 50)
    est = DepthEstimator(1.3 * hs[0], sigma_n=1e-6, q=0.0)
    for t in range(50):
        est.step(ns[t], ns[t + 1], us[t], twist, 0.04)
    assert np.allclose(est.h_hat, 1.3 * hs[0])
    assert np.allclose(est.information(), 0.0)


def test_depth_estimator_with_noise_is_consistent():
    """Noisy normals (sigma 1e-3): the error stays within 4 reported sigmas and below 5 %."""
    rng = np.random.default_rng(6)
    lines = PluckerLine.from_point_direction(rng.uniform(-1, 1, (4, 3)) + [0, 0, 1.5], rng.normal(size=(4, 3)))
    twist = np.array([0.1, -0.08, 0.1, 0.0, 0.0, 0.0])
    ns, hs, us = _trajectory(lines, twist, 0.04, 400)
    noisy = ns + 1e-3 * rng.normal(size=ns.shape)
    noisy /= np.linalg.norm(noisy, axis=-1, keepdims=True)
    est = DepthEstimator(1.5 * hs[0], sigma_n=1e-3, q=0.0)
    for t in range(400):
        est.step(noisy[t], noisy[t + 1], us[t], twist, 0.04)
    err = np.abs(est.h_hat - hs[-1])
    assert np.all(err < 4 * est.h_sigma + 1e-9)
    assert np.all(err / hs[-1] < 0.05)


def test_invalid_lines_are_held():
    est = DepthEstimator(np.array([1.0, 2.0]))
    n0 = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0]])
    n1 = np.array([[0.0, 0.01, 1.0], [np.nan, np.nan, np.nan]])
    u = np.array([[1.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
    est.step(n0, n1 / np.linalg.norm(n1, axis=1, keepdims=True), u, np.array([0, 0.1, 0, 0, 0, 0.0]), 0.04)
    assert np.isfinite(est.h_hat).all() and est.h_hat[1] == pytest.approx(2.0, rel=1e-9)


def test_sphere_error_is_the_log_map_with_its_degenerate_branches():
    from catavs.feature_sets import sphere_error

    rng = np.random.default_rng(8)
    a = rng.normal(size=(400, 3))
    a /= np.linalg.norm(a, axis=1, keepdims=True)
    b = rng.normal(size=(400, 3))
    b /= np.linalg.norm(b, axis=1, keepdims=True)
    e = sphere_error(a, b)
    # tangent at n*, length the geodesic distance, first order the chord
    assert np.abs(np.sum(e * b, axis=1)).max() < 1e-12
    assert np.allclose(np.linalg.norm(e, axis=1), np.arccos(np.clip(np.sum(a * b, axis=1), -1, 1)))
    near = b + 1e-5 * rng.normal(size=b.shape)
    near /= np.linalg.norm(near, axis=1, keepdims=True)
    assert np.abs(sphere_error(near, b) - (near - b)).max() < 1e-9
    # theta = 0 and theta = pi branches: finite, the latter the chord
    assert np.abs(sphere_error(b, b)).max() < 1e-15
    assert np.allclose(sphere_error(-b, b), -2 * b)


def test_sphere_run_and_depth_estimates_are_recorded(tmp_path):
    from catavs.depth import depth_topic
    from catavs.recording import read_run
    from catavs.recording.runs import write_run
    from catavs.runner.arm import simulate_arm
    from catavs.scenario import load_scenario

    sc = load_scenario("arm-eye-in-hand")
    sc = sc.model_copy(update={"control": sc.control.model_copy(update={
        "features": "sphere", "interaction": "estimated", "max_steps": 30}),
        "robot": sc.robot.model_copy(update={"kind": "free-flyer"})})
    res = simulate_arm(sc, "exact")
    counts = write_run(res, tmp_path / "run.mcap")
    assert counts[depth_topic("arm")] == res.t_s.size == 30
    depth = [m for m in read_run(tmp_path / "run.mcap", [depth_topic("arm")])]
    assert len(depth) == 30 and depth[0].schema_name == "catavs.DepthEstimate"
    assert np.allclose(depth[0].data["h_hat_m"], 1.5 * np.array(depth[0].data["h_true_m"]))
    assert np.allclose(depth[-1].data["h_hat_m"], res.h_hat[-1])
    feats = [m for m in read_run(tmp_path / "run.mcap", ["catavs/arm/controller/features"])]
    assert feats[0].data["feature_set"] == "sphere" and len(feats[0].data["s"]) == 3 * len(feats[0].data["valid"])
