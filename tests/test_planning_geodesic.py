"""The planned reference's geodesic start blend (catavs.planning.start_rotation, reference_normals'
``rotation``): the reference starts at the measured normal as the run orients it, whatever its
angle to the model's, and ends at the model's; issue #14's antipodal flaw."""

from __future__ import annotations

import numpy as np
import pytest
from test_planning import _cases, _unit  # the same random poses and lines

from catavs.geometry import pose, so3_exp
from catavs.planning import (
    PARALLEL_SINE,
    lines_in_camera,
    plan_duration_s,
    reference_normals,
    start_rotation,
)


def _measured(n_model, u_model, rng, kinds):
    """Measured normals at every angle to the model's: per line, by ``kinds`` (R, k) in
    {0: random up to 180 deg, 1: past 90 deg, 2: exactly antipodal, 3: equal, 4: 1e-11 rad off}."""
    R, k = kinds.shape
    axis = _unit(np.cross(n_model, rng.normal(size=(R, k, 3))))
    ang = np.where(kinds == 1, rng.uniform(np.pi / 2, np.pi * 0.999, (R, k)), rng.uniform(0.0, np.pi * 0.999, (R, k)))
    ang = np.where(kinds == 4, 1e-11, ang)
    n = np.einsum("rkij,rkj->rki", so3_exp(ang[..., None] * axis), n_model)
    n = np.where((kinds == 2)[..., None], -n_model, n)
    return np.where((kinds == 3)[..., None], n_model, n)


def test_start_rotation_takes_the_model_normal_onto_the_measured_one_at_every_angle():
    T0, u, m, rng = _cases(1000)
    n_model, u_model, _ = lines_in_camera(T0, u, m)
    kinds = rng.integers(0, 5, n_model.shape[:2])
    n_meas = _measured(n_model, u_model, rng, kinds)
    r = start_rotation(n_meas, n_model, u_model)
    assert np.all(np.isfinite(r))
    turned = np.einsum("rkij,rkj->rki", so3_exp(r), n_model)
    np.testing.assert_allclose(turned, n_meas, atol=1e-12)
    # the shortest rotation: its angle is the angle between the two, its axis orthogonal to both
    ang = np.arccos(np.clip(np.einsum("rki,rki->rk", n_meas, n_model), -1.0, 1.0))
    np.testing.assert_allclose(np.linalg.norm(r, axis=-1), ang, atol=1e-7)
    np.testing.assert_allclose(np.einsum("rki,rki->rk", r, n_model), 0.0, atol=1e-12)
    assert np.count_nonzero(kinds == 1) > 500 and np.count_nonzero(kinds == 2) > 500


def test_start_rotation_degenerate_branches():
    """Equal normals: r0 = 0; 1e-11 rad apart: the small-angle limit n* x n; antipodal: the half
    turn about the line direction made orthogonal to n* (n_ref stays orthogonal to u); antipodal
    with u parallel to n* (no such direction): a half turn about another axis orthogonal to n*."""
    n_model = np.array([[[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.6, 0.0, 0.8]]])
    u_model = np.array([[[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]])
    e = 1e-11
    n_meas = np.array([[[0.0, 0.0, 1.0], [0.0, -1.0, 0.0], [-1.0, 0.0, 0.0], [0.6 - 0.8 * e, 0.0, 0.8 + 0.6 * e]]])
    n_meas[0, 3] /= np.linalg.norm(n_meas[0, 3])
    r = start_rotation(n_meas, n_model, u_model)
    np.testing.assert_array_equal(r[0, 0], 0.0)  # equal
    np.testing.assert_allclose(r[0, 1], [0.0, 0.0, np.pi], atol=1e-15)  # antipodal: about u
    assert np.isclose(np.linalg.norm(r[0, 2]), np.pi) and abs(r[0, 2] @ n_model[0, 2]) < 1e-15  # u || n*
    assert np.linalg.norm(r[0, 3]) < PARALLEL_SINE  # nearly equal: the limit, no 0 / 0
    np.testing.assert_allclose(r[0, 3], np.cross(n_model[0, 3], n_meas[0, 3]), atol=1e-20)
    turned = np.einsum("rkij,rkj->rki", so3_exp(r), n_model)
    np.testing.assert_allclose(turned, n_meas, atol=1e-12)


def test_geodesic_reference_starts_at_the_measurement_and_ends_at_the_model():
    T0, u, m, rng = _cases(500)
    D = plan_duration_s(T0, 0.5, 1.0)
    n_model, u_model, _ = lines_in_camera(T0, u, m)
    kinds = rng.integers(0, 5, n_model.shape[:2])
    n_meas = _measured(n_model, u_model, rng, kinds)
    r = start_rotation(n_meas, n_model, u_model)
    n0 = reference_normals(T0, u, m, 0.0, D, rotation=r)[0]
    np.testing.assert_allclose(n0, n_meas, atol=1e-12)  # every line, past 90 degrees and antipodal included
    n_end, n_dot_end, _, _, _ = reference_normals(T0, u, m, D, D, rotation=r)
    np.testing.assert_array_equal(n_end, m / np.linalg.norm(m, axis=-1, keepdims=True))
    np.testing.assert_array_equal(n_dot_end, 0.0)
    t = rng.uniform(0, 1, D.size) * D
    n_mid = reference_normals(T0, u, m, t, D, rotation=r)[0]
    np.testing.assert_allclose(np.linalg.norm(n_mid, axis=-1), 1.0, atol=1e-12)
    with pytest.raises(ValueError, match="not both"):
        reference_normals(T0, u, m, 0.0, D, np.zeros_like(r), rotation=r)


@pytest.mark.parametrize("near", [False, True])
def test_geodesic_reference_derivative_against_finite_differences(near):
    """dn_ref/dt = Q dn*/dt - sigma' r0 x n_ref against Richardson-extrapolated central differences
    on 4000 lines, start angles up to 180 degrees (antipodal included); ``near``: a quarter of the
    paths passing 1-10 mm from a line (n* turns as 1 / h* there)."""
    T0, u, m, rng = _cases(1000, seed=3)
    q = slice(0, 250 if near else 0)
    if near:
        P0 = np.cross(u[q, 0], m[q, 0])
        off = _unit(np.cross(u[q, 0], rng.normal(size=(250, 3)))) * rng.uniform(1e-3, 1e-2, (250, 1))
        T0[q, :3, 3] = 2.0 * (P0 + off)
    D = plan_duration_s(T0, 0.5, 1.0)
    n_model, u_model, _ = lines_in_camera(T0, u, m)
    r = start_rotation(_measured(n_model, u_model, rng, rng.integers(0, 5, n_model.shape[:2])), n_model, u_model)
    t = rng.uniform(0.05, 0.95, D.size) * D
    t[q] = 0.5 * D[q] * (1.0 + rng.uniform(-0.02, 0.02, q.stop - q.start))
    _, n_dot, _, h_t, _ = reference_normals(T0, u, m, t, D, rotation=r)

    def cd(eps):
        up = reference_normals(T0, u, m, t + eps, D, rotation=r)[0]
        down = reference_normals(T0, u, m, t - eps, D, rotation=r)[0]
        return (up - down) / (2 * eps)[:, None, None]
    eps = 1e-3 * np.minimum(D, 1.0) * np.minimum(1.0, h_t.min(axis=1))
    fd = (4.0 * cd(eps / 2) - cd(eps)) / 3.0
    rel = np.linalg.norm(fd - n_dot, axis=-1) / np.maximum(np.linalg.norm(n_dot, axis=-1), 1e-3)
    assert np.max(rel) < 1e-6, np.max(rel)
    if near:
        assert np.max(np.linalg.norm(n_dot[q, 0], axis=-1)) > 10.0


def test_geodesic_reference_through_a_line_is_finite():
    """Degenerate branch: the path passes exactly through a line (h* = 0 at sigma = 1/2): that
    line's reference and derivative are 0 there with the geodesic blend too."""
    _, u, m, rng = _cases(20, k=2)
    P0 = np.cross(u[:, 0], m[:, 0])
    T0 = pose(np.broadcast_to(np.eye(3), (20, 3, 3)), 2.0 * P0)
    D = plan_duration_s(T0, 0.5, 1.0)
    n_model, u_model, _ = lines_in_camera(T0, u, m)
    r = start_rotation(-n_model, n_model, u_model)  # antipodal starts
    n, n_dot, _, h, _ = reference_normals(T0, u, m, 0.5 * D, D, rotation=r)
    assert np.all(np.isfinite(n)) and np.all(np.isfinite(n_dot))
    through = h[:, 0] <= 0
    np.testing.assert_array_equal(n[through, 0], 0.0)
    np.testing.assert_array_equal(n_dot[through, 0], 0.0)
