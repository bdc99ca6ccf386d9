"""Lens distortion in the unified camera model (catavs.camera): project, lift, Jacobians, and a
cross-check against OpenCV's own implementation (cv2.omnidir.projectPoints)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from catavs.camera import CentralCamera, UndistortionError
from catavs.image.fit import lift_jacobian
from catavs.scenario import CameraSpec

# (name, xi, gamma_u, gamma_v, u0, v0, skew, k1, k2, p1, p2, max view angle deg)
CAMERAS = [
    ("parabolic", 1.0, 161.0, 158.0, 320.0, 240.0, 0.4, -0.03, 0.002, 4e-4, -3e-4, 110.0),
    ("hyperbolic", 0.8, 230.0, 232.0, 318.0, 244.0, 0.0, -0.12, 0.02, -6e-4, 5e-4, 105.0),
    ("pinhole-radtan", 0.0, 420.0, 418.0, 321.0, 239.0, 0.2, -0.25, 0.08, 1e-3, -8e-4, 38.0),
]


def camera(case) -> CentralCamera:
    _, xi, gu, gv, u0, v0, s, k1, k2, p1, p2, fov = case
    return CentralCamera.from_generalized_focal(xi, gu, gv, u0, v0, 640, 480, fov, skew_px=s,
                                                k1=k1, k2=k2, p1=p1, p2=p2)


def directions(rng: np.random.Generator, max_angle_deg: float, n: int) -> np.ndarray:
    """Unit vectors (n, 3) spread over the cone of half-angle max_angle_deg about +Z."""
    cos_t = rng.uniform(np.cos(np.radians(max_angle_deg)), 1.0, n)
    phi = rng.uniform(0, 2 * np.pi, n)
    sin_t = np.sqrt(1 - cos_t**2)
    return np.stack([sin_t * np.cos(phi), sin_t * np.sin(phi), cos_t], axis=1)


@pytest.mark.parametrize("case", CAMERAS, ids=[c[0] for c in CAMERAS])
def test_lift_inverts_project_over_the_field_of_view(case):
    cam = camera(case)
    assert cam.has_distortion
    X = directions(np.random.default_rng(1), np.degrees(cam.max_view_angle_rad) - 1e-6, 20000)
    uv, vis = cam.project(X * np.random.default_rng(2).uniform(0.2, 5.0, (X.shape[0], 1)))
    assert vis.mean() > 0.999  # the whole field of view is within the invertible region
    Xs, ok = cam.lift(uv[vis], strict=True)
    assert ok.all()
    assert np.abs(Xs - X[vis]).max() < 1e-9


@pytest.mark.parametrize("case", CAMERAS, ids=[c[0] for c in CAMERAS])
def test_undistort_inverts_distort_to_1e_10_on_the_normalised_plane(case):
    cam = camera(case)
    rng = np.random.default_rng(3)
    r_fov = np.sin(cam.max_view_angle_rad) / (np.cos(cam.max_view_angle_rad) + cam.xi)
    xy = rng.uniform(-1, 1, (5000, 2)) * abs(r_fov) / np.sqrt(2)
    back, ok = cam.undistort(cam.distort(xy))
    assert ok.all() and np.abs(back - xy).max() < 1e-10


@pytest.mark.parametrize("case", CAMERAS, ids=[c[0] for c in CAMERAS])
def test_projection_matches_opencv_omnidir(case):
    """Someone else's implementation: OpenCV's omnidir model in its frame X_cv = (X, -Y, Z), with the
    calibration's own numbers (K with f_y > 0 and skew s, D = (k1, k2, p1, p2), xi)."""
    name, xi, gu, gv, u0, v0, s, k1, k2, p1, p2, fov = case
    cam = camera(case)
    rng = np.random.default_rng(4)
    X = directions(rng, fov - 1.0, 3000) * rng.uniform(0.5, 4.0, (3000, 1))
    ours, vis = cam.project(X)
    assert vis.all()
    K_cv = np.array([[gu, s, u0], [0.0, gv, v0], [0.0, 0.0, 1.0]])
    D_cv = np.array([[k1, k2, p1, p2]])
    X_cv = X * np.array([1.0, -1.0, 1.0])
    theirs, _ = cv2.omnidir.projectPoints(X_cv.reshape(1, -1, 3), np.zeros(3), np.zeros(3), K_cv, xi, D_cv)
    assert np.abs(theirs.reshape(-1, 2) - ours).max() < 1e-8


def test_distortion_jacobian_matches_finite_differences():
    rng = np.random.default_rng(5)
    for case in CAMERAS:
        cam = camera(case)
        xy = rng.uniform(-0.8, 0.8, (500, 2))
        xy[:3] = [[0.0, 0.0], [1e-9, 0.0], [0.0, -0.5]]  # the centre, near it, an axis
        J = cam.distortion_jacobian(xy)
        h = 1e-6
        for j in range(2):
            e = np.zeros(2)
            e[j] = h
            fd = (cam.distort(xy + e) - cam.distort(xy - e)) / (2 * h)
            assert np.abs(J[..., :, j] - fd).max() < 1e-7


@pytest.mark.parametrize("case", CAMERAS, ids=[c[0] for c in CAMERAS])
def test_lift_jacobian_of_a_distorted_camera_matches_finite_differences(case):
    cam = camera(case)
    X = directions(np.random.default_rng(6), np.degrees(cam.max_view_angle_rad) - 2, 300)
    uv, vis = cam.project(X)
    uv = uv[vis & cam.in_image(uv)]
    L = lift_jacobian(uv, cam)
    h = 1e-4
    for j in range(2):
        e = np.zeros(2)
        e[j] = h
        fd = (cam.lift(uv + e)[0] - cam.lift(uv - e)[0]) / (2 * h)
        assert np.abs(L[..., j] - fd).max() < 1e-8


def test_non_convergence_is_a_clear_error_and_not_valid_otherwise():
    """Strong barrel distortion: the radial map r (1 + k1 r^2) peaks at r_max = 1/sqrt(-3 k1); pixels
    beyond its image have no undistorted preimage."""
    cam = CentralCamera.from_generalized_focal(0.0, 300.0, 300.0, 320.0, 240.0, 640, 480, 80.0, k1=-0.3)
    assert cam.r2_max == pytest.approx(1.0 / 0.9)
    r_max = np.sqrt(cam.r2_max)
    rd_max = r_max * (1 - 0.3 * r_max**2)  # the largest distorted radius
    corner = np.array([[320.0 + 300.0 * rd_max * 1.2, 240.0]])
    inside = np.array([[320.0 + 300.0 * rd_max * 0.5, 240.0]])
    with pytest.raises(UndistortionError, match=r"did not converge to 1e-10 .* 1 point\(s\)"):
        cam.lift(corner, strict=True)
    Xs, ok = cam.lift(np.concatenate([corner, inside]))
    assert ok.tolist() == [False, True] and np.isnan(Xs[0]).all()
    # and the forward model does not show points beyond r_max
    _, vis = cam.project(np.array([[1.2 * r_max, 0.0, 1.0], [0.9 * r_max, 0.0, 1.0]]))
    assert vis.tolist() == [False, True]


def test_undistorted_cameras_are_unchanged():
    """No distortion: the model of eq. (1), bit for bit (the built-in scenarios' cameras)."""
    spec = CameraSpec(mirror="parabolic", gamma_u_px=161, gamma_v_px=161, u0_px=300, v0_px=270)
    cam = spec.build()
    assert not cam.has_distortion and cam.K[0, 1] == 0 and cam.distortion == (0.0, 0.0, 0.0, 0.0)
    ref = CentralCamera(1.0, np.array([[161.0, 0, 300], [0, -161.0, 270], [0, 0, 1]]))
    X = directions(np.random.default_rng(7), 100, 1000)
    assert np.array_equal(cam.project(X)[0], ref.project(X)[0])
    assert np.array_equal(cam.lift(ref.project(X)[0])[0], ref.lift(ref.project(X)[0])[0])


def test_bad_distortion_is_refused():
    with pytest.raises(Exception, match="four finite coefficients"):
        CentralCamera(1.0, np.eye(3), distortion=(0.1, np.nan, 0, 0))


@pytest.mark.parametrize("me_model", ["pixel-conic", "sphere"])
def test_features_from_images_of_a_distorted_camera(me_model):
    """Render the arm-eye-in-hand lines through a distorted camera, track them, lift the sites
    (undistorted first): s as exact as with no distortion; reading the same image while ignoring
    the distortion (the undistorted twin) is visibly wrong."""
    from catavs.pipeline.arm import build_lines
    from catavs.pipeline.loop import image_measurer
    from catavs.pipeline.scene import image_setup
    from catavs.scenario import load_scenario

    doc = load_scenario("arm-eye-in-hand").model_dump(mode="json", exclude_none=True)
    doc["camera"].update(k1=-0.05, k2=0.004, p1=3e-4, p2=-2e-4)
    doc["render"] = {"me_model": me_model, "noise_sigma": 0.0}
    from catavs.scenario import parse_scenario

    sc = parse_scenario(doc)
    true = sc.camera.build()
    assert true.has_distortion
    lines = build_lines(sc)
    T = np.eye(4)  # the desired pose: world = desired camera frame
    errors = {}
    for name, cam, est in (("none", true.undistorted, true.undistorted), ("distorted", true, true),
                           ("ignored", true, true.undistorted)):
        m = image_measurer(image_setup(sc.render, lines), cam, est, np.random.default_rng(0))
        s, valid, _ = m.measure(lines, T)
        frame = m.last_frame
        assert valid.all(), name
        errors[name] = float(np.abs(s - frame.s_true).max())
    print(me_model, errors)
    assert errors["distorted"] < 2 * errors["none"] + 1e-3, errors
    assert errors["ignored"] > 20 * errors["distorted"], errors


def test_camera_info_carries_a_calibrated_camera():
    """A calibrated camera (xi > 1, distortion, skew) crosses the wire as catavs.CameraInfo and the
    viewer's camera built from it projects as the original does."""
    from catavs.schemas import CameraInfo
    from catavs.services.camera import camera_info
    from catavs.view.scene import SceneBuilder

    cam = CentralCamera(1.05, np.array([[300.0, 0.4, 512], [0, -298.0, 384], [0, 0, 1]]), width_px=1024,
                        height_px=768, distortion=(-0.05, 0.01, 1e-3, -5e-4))
    info = CameraInfo.model_validate_json(camera_info(cam).model_dump_json())
    assert info.xi == cam.xi and info.distortion == cam.distortion
    builder = SceneBuilder("arm")
    builder.feed("camera/info", info)
    X = directions(np.random.default_rng(3), 80.0, 200)
    uv, vis = cam.project(X)
    uv2, vis2 = builder._camera.project(X)
    assert np.array_equal(vis, vis2) and np.allclose(uv[vis], uv2[vis], atol=1e-9)
