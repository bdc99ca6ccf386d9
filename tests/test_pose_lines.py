"""catavs.pose_lines: the camera pose from the interpretation planes of known 3-D lines -- the
Jacobian against finite differences, known answers (exact and noisy normals), each degenerate
branch, the planar twin, the tracker, and OpenCV's PnP on the square's corners as an independent
reference (OpenCV has no PnL)."""

from __future__ import annotations

import numpy as np
import pytest

from catavs.geometry import pose, pose_inverse, se3_exp, so3_exp
from catavs.lines import PluckerLine
from catavs.pipeline.arm import arm_task
from catavs.pose_lines import (
    MIN_MOMENT_M,
    LinePoseTracker,
    NoPoseError,
    PoseNotConverged,
    planar_twin,
    plane_residuals,
    pose_from_normals,
    pose_from_normals_search,
    target_plane,
)
from catavs.scenario import load_scenario


def _random_lines(rng: np.random.Generator, k: int) -> tuple[np.ndarray, np.ndarray]:
    """(u_o, m_o) (k, 3): random lines 0.3-1.5 m from the target origin."""
    u = rng.normal(size=(k, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    P = rng.normal(size=(k, 3))
    P *= rng.uniform(0.3, 1.5, (k, 1)) / np.linalg.norm(P, axis=1, keepdims=True)
    return u, np.cross(P, u)


def _random_pose(rng: np.random.Generator, distance_m: float = 1.5) -> np.ndarray:
    return pose(so3_exp(rng.normal(size=3)), rng.normal(size=3) * distance_m)


def _normals(u_o, m_o, T_c_o, rng=None) -> np.ndarray:
    """The true interpretation-plane normals (k, 3) in the camera, random signs when ``rng``."""
    d = u_o @ T_c_o[:3, :3].T
    m = m_o @ T_c_o[:3, :3].T + np.cross(T_c_o[:3, 3], d)
    n = m / np.linalg.norm(m, axis=1, keepdims=True)
    return n if rng is None else n * rng.choice([-1.0, 1.0], size=(len(n), 1))


def _distances(u_o, m_o, T_c_o) -> np.ndarray:
    """(k,) the lines' distances to the camera centre |m_c| (m)."""
    d = u_o @ T_c_o[:3, :3].T
    return np.linalg.norm(m_o @ T_c_o[:3, :3].T + np.cross(T_c_o[:3, 3], d), axis=1)


def _scenario_lines(name: str):
    task = arm_task(load_scenario(name))
    return task, task.lines_o.u, task.lines_o.moment


def _pose_distance(T_a, T_b) -> tuple[float, float]:
    dR = T_a[:3, :3] @ T_b[:3, :3].T
    return (float(np.linalg.norm(T_a[:3, 3] - T_b[:3, 3])),
            float(np.arccos(np.clip((np.trace(dR) - 1) / 2, -1, 1))))


# --- the Jacobian ----------------------------------------------------------------------------------
def test_jacobian_matches_central_differences_on_many_random_cases():
    """d r / d xi (left perturbation se3_exp(xi) T) against central differences: 3000 random lines
    (750 poses x 4 lines), measured normals random (far from the solution) or the true ones (r = 0),
    and awkward lines: 2 cm from the camera centre, and directions nearly along the view ray."""
    rng = np.random.default_rng(14)
    worst = 0.0
    for case in range(750):
        u, m = _random_lines(rng, 4)
        T = _random_pose(rng)
        if case % 3 == 0:  # at the solution: r = 0, J of rank 2 per line
            n = _normals(u, m, T, rng)
        else:
            n = rng.normal(size=(4, 3))
            n /= np.linalg.norm(n, axis=1, keepdims=True)
        if case % 5 == 0:  # a line 2 cm from the camera centre (its plane turns fast with the pose)
            p_c = rng.normal(size=3)
            p_c *= 0.02 / np.linalg.norm(p_c)
            d_c = np.cross(p_c, rng.normal(size=3))
            d_c /= np.linalg.norm(d_c)
            Ti = pose_inverse(T)
            u[0] = Ti[:3, :3] @ d_c
            m[0] = np.cross(Ti[:3, :3] @ p_c + Ti[:3, 3], u[0])
        r, J = plane_residuals(n, u, m, T)
        eps = 1e-6 * min(1.0, float(_distances(u, m, T).min()) / 0.1)  # steps small beside the lines' distance
        Jn = np.zeros_like(J)
        for j in range(6):
            xi = np.zeros(6)
            xi[j] = eps
            rp, _ = plane_residuals(n, u, m, se3_exp(xi) @ T)
            rm, _ = plane_residuals(n, u, m, se3_exp(-xi) @ T)
            Jn[:, :, j] = (rp - rm) / (2 * eps)
        worst = max(worst, float(np.max(np.abs(J - Jn)) / max(float(np.max(np.abs(J))), 1e-12)))
    assert worst < 1e-6, worst


# --- known answers ---------------------------------------------------------------------------------
@pytest.mark.parametrize("name", ["arm-eye-in-hand", "arm-eye-to-hand"])
def test_exact_normals_give_the_pose_from_starts_within_the_basin(name):
    """The scenarios' 4 lines seen from 100 random poses (1-2 m away), normals of random sign:
    starts off by up to 30 deg and 30 % of the distance reach the pose to 1e-9."""
    task, u, m = _scenario_lines(name)
    rng = np.random.default_rng(1)
    for _ in range(100):
        T = task.T_c_o_star @ se3_exp(np.concatenate([rng.uniform(-0.3, 0.3, 3), rng.uniform(-0.4, 0.4, 3)]))
        n = _normals(u, m, T, rng)
        dist = float(np.mean(_distances(u, m, T)))
        axis = rng.normal(size=3)
        dt = rng.normal(size=3)
        start = pose(so3_exp(axis / np.linalg.norm(axis) * np.radians(rng.uniform(0, 30))) @ T[:3, :3],
                     T[:3, 3] + dt / np.linalg.norm(dt) * rng.uniform(0, 0.3) * dist)
        p = pose_from_normals(n, u, m, start)
        np.testing.assert_allclose(p.T_c_o, T, rtol=0, atol=1e-9)
        assert p.rms_rad < 1e-12


def test_random_line_sets_exact_and_sign_blind():
    """Random sets of 3 to 8 lines: the pose to 1e-9 from a 10 deg / 10 % start; flipping the
    signs of the measured normals changes nothing."""
    rng = np.random.default_rng(2)
    for k in [3, 4, 5, 8] * 25:
        u, m = _random_lines(rng, k)
        T = pose(so3_exp(rng.normal(size=3)), np.array([0, 0, 2.0]) + rng.normal(size=3) * 0.3)
        n = _normals(u, m, T)
        start = se3_exp(np.concatenate([rng.uniform(-0.1, 0.1, 3), np.radians(rng.uniform(-5, 5, 3))])) @ T
        a = pose_from_normals(n, u, m, start)
        b = pose_from_normals(-n, u, m, start)
        np.testing.assert_allclose(a.T_c_o, T, rtol=0, atol=1e-9)
        np.testing.assert_allclose(b.T_c_o, a.T_c_o, rtol=0, atol=1e-12)


@pytest.mark.parametrize("name", ["arm-eye-in-hand", "arm-eye-to-hand"])
def test_noisy_normals_give_an_error_of_the_order_of_sigma(name):
    """Normals with isotropic angular noise sigma: the rotation error's rms is of the order of
    sigma (between 0.3 and 10 sigma) and scales with it (x10 sigma -> x5..x20 error)."""
    task, u, m = _scenario_lines(name)
    T = task.T_c_o_star
    n0 = _normals(u, m, T)
    rng = np.random.default_rng(3)
    rms = {}
    for sigma in (1e-4, 1e-3):
        errs_t, errs_r = [], []
        for _ in range(100):
            n = n0 + rng.normal(size=n0.shape) * sigma
            n /= np.linalg.norm(n, axis=1, keepdims=True)
            p = pose_from_normals(n, u, m, T)
            assert p.rms_rad < 10 * sigma
            te, re = _pose_distance(p.T_c_o, T)
            errs_t.append(te)
            errs_r.append(re)
        rms[sigma] = (np.sqrt(np.mean(np.square(errs_t))), np.sqrt(np.mean(np.square(errs_r))))
        assert 0.3 * sigma < rms[sigma][1] < 10 * sigma, (sigma, rms[sigma])
        assert rms[sigma][0] < 10 * sigma * float(np.linalg.norm(T[:3, 3]) + 1.0)
    for i in range(2):
        assert 5 < rms[1e-3][i] / rms[1e-4][i] < 20, rms


def test_pose_matches_opencv_pnp_on_the_square_corners():
    """An independent reference: OpenCV's solvePnP (a perspective camera looking at the target,
    the corners as points) and our pose from the square's four edges agree to 1e-6."""
    cv2 = pytest.importorskip("cv2")
    task, u, m = _scenario_lines("arm-eye-to-hand")
    marks = np.array(task.scenario.marks_m, float)
    rng = np.random.default_rng(4)
    for _ in range(20):
        T = task.T_c_o_star @ se3_exp(np.concatenate([rng.uniform(-0.2, 0.2, 3), rng.uniform(-0.3, 0.3, 3)]))
        # a virtual perspective camera v at the camera centre, its axis towards the target centre
        z = T[:3, 3] / np.linalg.norm(T[:3, 3])
        x = np.cross([0.0, 1.0, 0.0], z)
        x /= np.linalg.norm(x)
        R_v_c = np.stack([x, np.cross(z, x), z])
        X_v = (marks @ T[:3, :3].T + T[:3, 3]) @ R_v_c.T
        img = (X_v[:, :2] / X_v[:, 2:]).astype(np.float64)
        ok, rvec, tvec = cv2.solvePnP(marks, img, np.eye(3), None, flags=cv2.SOLVEPNP_IPPE)
        assert ok
        rvec, tvec = cv2.solvePnPRefineLM(marks, img, np.eye(3), None, rvec, tvec,
                                          (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 100, 1e-15))
        R_v_o, _ = cv2.Rodrigues(rvec)
        T_cv = pose(R_v_c.T @ R_v_o, R_v_c.T @ tvec.reshape(3))
        ours = pose_from_normals_search(_normals(u, m, T, rng), u, m, task.T_c_o_star)
        np.testing.assert_allclose(ours.T_c_o, T_cv, rtol=0, atol=1e-6)


# --- the search and the planar twin ----------------------------------------------------------------
def test_search_finds_the_eye_to_hand_initial_pose_from_the_desired_one():
    """arm-eye-to-hand's initial pose (the target turned 100 deg, moved 1 m) is outside the local
    basin around the desired pose (from there the solver lands on its planar twin); the search from
    the desired pose finds it (the twin is farther from the guess)."""
    task, u, m = _scenario_lines("arm-eye-to-hand")
    T0 = pose_inverse(task.T_w_c0) @ task.T_w_o0
    n = _normals(u, m, T0)
    try:  # local from the desired pose: not the pose (a wrong minimum, the planar twin, or no convergence)
        local = pose_from_normals(n, u, m, task.T_c_o_star)
        assert np.max(np.abs(local.T_c_o - T0)) > 0.1
    except NoPoseError:
        pass
    p = pose_from_normals_search(n, u, m, task.T_c_o_star)
    np.testing.assert_allclose(p.T_c_o, T0, rtol=0, atol=1e-9)


def test_planar_target_has_a_twin_with_the_same_planes():
    """The square's lines: the twin (point reflection through the centre, then across the target
    plane) fits the same planes exactly; the search keeps the one nearer its guess."""
    task, u, m = _scenario_lines("arm-eye-to-hand")
    plane = target_plane(u, m)
    assert plane is not None
    np.testing.assert_allclose(np.abs(plane[0]), [0, 0, 1], atol=1e-12)
    T = task.T_c_o_star
    twin = planar_twin(T, *plane)
    assert np.linalg.norm(twin[:3, 3] - T[:3, 3]) > 1.0
    n = _normals(u, m, T)
    r, _ = plane_residuals(n, u, m, twin)
    assert np.max(np.abs(r)) < 1e-12
    np.testing.assert_allclose(pose_from_normals_search(n, u, m, se3_exp(np.full(6, 0.02)) @ twin).T_c_o, twin,
                               atol=1e-9)
    np.testing.assert_allclose(pose_from_normals_search(n, u, m, se3_exp(np.full(6, 0.02)) @ T).T_c_o, T, atol=1e-9)
    _, ue, me = _scenario_lines("arm-eye-in-hand")
    assert target_plane(ue, me) is None  # eye-in-hand's lines are not coplanar: no twin


def test_tracker_follows_a_run_and_searches_once():
    """Along a smooth trajectory the tracker starts each estimate from the previous one: one search
    (the first estimate), every pose exact."""
    task, u, m = _scenario_lines("arm-eye-to-hand")
    T0 = pose_inverse(task.T_w_c0) @ task.T_w_o0
    tracker = LinePoseTracker(task.lines_o, task.T_c_o_star)
    xi = np.array([0.01, -0.005, 0.004, 0.01, 0.02, -0.015])
    for i in range(40):
        T = se3_exp(i * xi) @ T0
        np.testing.assert_allclose(tracker.estimate(_normals(u, m, T)).T_c_o, T, rtol=0, atol=1e-9)
    assert tracker.searches == 1


# --- degenerate configurations ---------------------------------------------------------------------
def test_fewer_than_three_lines_give_no_pose():
    task, u, m = _scenario_lines("arm-eye-in-hand")
    n = _normals(u, m, task.T_c_o_star)
    with pytest.raises(NoPoseError, match="2 line.*at least 3"):
        pose_from_normals(n[:2], u[:2], m[:2], task.T_c_o_star)


def test_a_zero_or_non_finite_normal_gives_no_pose():
    task, u, m = _scenario_lines("arm-eye-in-hand")
    n = _normals(u, m, task.T_c_o_star)
    for bad in (0.0, np.nan):
        nb = n.copy()
        nb[2] = bad
        with pytest.raises(NoPoseError, match="line 2: no measured interpretation plane"):
            pose_from_normals(nb, u, m, task.T_c_o_star)


def test_parallel_lines_give_no_pose():
    """All lines parallel: the rotation about and translation along their direction are free."""
    rng = np.random.default_rng(5)
    u = np.tile([0.0, 0.0, 1.0], (4, 1))
    m = np.cross(rng.normal(size=(4, 3)), u)
    T = pose(np.eye(3), [0.0, 0.0, 2.0])
    with pytest.raises(NoPoseError, match="all lines are parallel"):
        pose_from_normals(_normals(u, m, T), u, m, T)


def test_concurrent_lines_give_rank_five_no_pose():
    """Four lines through one point: their planes all hold the ray to it, the translation along
    that ray is free (rank 5): no pose, even from the exact answer."""
    rng = np.random.default_rng(6)
    u = rng.normal(size=(4, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    X = np.array([0.2, -0.1, 0.3])
    m = np.cross(X, u)
    T = pose(so3_exp([0.1, 0.2, 0.3]), [0.1, 0.2, 2.0])
    with pytest.raises(NoPoseError, match="fix only 5 of the pose's 6"):
        pose_from_normals(_normals(u, m, T), u, m, T)


def test_a_line_through_the_camera_centre_gives_no_pose():
    """At a pose where a model line passes through the camera centre (m_c = 0) the plane is
    undefined: the residual refuses it, and so does the solver started there."""
    task, u, m = _scenario_lines("arm-eye-in-hand")
    T = task.T_c_o_star
    P0 = np.cross(u[0], m[0])  # a point of line 0 (target frame)
    T_through = pose(T[:3, :3], -(T[:3, :3] @ P0))  # the camera centre on line 0
    with pytest.raises(NoPoseError, match="line 0 passes through the camera centre"):
        plane_residuals(_normals(u, m, T), u, m, T_through)
    with pytest.raises(NoPoseError, match="camera centre"):
        pose_from_normals(_normals(u, m, T), u, m, T_through)
    assert MIN_MOMENT_M > 0


def test_no_convergence_is_reported():
    """An iteration budget too small for a far start: PoseNotConverged; normals that fit no pose
    (random): the search says no start fits."""
    task, u, m = _scenario_lines("arm-eye-in-hand")
    T = task.T_c_o_star
    n = _normals(u, m, T)
    far = se3_exp(np.array([0.3, 0.2, -0.1, 0.4, -0.3, 0.2])) @ T
    with pytest.raises(PoseNotConverged, match="not converged in 2 iterations"):
        pose_from_normals(n, u, m, far, max_iterations=2)
    rng = np.random.default_rng(7)
    bad = rng.normal(size=(4, 3))
    with pytest.raises(PoseNotConverged, match="no start of 16 fits the planes"):
        pose_from_normals_search(bad / np.linalg.norm(bad, axis=1, keepdims=True), u, m, T, accept_rms_rad=1e-3,
                                 count=16)


def test_shapes_are_checked():
    with pytest.raises(ValueError, match=r"n_c \(4, 2\)"):
        pose_from_normals(np.ones((4, 2)), np.ones((4, 3)), np.ones((4, 3)), np.eye(4))
    _ = PluckerLine  # the model lines come from PluckerLine (u, moment) in the controller


def test_tracker_keeps_a_systematic_misfit_and_searches_after_a_jump():
    """A calibration error leaves a systematic misfit (here each normal turned by 0.1 rad: rms
    above the search's 0.02, below the tracking 0.1): the tracker keeps following without a search.
    A jump to a far pose (the local solution misfits, or does not converge) sends it to the search,
    which finds the new pose."""
    task, u, m = _scenario_lines("arm-eye-in-hand")
    T = task.T_c_o_star
    tracker = LinePoseTracker(task.lines_o, T)
    tracker.estimate(_normals(u, m, T))
    n = _normals(u, m, T)
    axis = np.cross(n, [[0.3, 0.5, 0.8]])
    n_bias = (so3_exp(0.1 * axis / np.linalg.norm(axis, axis=1, keepdims=True)) @ n[:, :, None])[:, :, 0]
    p = tracker.estimate(n_bias)
    assert 0.02 < p.rms_rad < 0.1 and tracker.searches == 1
    with pytest.raises(PoseNotConverged):  # the search alone refuses that misfit
        pose_from_normals_search(n_bias, u, m, T)
    far = se3_exp(np.array([0.0, 0.0, 0.0, 2.5, 0.0, 0.0])) @ T  # locally: a minimum misfitting by 0.17 rad
    got = tracker.estimate(_normals(u, m, far))
    assert tracker.searches == 2
    np.testing.assert_allclose(got.T_c_o, far, rtol=0, atol=1e-9)
