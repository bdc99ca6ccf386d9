"""Tests for catavs.camera: Table I, the unified projection model, lifting and visibility."""

from __future__ import annotations

import numpy as np
import pytest

from catavs.camera import CentralCamera, MirrorType, intrinsic_matrix, mirror_xi_phi
from catavs.errors import GeometryError, ShapeError

SEED = 7031


def _cameras() -> dict[str, CentralCamera]:
    """One camera per mirror type of Table I (xi = 1, two hyperbolic, elliptical, xi = 0)."""
    return {
        "parabolic": CentralCamera.from_mirror("parabolic", 80.0, 80.0, 300.0, 270.0, p=1.0),
        "hyperbolic-0.3": CentralCamera.from_generalized_focal(0.3, 250.0, 250.0, 320.0, 240.0),
        "hyperbolic-0.8": CentralCamera.from_generalized_focal(0.8, 200.0, 210.0, 310.0, 250.0),
        "hyperbolic-mirror": CentralCamera.from_mirror("hyperbolic", 400.0, 400.0, 320.0, 240.0, d=0.1, p=0.03),
        "elliptical": CentralCamera.from_mirror("elliptical", 400.0, 420.0, 320.0, 240.0, d=0.1, p=0.02),
        "planar": CentralCamera.from_mirror("planar", 500.0, 500.0, 320.0, 240.0),
        "perspective": CentralCamera.from_mirror("perspective", 500.0, 500.0, 320.0, 240.0),
    }


CAMERAS = _cameras()


def _unit(rng: np.random.Generator, n: int) -> np.ndarray:
    v = rng.normal(size=(n, 3))
    return v / np.linalg.norm(v, axis=1, keepdims=True)


# ------------------------------------------------------------------------------------ Table I
@pytest.mark.parametrize(
    ("mirror", "d", "p", "expected"),
    [
        ("parabolic", 0.0, 0.25, (1.0, 1.5)),
        ("parabolic", 7.0, 0.01, (1.0, 1.02)),
        ("hyperbolic", 0.3, 0.2, (0.6, (0.3 + 0.4) / 0.5)),  # sqrt(0.09 + 0.16) = 0.5
        ("elliptical", 0.3, 0.2, (0.6, (0.3 - 0.4) / 0.5)),
        ("hyperbolic", 1.0, 1.0, (1 / np.sqrt(5), 3 / np.sqrt(5))),
        ("elliptical", 1.0, 1.0, (1 / np.sqrt(5), -1 / np.sqrt(5))),
        ("planar", 0.0, 0.0, (0.0, 1.0)),
        ("perspective", 0.0, 0.0, (0.0, 1.0)),
        (MirrorType.PLANAR, 3.0, 2.0, (0.0, 1.0)),
    ],
)
def test_mirror_xi_phi_matches_table_I(mirror, d, p, expected):
    xi, phi = mirror_xi_phi(mirror, d, p)
    assert xi == pytest.approx(expected[0], abs=1e-15)
    assert phi == pytest.approx(expected[1], abs=1e-15)


def test_mirror_xi_phi_hyperbolic_and_elliptical_in_unit_interval():
    rng = np.random.default_rng(SEED)
    for d, p in rng.uniform(1e-3, 2.0, (200, 2)):
        for mirror in ("hyperbolic", "elliptical"):
            xi, phi = mirror_xi_phi(mirror, d, p)
            assert 0.0 < xi < 1.0
            r = np.sqrt(d**2 + 4 * p**2)
            assert xi == pytest.approx(d / r, rel=1e-14)
            sign = 1.0 if mirror == "hyperbolic" else -1.0
            assert phi - xi == pytest.approx(sign * 2 * p / r, rel=1e-12)
        # the two share xi and differ by the sign of p in phi
        xh, ph = mirror_xi_phi("hyperbolic", d, p)
        xe, pe = mirror_xi_phi("elliptical", d, p)
        assert xh == xe
        assert ph - xh == pytest.approx(-(pe - xe))


@pytest.mark.parametrize(
    ("mirror", "d", "p"),
    [
        ("parabolic", 0.0, 0.0),
        ("parabolic", 1.0, -0.1),
        ("hyperbolic", 0.0, 0.1),
        ("hyperbolic", -1.0, 0.1),
        ("hyperbolic", 1.0, 0.0),
        ("elliptical", 0.0, 0.1),
        ("elliptical", 1.0, -2.0),
    ],
)
def test_mirror_xi_phi_bad_parameters_raise(mirror, d, p):
    with pytest.raises(GeometryError):
        mirror_xi_phi(mirror, d, p)


@pytest.mark.parametrize(
    ("mirror", "d", "p"),
    [("parabolic", 0.0, np.nan), ("hyperbolic", np.nan, 0.1), ("elliptical", 0.1, np.inf)],
)
def test_mirror_xi_phi_non_finite_parameters_raise(mirror, d, p):
    with pytest.raises(GeometryError):
        mirror_xi_phi(mirror, d, p)


def test_from_mirror_rejects_non_finite_parameters():
    """Downstream, the camera constructor still refuses the NaN intrinsics."""
    with pytest.raises(GeometryError):
        CentralCamera.from_mirror("hyperbolic", 400.0, 400.0, 320.0, 240.0, d=np.nan, p=0.1)


def test_unknown_mirror_type():
    with pytest.raises(ValueError):
        mirror_xi_phi("spherical", 1.0, 1.0)


def test_intrinsic_matrix_is_Kc_M():
    xi, phi = mirror_xi_phi("hyperbolic", 0.1, 0.03)
    K = intrinsic_matrix(xi, phi, 400.0, 410.0, 320.0, 240.0, alpha_uv=2.0)
    Kc = np.array([[400.0, 2.0, 320.0], [0.0, 410.0, 240.0], [0.0, 0.0, 1.0]])
    M = np.diag([phi - xi, xi - phi, 1.0])
    np.testing.assert_allclose(K, Kc @ M, atol=1e-12)
    cam = CentralCamera.from_mirror("hyperbolic", 400.0, 410.0, 320.0, 240.0, d=0.1, p=0.03)
    assert cam.xi == pytest.approx(xi)
    np.testing.assert_allclose(cam.K, intrinsic_matrix(xi, phi, 400.0, 410.0, 320.0, 240.0), atol=1e-12)


def test_from_generalized_focal_layout():
    cam = CentralCamera.from_generalized_focal(1.0, 161.0, 161.0, 300.0, 270.0)
    np.testing.assert_array_equal(cam.K, [[161.0, 0.0, 300.0], [0.0, -161.0, 270.0], [0.0, 0.0, 1.0]])
    np.testing.assert_allclose(cam.K_inv @ cam.K, np.eye(3), atol=1e-15)
    # the image v axis points opposite to the mirror's y axis
    uv, vis = cam.project(np.array([0.0, 1.0, 1.0]))
    assert vis and uv[1] < 270.0


@pytest.mark.parametrize("xi", [-0.1, np.nan, np.inf])
def test_camera_rejects_bad_xi(xi):
    with pytest.raises(GeometryError):
        CentralCamera(xi, np.eye(3))


def test_camera_accepts_calibrated_xi_above_one():
    """Unified-model calibrations (OpenCV omnidir, Kalibr omni) give xi > 1 for fisheye lenses and
    slightly above 1 for parabolic mirrors: the image folds back at cos(angle) = -1/xi."""
    cam = CentralCamera(1.5, np.array([[200.0, 0, 320], [0, -200.0, 240], [0, 0, 1]]))
    assert cam.cos_view_limit == pytest.approx(-1 / 1.5)
    X = np.array([[np.sin(a), 0.0, np.cos(a)] for a in np.radians([0, 60, 120, 130])])
    uv, vis = cam.project(X)
    assert vis.tolist() == [True, True, True, True]
    Xs, ok = cam.lift(uv)
    assert ok.all() and np.abs(Xs - X).max() < 1e-12


def test_camera_rejects_bad_K():
    with pytest.raises(GeometryError):
        CentralCamera(0.5, np.zeros((3, 3)))
    with pytest.raises(GeometryError):
        CentralCamera(0.5, np.full((3, 3), np.nan))
    with pytest.raises(ShapeError):
        CentralCamera(0.5, np.eye(2))


@pytest.mark.parametrize("entry", [(1, 0), (2, 2), (2, 0)])
def test_camera_K_not_upper_triangular_is_rejected_or_honoured(entry):
    base = CAMERAS["hyperbolic-0.8"]
    K = base.K.copy()
    K[entry] += 0.5 if entry == (2, 2) else (5.0 if entry == (1, 0) else 1e-3)
    try:
        cam = CentralCamera(base.xi, K)
    except GeometryError:
        return
    xy = np.array([[0.1, -0.2], [0.5, 0.3]])
    h = np.c_[xy, np.ones(2)] @ K.T
    np.testing.assert_allclose(cam.normalized_to_pixels(xy), h[:, :2] / h[:, 2:], atol=1e-9)


# ------------------------------------------------------------------------------------ projection
@pytest.mark.parametrize("name", sorted(CAMERAS))
def test_project_matches_eq_1(name):
    cam = CAMERAS[name]
    rng = np.random.default_rng(SEED)
    X = _unit(rng, 2000) * rng.uniform(0.1, 10.0, (2000, 1))
    uv, vis = cam.project(X)
    rho = np.linalg.norm(X, axis=1)
    denom = X[:, 2] + cam.xi * rho
    ok = vis & (denom > 1e-3)
    assert ok.sum() > 500
    xy1 = np.stack([X[:, 0] / denom, X[:, 1] / denom, np.ones(2000)], axis=1)[ok]
    expected = (xy1 @ cam.K.T)[:, :2]
    np.testing.assert_allclose(uv[ok], expected, rtol=1e-12, atol=1e-9)
    # visible exactly where the model can see the point: Z + xi rho > 0 (strictly in front)
    assert np.all(denom[vis] > 0)


@pytest.mark.parametrize("name", sorted(CAMERAS))
def test_project_is_scale_invariant(name):
    cam = CAMERAS[name]
    rng = np.random.default_rng(SEED + 1)
    X = _unit(rng, 1000)
    uv1, v1 = cam.project(X)
    uv2, v2 = cam.project(X * rng.uniform(0.01, 100.0, (1000, 1)))
    np.testing.assert_array_equal(v1, v2)
    np.testing.assert_allclose(uv1[v1], uv2[v2], rtol=1e-12, atol=1e-9)


@pytest.mark.parametrize("name", sorted(CAMERAS))
def test_project_then_lift_is_identity(name):
    """lift(project(X)) = X / |X| for every visible point, batched, every mirror type.

    Directions are drawn with cos(angle to +Z) > -xi + 0.05 (0.05 for xi = 0): there the model
    sees them; closer to the horizon cos = -xi the pixels run off to infinity.
    """
    cam = CAMERAS[name]
    rng = np.random.default_rng(SEED + 2)
    d = _unit(rng, 20000)
    d = d[d[:, 2] > -cam.xi + 0.05]
    X = d * rng.uniform(0.05, 50.0, (d.shape[0], 1))
    uv, vis = cam.project(X)
    assert vis.all()
    assert np.isfinite(uv).all()
    Xs, valid = cam.lift(uv)
    assert valid.all()
    np.testing.assert_allclose(np.linalg.norm(Xs, axis=1), 1.0, atol=1e-12)
    np.testing.assert_allclose(Xs, d, atol=1e-9)


@pytest.mark.parametrize("name", sorted(CAMERAS))
def test_lift_then_project_is_identity_on_pixels(name):
    cam = CAMERAS[name]
    rng = np.random.default_rng(SEED + 3)
    uv = rng.uniform([0.0, 0.0], [cam.width_px - 1, cam.height_px - 1], (5000, 2))
    Xs, valid = cam.lift(uv)
    assert valid.all()
    uv2, vis = cam.project(Xs)
    assert vis.all()
    np.testing.assert_allclose(uv2, uv, atol=1e-8)


@pytest.mark.parametrize("name", sorted(CAMERAS))
def test_points_the_model_cannot_see_are_nan(name):
    """Behind the viewpoint (Z + xi rho <= 0) and the centre itself: not visible, NaN pixels."""
    cam = CAMERAS[name]
    rng = np.random.default_rng(SEED + 4)
    d = _unit(rng, 20000)
    behind = d[d[:, 2] < -cam.xi - 1e-9] if cam.xi < 1 else np.array([[0.0, 0.0, -1.0], [0.0, 0.0, -2.0]])
    assert behind.shape[0] > 1
    with np.errstate(all="raise"):
        uv, vis = cam.project(behind * 3.0)
        assert not vis.any()
        assert np.isnan(uv).all()
        uv0, vis0 = cam.project(np.zeros((4, 3)))
    assert not vis0.any()
    assert np.isnan(uv0).all()
    # exactly on the horizon Z + xi rho = 0
    if cam.xi < 1:
        s = np.sqrt(1 - cam.xi**2)
        _, vis_h = cam.project(np.array([[s, 0.0, -cam.xi], [0.0, -s, -cam.xi]]))
        assert not vis_h.any()


def test_mixed_batch_visibility_and_shape():
    cam = CAMERAS["hyperbolic-0.8"]
    X = np.array([[[0.0, 0.0, 1.0], [0.0, 0.0, -1.0]], [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]]])
    uv, vis = cam.project(X)
    assert uv.shape == (2, 2, 2) and vis.shape == (2, 2)
    np.testing.assert_array_equal(vis, [[True, False], [False, True]])
    np.testing.assert_allclose(uv[0, 0], cam.K[:2, 2])
    with pytest.raises(ShapeError):
        cam.project(np.zeros((3, 2)))


@pytest.mark.parametrize("name", ["parabolic", "hyperbolic-0.8", "elliptical", "perspective"])
def test_max_view_angle_limits_project_and_lift(name):
    """Rays beyond the mirror rim are not visible; lifting their pixels is invalid (NaN)."""
    full = CAMERAS[name]
    limit_deg = 60.0 if full.xi == 0 else 100.0
    cam = CentralCamera(full.xi, full.K, full.width_px, full.height_px, np.radians(limit_deg))
    assert cam.cos_view_limit == pytest.approx(max(np.cos(np.radians(limit_deg)), -full.xi))
    rng = np.random.default_rng(SEED + 5)
    d = _unit(rng, 20000)
    angle = np.degrees(np.arccos(np.clip(d[:, 2], -1, 1)))
    inside = angle < limit_deg - 0.5
    outside = (angle > limit_deg + 0.5) & (d[:, 2] > -full.xi + 0.05)
    assert inside.sum() > 100 and outside.sum() > 100
    uv, vis = cam.project(d)
    assert vis[inside].all()
    assert not vis[outside].any()
    assert np.isnan(uv[outside]).all()
    # the same rays through the unlimited camera give finite pixels, which the rim camera rejects
    uv_full, vis_full = full.project(d[outside])
    assert vis_full.all()
    Xs, valid = cam.lift(uv_full)
    assert not valid.any()
    assert np.isnan(Xs).all()
    Xs_in, valid_in = cam.lift(uv[inside])
    assert valid_in.all()
    np.testing.assert_allclose(Xs_in, d[inside], atol=1e-9)


def test_lift_of_nan_pixels_is_invalid_without_warnings():
    cam = CAMERAS["hyperbolic-0.3"]
    with np.errstate(all="raise"):
        Xs, valid = cam.lift(np.array([[np.nan, 1.0], [np.nan, np.nan], [320.0, 240.0]]))
    np.testing.assert_array_equal(valid, [False, False, True])
    assert np.isnan(Xs[:2]).all()
    np.testing.assert_allclose(Xs[2], [0.0, 0.0, 1.0], atol=1e-15)


def test_principal_point_lifts_to_the_axis_for_every_mirror():
    for cam in CAMERAS.values():
        Xs, valid = cam.lift(cam.K[:2, 2])
        assert valid
        np.testing.assert_allclose(Xs, [0.0, 0.0, 1.0], atol=1e-15)


@pytest.mark.parametrize("name", sorted(CAMERAS))
def test_normalized_pixels_round_trip(name):
    cam = CAMERAS[name]
    rng = np.random.default_rng(SEED + 6)
    xy = rng.normal(size=(100, 2))
    uv = cam.normalized_to_pixels(xy)
    np.testing.assert_allclose(uv, (np.c_[xy, np.ones(100)] @ cam.K.T)[:, :2], atol=1e-10)
    np.testing.assert_allclose(cam.pixels_to_normalized(uv), xy, atol=1e-12)


def test_in_image_and_with_intrinsics():
    cam = CAMERAS["parabolic"]
    pts = np.array([[0.0, 0.0], [639.0, 479.0], [-0.1, 10.0], [10.0, 480.0], [np.nan, 5.0]])
    np.testing.assert_array_equal(cam.in_image(pts), [True, True, False, False, False])
    K2 = cam.K.copy()
    K2[0, 0] *= 1.1
    cam2 = cam.with_intrinsics(K2)
    assert cam2.xi == cam.xi and cam2.width_px == cam.width_px
    assert cam2.max_view_angle_rad == cam.max_view_angle_rad
    np.testing.assert_array_equal(cam2.K, K2)
    assert cam.with_intrinsics(K2, xi=0.5).xi == 0.5
