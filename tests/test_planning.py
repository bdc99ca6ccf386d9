"""The planned reference (catavs/planning.py): the pose path, its projection into normals by the
modelled lines, the derivative, the degenerate branches."""

from __future__ import annotations

import numpy as np
import pytest

from catavs.errors import ShapeError
from catavs.geometry import pose, se3_exp, so3_exp
from catavs.planning import (
    MIN_PATH_CLEARANCE_M,
    QUINTIC_PEAK_RATE,
    detour_offsets,
    lines_in_camera,
    path_clearance_m,
    plan_duration_s,
    pose_path,
    quintic_time_law,
    reference_normals,
    start_mismatch,
)


def _unit(v):
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _cases(R=400, k=4, seed=0):
    """Random initial poses (rotations up to pi) and random lines (goal frame, h in [0.2, 2.2] m)."""
    rng = np.random.default_rng(seed)
    axis = _unit(rng.normal(size=(R, 3)))
    angle = rng.uniform(0.0, np.pi, R)
    T0 = pose(so3_exp(angle[:, None] * axis), rng.uniform(-2, 2, (R, 3)))
    u = _unit(rng.normal(size=(R, k, 3)))
    d = _unit(np.cross(u, rng.normal(size=(R, k, 3))))  # closest point direction, orthogonal to u
    P = rng.uniform(0.2, 2.2, (R, k))[..., None] * d
    return T0, u, np.cross(P, u), rng


def test_quintic_time_law_ends_and_rate():
    D = np.array([2.0, 5.0, 0.0])
    s0, r0 = quintic_time_law(np.zeros(3), D)
    s1, r1 = quintic_time_law(np.array([2.0, 5.0, 3.0]), D)
    np.testing.assert_array_equal(s0[:2], 0.0)
    np.testing.assert_array_equal(s1, 1.0)
    np.testing.assert_array_equal(r0, 0.0)
    np.testing.assert_array_equal(r1, 0.0)
    assert s0[2] == 1.0 and r0[2] == 0.0  # D = 0: a zero-length path is at its end at once
    t = np.linspace(0.0, 5.0, 201)
    s, r = quintic_time_law(t, 5.0)
    eps = 1e-6
    fd = (quintic_time_law(t + eps, 5.0)[0] - quintic_time_law(t - eps, 5.0)[0]) / (2 * eps)
    np.testing.assert_allclose(r[1:-1], fd[1:-1], atol=1e-8)
    assert np.all(np.diff(s) >= 0)
    assert np.isclose(r.max(), QUINTIC_PEAK_RATE / 5.0, rtol=1e-6)


def test_duration_respects_the_speed_limits_and_zero_length_branch():
    T0, _, _, _ = _cases(200)
    D = plan_duration_s(T0, 0.5, 1.0, 0.5)
    t = np.linspace(0.0, 1.0, 101)[:, None] * D
    peak_v = peak_w = 0.0
    for tt in t:
        s, r = quintic_time_law(tt, D)
        _, tw = pose_path(T0, s, r)
        peak_v = max(peak_v, np.linalg.norm(tw[:, :3], axis=1).max())
        peak_w = max(peak_w, np.linalg.norm(tw[:, 3:], axis=1).max())
    assert peak_v <= 0.25 + 1e-9 and peak_w <= 0.5 + 1e-9
    assert peak_v > 0.24 or peak_w > 0.49  # the bound is reached: D is not longer than needed
    I = np.broadcast_to(np.eye(4), (3, 4, 4)).copy()
    np.testing.assert_array_equal(plan_duration_s(I, 0.5, 1.0), 0.0)


def test_pose_path_ends_and_twist_integrates_to_the_path():
    T0, _, _, _ = _cases(300)
    R = T0.shape[0]
    Ta, _ = pose_path(T0, np.zeros(R), np.zeros(R))
    Tb, _ = pose_path(T0, np.ones(R), np.zeros(R))
    np.testing.assert_allclose(Ta, T0, atol=1e-12)
    np.testing.assert_allclose(Tb, np.broadcast_to(np.eye(4), Tb.shape), atol=1e-12)
    rng = np.random.default_rng(1)
    s, rate, dt = rng.uniform(0, 1, R), rng.uniform(0.1, 1.0, R), 1e-6
    T, tw = pose_path(T0, s, rate)
    T1, _ = pose_path(T0, s + rate * dt, rate)
    T_pred = T @ se3_exp(dt * tw)
    np.testing.assert_allclose(T1, T_pred, atol=1e-10)


def test_path_from_a_pose_to_itself_is_the_taught_reference():
    _, u, m, _ = _cases(50)
    I = np.broadcast_to(np.eye(4), (50, 4, 4)).copy()
    D = plan_duration_s(I, 0.5, 1.0)
    n_goal, _, _ = lines_in_camera(I, u, m)
    for t in (0.0, 1.0, 100.0):
        n, n_dot, _, h, tw = reference_normals(I, u, m, t, D)
        np.testing.assert_allclose(n, n_goal, atol=1e-15)
        np.testing.assert_array_equal(n_dot, 0.0)
        np.testing.assert_array_equal(tw, 0.0)
        np.testing.assert_allclose(h, np.linalg.norm(m, axis=-1), rtol=1e-14)


def test_reference_equals_the_models_normals_along_the_path_and_ends_at_s_star():
    T0, u, m, rng = _cases(300)
    D = plan_duration_s(T0, 0.5, 1.0)
    t = rng.uniform(0, 1, D.size) * D
    n, _, u_c, h, _ = reference_normals(T0, u, m, t, D)
    s, r = quintic_time_law(t, D)
    T, _ = pose_path(T0, s, r)
    Rm, c = T[:, :3, :3], T[:, None, :3, 3]
    m_c = np.einsum("rji,rkj->rki", Rm, m - np.cross(c, u))  # moment transformation, by hand
    np.testing.assert_allclose(n, m_c / np.linalg.norm(m_c, axis=-1, keepdims=True), atol=1e-12)
    np.testing.assert_allclose(h, np.linalg.norm(m_c, axis=-1), atol=1e-12)
    np.testing.assert_allclose(np.einsum("rki,rki->rk", n, u_c), 0.0, atol=1e-12)
    # with a start mismatch: starts at the measured normal, ends exactly at the model's goal normal
    n_model0, _, _ = lines_in_camera(T0, u, m)
    n_meas0 = _unit(n_model0 + 0.2 * rng.normal(size=n_model0.shape))
    d = start_mismatch(n_meas0, n_model0)
    same = np.einsum("rki,rki->rk", n_meas0, n_model0) > 0
    n_start = reference_normals(T0, u, m, 0.0, D, d)[0]
    np.testing.assert_allclose(n_start[same], n_meas0[same], atol=1e-12)
    np.testing.assert_allclose(n_start[~same], n_model0[~same], atol=1e-12)
    n_end, n_dot_end, _, _, _ = reference_normals(T0, u, m, D, D, d)
    s_star = m / np.linalg.norm(m, axis=-1, keepdims=True)
    np.testing.assert_array_equal(n_end, s_star)
    np.testing.assert_array_equal(n_dot_end, 0.0)


@pytest.mark.parametrize("blend,detour", [(False, False), (True, False), (True, True)])
def test_reference_derivative_against_finite_differences(blend, detour):
    """dn*/dt (eq. (12) along the planned twist, plus the blend's term) against central
    differences in time on 4000 lines, paths passing within 1 cm of a line included."""
    T0, u, m, rng = _cases(1000)
    # a quarter of the paths aimed at a point 1-10 mm from line 0 (halfway along the path)
    q = slice(0, 250)
    P0 = np.cross(u[q, 0], m[q, 0])  # closest point of line 0 to the goal (|u| = 1)
    off = _unit(np.cross(u[q, 0], rng.normal(size=(250, 3)))) * rng.uniform(1e-3, 1e-2, (250, 1))
    T0[q, :3, 3] = 2.0 * (P0 + off)
    w = detour_offsets(T0, u, m, 0.3) if detour else None
    if detour:
        assert np.count_nonzero(np.linalg.norm(w, axis=1) > 0) > 250
        q = slice(0, 0)  # the detour moves the near passes away
    D = plan_duration_s(T0, 0.5, 1.0, offset_m=w)
    d = None
    if blend:
        n_model0, _, _ = lines_in_camera(T0, u, m)
        d = start_mismatch(_unit(n_model0 + 0.3 * rng.normal(size=n_model0.shape)), n_model0)
    t = rng.uniform(0.05, 0.95, D.size) * D
    t[q] = 0.5 * D[q] * (1.0 + rng.uniform(-0.02, 0.02, q.stop - q.start))  # near the closest approach
    _, n_dot, _, h_t, _ = reference_normals(T0, u, m, t, D, d, w)
    # Richardson-extrapolated central differences (the normal turns as 1 / h near the line)
    def cd(eps):
        up, down = reference_normals(T0, u, m, t + eps, D, d, w)[0], reference_normals(T0, u, m, t - eps, D, d, w)[0]
        return (up - down) / (2 * eps)[:, None, None]
    eps = 1e-3 * np.minimum(D, 1.0) * np.minimum(1.0, h_t.min(axis=1))  # the step scaled by h*(t)
    fd = (4.0 * cd(eps / 2) - cd(eps)) / 3.0
    scale = np.maximum(np.linalg.norm(n_dot, axis=-1), 1e-3)
    rel = np.linalg.norm(fd - n_dot, axis=-1) / scale
    assert np.max(rel) < 1e-6, np.max(rel)
    if not detour:
        assert np.max(np.linalg.norm(n_dot[q, 0], axis=-1)) > 10.0  # the near passes are there


def test_path_through_a_line_is_finite():
    """Degenerate branch: the planned path passes exactly through a line (h* = 0 at sigma = 1/2):
    that line's reference and derivative are 0 there (no NaN, no division by 0)."""
    _, u, m, _ = _cases(20, k=2)
    P0 = np.cross(u[:, 0], m[:, 0])
    T0 = pose(np.broadcast_to(np.eye(3), (20, 3, 3)), 2.0 * P0)
    D = plan_duration_s(T0, 0.5, 1.0)
    np.testing.assert_allclose(path_clearance_m(T0, u, m)[:, 0], 0.0, atol=1e-12)
    n, n_dot, _, h, _ = reference_normals(T0, u, m, 0.5 * D, D)
    assert np.all(np.isfinite(n)) and np.all(np.isfinite(n_dot))
    through = h[:, 0] <= 0
    np.testing.assert_array_equal(n[through, 0], 0.0)
    np.testing.assert_array_equal(n_dot[through, 0], 0.0)
    np.testing.assert_allclose(h[:, 0], 0.0, atol=1e-12)


def test_path_clearance_against_sampling():
    T0, u, m, _ = _cases(300)
    cl = path_clearance_m(T0, u, m)
    sig = np.linspace(0.0, 1.0, 20001)
    c = (1.0 - sig)[:, None, None] * T0[None, :, :3, 3]  # (S, R, 3)
    hs = np.linalg.norm(m[None] - np.cross(c[:, :, None, :], u[None]), axis=-1)  # (S, R, k)
    # the sampled minimum is above the exact one by at most (|b| dsigma)^2 / (2 cl) (the distance is
    # sqrt(cl^2 + |b|^2 (sigma - sigma*)^2) near its minimum, |b| = |c0 x u|)
    b = np.linalg.norm(np.cross(T0[:, None, :3, 3], u), axis=-1)
    gap = hs.min(axis=0) - cl
    assert np.all(gap >= -1e-12)
    assert np.all(gap <= (b * sig[1]) ** 2 / (2 * cl) + 1e-12)
    I = np.broadcast_to(np.eye(4), (300, 4, 4)).copy()  # zero-length path: the goal's distance
    np.testing.assert_allclose(path_clearance_m(I, u, m), np.linalg.norm(m, axis=-1), rtol=1e-14)


def test_start_mismatch_opposite_side_and_shapes():
    n_model = np.array([[[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]])
    n_meas = np.array([[[0.0, 0.6, 0.8], [-1.0, 0.0, 0.0], [1.0, 0.0, 0.0]]])  # ok; opposite; 90 deg
    d = start_mismatch(n_meas, n_model)
    np.testing.assert_allclose(d[0, 0], n_meas[0, 0] - n_model[0, 0])
    np.testing.assert_array_equal(d[0, 1:], 0.0)
    with pytest.raises(ShapeError):
        pose_path(np.eye(4), np.zeros(1), np.zeros(1))
    with pytest.raises(ShapeError):
        plan_duration_s(np.eye(4), 0.5, 1.0)


def test_detour_bends_near_paths_around_the_line_and_leaves_the_others():
    T0, u, m, rng = _cases(400, k=1)
    P0 = np.cross(u[:, 0], m[:, 0])
    q = slice(0, 200)  # half the paths aimed 0-5 cm from the line, a tenth of those exactly through it
    off = _unit(np.cross(u[q, 0], rng.normal(size=(200, 3)))) * rng.uniform(0.0, 0.05, (200, 1))
    off[:20] = 0.0
    T0[q, :3, 3] = 2.0 * (P0[q] + off)
    margin = 0.3
    cl = path_clearance_m(T0, u, m)[:, 0]
    w = detour_offsets(T0, u, m, margin)
    sig = np.linspace(0.0, 1.0, 4001)
    c = (1.0 - sig)[:, None, None] * T0[None, :, :3, 3] + (4 * sig * (1 - sig))[:, None, None] * w[None]
    bent = np.linalg.norm(m[None, :, 0] - np.cross(c, u[None, :, 0]), axis=-1).min(axis=0)
    far = cl >= margin
    np.testing.assert_array_equal(w[far], 0.0)
    # the near paths (through the line included) now pass clear (the bump's shape moves the closest
    # approach, so not every one reaches the margin)
    assert np.all(bent[q] > 2 * MIN_PATH_CLEARANCE_M) and np.median(bent[q]) > 0.9 * margin
    assert np.all(bent[q] > cl[q])
    assert np.all(np.isfinite(w))
    # the detour does not change the ends: the path still starts at T0 and ends at the goal
    R = T0.shape[0]
    Ta, _ = pose_path(T0, np.zeros(R), np.zeros(R), w)
    Tb, _ = pose_path(T0, np.ones(R), np.zeros(R), w)
    np.testing.assert_allclose(Ta, T0, atol=1e-12)
    np.testing.assert_array_equal(Tb, np.broadcast_to(np.eye(4), Tb.shape))
    # a closest approach at an end of the path (the camera starts on the line): no bump there
    T1 = pose(np.broadcast_to(np.eye(3), (5, 3, 3)), P0[:5])
    np.testing.assert_array_equal(detour_offsets(T1, u[:5], m[:5], margin), 0.0)
