"""The helpers that replaced repeated code (#10, duplicates): each checked on its own, degenerate
cases included, so the places that now share them keep their behaviour."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from catavs.camera import CentralCamera, lift_normalized
from catavs.errors import CatavsError, GeometryError
from catavs.lines import PluckerLine
from catavs.ros2 import messages as M
from catavs.ros2.attachment import Attachment
from catavs.ros2.node import RosSample


# ------------------------------------------------------------------ camera
def _unit_rows(rng, n):
    v = rng.normal(size=(n, 3))
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


@pytest.mark.parametrize("xi", [0.0, 0.3, 0.8, 1.0, 1.4])
def test_lift_normalized_inverts_the_sphere_projection(xi):
    rng = np.random.default_rng(int(10 * xi) + 1)
    X = _unit_rows(rng, 5000)
    limit = -xi if xi <= 1.0 else -1.0 / xi  # the model's own field of view (cos_view_limit)
    X = X[X[:, 2] > limit + 1e-3]
    xy = X[:, :2] / (X[:, 2] + xi)[:, None]  # eq. (1) on the normalised plane
    Xs, ok = lift_normalized(xy, xi)
    assert ok.all()
    np.testing.assert_allclose(Xs, X, atol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(Xs, axis=-1), 1.0, atol=1e-12)


def test_lift_normalized_degenerate_points():
    # the image centre is the mirror axis; xi = 0 is the perspective camera
    np.testing.assert_allclose(lift_normalized(np.zeros(2), 0.8)[0], [0.0, 0.0, 1.0], atol=1e-15)
    Xs, ok = lift_normalized(np.array([[3.0, 4.0]]), 0.0)
    assert ok.all()
    np.testing.assert_allclose(Xs, [[3.0, 4.0, 1.0]] / np.sqrt(26.0), atol=1e-15)
    # xi > 1: beyond the fold (1 + (1 - xi^2) r^2 < 0) there is no preimage; NaN/inf are not ok
    xi = 2.0
    r_fold = 1.0 / np.sqrt(xi * xi - 1.0)
    with np.errstate(invalid="ignore"):  # inf * 0 in the masked values
        _, ok = lift_normalized(np.array([[0.99 * r_fold, 0.0], [1.01 * r_fold, 0.0], [np.nan, 0.0], [np.inf, 1.0]]),
                                xi)
    assert ok.tolist() == [True, False, False, False]


def test_pixels_and_normalised_points_through_k_with_skew():
    rng = np.random.default_rng(3)
    cam = CentralCamera.from_generalized_focal(0.9, 310.0, 290.0, 321.5, 239.25, skew_px=1.7)
    xy = rng.uniform(-2, 2, (400, 2))
    uv = cam.normalized_to_pixels(xy)
    np.testing.assert_allclose(uv, (np.c_[xy, np.ones(len(xy))] @ cam.K.T)[:, :2], rtol=0, atol=1e-10)
    np.testing.assert_allclose(cam.pixels_to_normalized(uv), xy, rtol=0, atol=1e-12)
    with pytest.raises(CatavsError, match=r"uv_px: expected shape \(\.\.\., 2\)"):
        cam.pixels_to_normalized(np.zeros(3))


def test_distortion_and_its_jacobian_share_the_radial_terms():
    rng = np.random.default_rng(5)
    cam = CentralCamera.from_generalized_focal(1.0, 300.0, 300.0, 320.0, 240.0, k1=-0.2, k2=0.05, p1=1e-3, p2=-2e-3)
    xy = rng.uniform(-0.6, 0.6, (300, 2))
    x, y = xy[:, 0], xy[:, 1]
    k1, k2, p1, p2 = cam.distortion
    r2 = x * x + y * y
    f = 1 + k1 * r2 + k2 * r2 * r2
    expected = np.c_[x * f + 2 * p1 * x * y + p2 * (r2 + 2 * x * x), y * f + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y]
    np.testing.assert_allclose(cam.distort(xy), expected, rtol=0, atol=1e-14)
    eps = 1e-6
    for j in range(2):
        d = np.zeros(2)
        d[j] = eps
        fd = (cam.distort(xy + d) - cam.distort(xy - d)) / (2 * eps)
        np.testing.assert_allclose(cam.distortion_jacobian(xy)[..., :, j], fd, atol=1e-8)
    assert cam.distortion_jacobian(xy[0]).shape == (2, 2)


# ------------------------------------------------------------------ lines
def test_line_constructors_refuse_directionless_vectors():
    with pytest.raises(GeometryError, match="a line direction u is zero"):
        PluckerLine.from_point_direction([1.0, 0.0, 0.0], [0.0, 0.0, 1e-13])
    with pytest.raises(GeometryError, match="a line normal n is zero"):
        PluckerLine.from_normal_direction([0.0, 0.0, 0.0], [1.0, 0.0, 0.0], 1.0)
    with pytest.raises(GeometryError, match="parallel to its normal"):
        PluckerLine.from_normal_direction([0.0, 0.0, 2.0], [0.0, 0.0, 1.0], 1.0)
    # a batch with one bad row is refused as a whole
    with pytest.raises(GeometryError, match="a line direction u is zero"):
        PluckerLine.from_point_direction(np.ones((2, 3)), [[0.0, 1.0, 0.0], [0.0, 0.0, 0.0]])


def test_line_constructors_normalise():
    rng = np.random.default_rng(8)
    P, u = rng.normal(size=(50, 3)) + [0, 0, 3], rng.normal(size=(50, 3)) * 5
    line = PluckerLine.from_point_direction(P, u)
    np.testing.assert_allclose(line.u, u / np.linalg.norm(u, axis=-1, keepdims=True), atol=1e-15)
    again = PluckerLine.from_normal_direction(3 * line.n, line.u + 0.01 * line.n, line.h)
    np.testing.assert_allclose(again.n, line.n, atol=1e-15)
    np.testing.assert_allclose(again.u, line.u, atol=1e-12)


# ------------------------------------------------------------------ calibration
def test_calibration_package_reexports_the_files_module():
    import catavs.calibration as pkg
    import catavs.calibration.files as files

    for name in files.__all__:
        assert getattr(pkg, name) is getattr(files, name)


# ------------------------------------------------------------------ ROS 2 driver
class _Sub:
    def __init__(self, samples):
        self.samples = samples

    def take(self):
        out, self.samples = self.samples, []
        return out


def _sample(payload: bytes, attached: bool = True) -> RosSample:
    return RosSample("k", payload, Attachment(1, 0, bytes(16)) if attached else None)


def test_latest_state_keeps_the_newest_good_message_and_counts_the_others():
    from catavs.services.ros2_driver import Ros2ArmDriver, Ros2Params, _Ros2Base

    params = Ros2Params()
    base = _Ros2Base(params)
    names = list(params.joint_names)
    good1 = M.joint_state(names, np.arange(6.0), np.zeros(6), 1)
    good2 = M.joint_state(names, np.arange(6.0) + 1, np.zeros(6), 2)
    missing = M.joint_state(names[:5] + ["other"], np.zeros(6), np.zeros(6), 3)
    nan = M.joint_state(names, [np.nan] * 6, np.zeros(6), 4)
    sub = _Sub([_sample(good1), _sample(b"\x00\x01junk"), _sample(good2), _sample(good1, attached=False),
                _sample(missing), _sample(nan)])
    bad = lambda js: Ros2ArmDriver._bad_joint_state(SimpleNamespace(params=params), js)  # noqa: E731
    js = base._latest_state(sub, M.read_joint_state, bad)
    np.testing.assert_array_equal(js.position_rad, np.arange(6.0) + 1)
    assert dict(base.dropped) == {"bad_cdr": 1, "no_attachment": 1, "bad_joint_state": 2}
    assert base.states_received == 1 and base._last_state is not None
    assert base._latest_state(sub, M.read_joint_state, bad) is None  # nothing new: not received again
    assert base.states_received == 1


def test_pioneer_odometry_check():
    from catavs.services.ros2_driver import Ros2PioneerDriver

    assert Ros2PioneerDriver._bad_odometry(SimpleNamespace(x_m=1.0, y_m=2.0, theta_rad=0.1)) is None
    assert Ros2PioneerDriver._bad_odometry(SimpleNamespace(x_m=1.0, y_m=np.inf, theta_rad=0.1)) == (
        "bad_odometry", "non-finite pose")


def test_bad_node_name_is_one_line_error():
    from catavs.services import parse_params

    with pytest.raises(CatavsError) as exc:
        parse_params("simulator", {"driver": "ros2", "mode": "realtime", "ros2": {"node_name": "bad name"}})
    assert "\n" not in str(exc.value) and "node" in str(exc.value).lower()
