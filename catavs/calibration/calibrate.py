"""Checkerboard calibration of a unified-model camera with OpenCV's ``cv2.omnidir`` (Mei and Rives,
ICRA 2007; opencv_contrib's ccalib module), and checkerboard images rendered through a known
camera to test it.

``pattern = (cols, rows)``: the board's INNER corners (OpenCV's ``patternSize``); ``square_m``: the
side of a square (m). The board frame: corner (i, j) at ``(i square, j square, 0)``, z out of the
board's back.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from catavs.calibration.files import CalibrationFileError, OmniCalibration
from catavs.camera import CentralCamera
from catavs.geometry import transform_points

__all__ = ["CalibrationResult", "board_points", "calibrate_omnidir", "find_corners", "render_checkerboard"]


def board_points(pattern: tuple[int, int], square_m: float) -> np.ndarray:
    """Inner corners (cols * rows, 3) in the board frame, in OpenCV's detection order (row-major)."""
    cols, rows = pattern
    j, i = np.mgrid[0:rows, 0:cols]
    return np.stack([i.ravel() * square_m, j.ravel() * square_m, np.zeros(cols * rows)], axis=1)


def render_checkerboard(camera: CentralCamera, pattern: tuple[int, int], square_m: float,
                        T_camera_board: np.ndarray, supersample: int = 3,
                        dark: int = 20, light: int = 235) -> np.ndarray:
    """An (H, W) uint8 image of a checkerboard of ``cols + 1`` x ``rows + 1`` squares (and a light
    margin of one square) seen by ``camera`` at ``T_camera_board`` (4, 4): every sub-pixel ray
    (``supersample`` x ``supersample`` per pixel) lifted through the camera (lens distortion undone
    exactly) and intersected with the board plane. Outside the board and the field of view: grey."""
    cols, rows = pattern
    H, W, s = camera.height_px, camera.width_px, supersample
    rays, ok = _pixel_rays(camera, s)
    R, t = T_camera_board[:3, :3], T_camera_board[:3, 3]
    # board plane z_b = 0: ray lam * d with (R^T (lam d - t))_z = 0
    nz, dz = R[:, 2], np.nan_to_num(rays) @ R[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        lam = (nz @ t) / dz
    hit = ok & (lam > 0)
    P_b = transform_points(np.linalg.inv(T_camera_board), np.nan_to_num(rays) * np.where(hit, lam, 0.0)[:, None])
    a, b = P_b[:, 0] / square_m + 1.0, P_b[:, 1] / square_m + 1.0  # squares counted from the board's edge
    on_board = hit & (a >= 0) & (a < cols + 1) & (b >= 0) & (b < rows + 1)
    margin = hit & (a >= -1) & (a < cols + 2) & (b >= -1) & (b < rows + 2) & ~on_board
    black = on_board & ((np.floor(a) + np.floor(b)) % 2 == 0)
    grey = np.where(black, dark, np.where(on_board | margin, light, 128)).astype(float)
    return np.clip(grey.reshape(H, W, s * s).mean(axis=2) + 0.5, 0, 255).astype(np.uint8)


_RAYS: dict = {}


def _pixel_rays(camera: CentralCamera, s: int) -> tuple[np.ndarray, np.ndarray]:
    """Unit rays (H W s s, 3) of every sub-pixel of the camera, and their validity (kept for the
    last camera: a set of boards is rendered through one camera)."""
    key = (camera.xi, camera.K.tobytes(), camera.distortion, camera.width_px, camera.height_px,
           camera.max_view_angle_rad, s)
    if key not in _RAYS:
        off = (np.arange(s) + 0.5) / s - 0.5
        v, u = np.mgrid[0:camera.height_px, 0:camera.width_px]
        uu = np.broadcast_to(u[:, :, None, None] + off[None, None, None, :], u.shape + (s, s))
        vv = np.broadcast_to(v[:, :, None, None] + off[None, None, :, None], u.shape + (s, s))
        _RAYS.clear()
        _RAYS[key] = camera.lift(np.stack([uu, vv], axis=-1).reshape(-1, 2))
    return _RAYS[key]


def find_corners(image: np.ndarray, pattern: tuple[int, int]) -> np.ndarray | None:
    """Inner corners (cols * rows, 2) px of a checkerboard in a grey image (sub-pixel), or None."""
    flags = cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE
    found, corners = cv2.findChessboardCorners(image, pattern, flags=flags)
    if not found:
        return None
    criteria = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 100, 1e-4)
    corners = cv2.cornerSubPix(image, corners, (5, 5), (-1, -1), criteria)
    return corners.reshape(-1, 2).astype(float)


@dataclass(frozen=True)
class CalibrationResult:
    """The calibration, the images used (indices into the input), those without a board, and those
    whose board reprojected far worse than the others' (dropped, a wrong detection)."""

    calibration: OmniCalibration
    used: tuple[int, ...]
    no_board: tuple[int, ...]
    rejected: tuple[int, ...] = ()


def calibrate_omnidir(images: list[np.ndarray], pattern: tuple[int, int], square_m: float,
                      fix_skew: bool = True, names: list[str] | None = None) -> CalibrationResult:
    """Calibrate the unified model with distortion (xi, K, k1, k2, p1, p2) from checkerboard images
    with ``cv2.omnidir.calibrate``; the result's ``rms_px`` is its reprojection error (px).
    ``fix_skew`` keeps s = 0 (Kalibr's omni model has none)."""
    names = names or [f"image {i}" for i in range(len(images))]
    if len(images) == 0:
        raise CalibrationFileError("calibrate: no images")
    shapes = {im.shape[:2] for im in images}
    if len(shapes) != 1:
        raise CalibrationFileError(f"calibrate: the images differ in size ({sorted(shapes)})")
    H, W = shapes.pop()
    obj = board_points(pattern, square_m)
    obj_pts, img_pts, kept, missing = [], [], [], []
    for i, im in enumerate(images):
        grey = im if im.ndim == 2 else cv2.cvtColor(im, cv2.COLOR_BGR2GRAY)
        c = find_corners(grey, pattern)
        if c is None:
            missing.append(i)
            continue
        obj_pts.append(obj.reshape(1, -1, 3).astype(np.float64))
        img_pts.append(c.reshape(1, -1, 2).astype(np.float64))
        kept.append(i)
    if len(kept) < 3:
        raise CalibrationFileError(f"calibrate: a {pattern[0]}x{pattern[1]} board was found in {len(kept)} "
                                   f"image(s) of {len(images)}: at least 3 are needed")
    flags = cv2.omnidir.CALIB_FIX_SKEW if fix_skew else 0
    criteria = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 300, 1e-10)
    rejected: list[int] = []
    while True:
        try:
            rms, K, xi, D, rvecs, tvecs, idx = cv2.omnidir.calibrate(obj_pts, img_pts, (W, H), None, None, None,
                                                                     flags, criteria)
        except cv2.error as err:
            msg = str(err).strip().splitlines()[-1] if str(err).strip() else "failed"
            raise CalibrationFileError(f"calibrate: cv2.omnidir.calibrate failed ({msg})") from None
        if not math.isfinite(rms):
            raise CalibrationFileError("calibrate: the calibration diverged (non-finite reprojection error)")
        order = [int(j) for j in np.asarray(idx).reshape(-1)] if idx is not None else list(range(len(kept)))
        per_view = _view_rms(obj_pts, img_pts, order, rvecs, tvecs, K, xi, D)
        worst = int(np.argmax(per_view))
        # a view far worse than the others (a wrong detection) pulls the fit into a false minimum:
        # drop it and calibrate again, while enough views remain
        limit = max(MAX_VIEW_RMS_RATIO * float(np.median(per_view)), MIN_OUTLIER_RMS_PX)
        if len(order) > 6 and per_view[worst] > limit:
            j = order[worst]
            rejected.append(kept[j])
            del obj_pts[j], img_pts[j], kept[j]
            continue
        break
    used = tuple(kept[j] for j in order)
    xi_v, D = float(np.asarray(xi).reshape(-1)[0]), np.asarray(D, float).reshape(-1)
    cal = OmniCalibration(xi_v, K[0, 0], K[1, 1], K[0, 2], K[1, 2], K[0, 1], *map(float, D[:4]), W, H,
                          float(rms), "calibrate: " + ", ".join(names[i] for i in used))
    return CalibrationResult(cal, used, tuple(missing), tuple(rejected))


#: A view whose reprojection rms exceeds this many times the median view's, and MIN_OUTLIER_RMS_PX,
#: is dropped (a wrong detection: 1.2 px against a median of 0.14 px was seen at 110 deg off-axis).
MAX_VIEW_RMS_RATIO = 5.0
MIN_OUTLIER_RMS_PX = 0.5


def _view_rms(obj_pts, img_pts, order, rvecs, tvecs, K, xi, D) -> np.ndarray:
    """Reprojection rms (px) of each view used (``order`` indexes obj_pts / img_pts)."""
    out = []
    for j, rv, tv in zip(order, rvecs, tvecs, strict=True):
        rvec, tvec = np.asarray(rv, float).reshape(3), np.asarray(tv, float).reshape(3)
        proj, _ = cv2.omnidir.projectPoints(obj_pts[j], rvec, tvec, K, float(np.asarray(xi).reshape(-1)[0]), D)
        out.append(float(np.sqrt(np.mean(np.sum((proj.reshape(-1, 2) - img_pts[j].reshape(-1, 2)) ** 2, axis=1)))))
    return np.array(out)


def board_poses(n: int, pattern: tuple[int, int], square_m: float, distance_m: float, max_angle_deg: float,
                rng: np.random.Generator, tilt_deg: float = 25.0) -> list[np.ndarray]:
    """``n`` poses T_camera_board (4, 4) of a board whose centre is seen at view angles spread up to
    ``max_angle_deg`` from the mirror axis (+Z; the first board on it), ``distance_m`` away, facing
    the viewpoint with a random tilt of up to ``tilt_deg``: the spread that makes xi observable."""
    from catavs.geometry import pose_from_translation_rotvec

    cols, rows = pattern
    centre_b = np.array([(cols - 1) * square_m / 2, (rows - 1) * square_m / 2, 0.0])
    poses = []
    for k in range(n):
        theta = 0.0 if k == 0 else np.radians(max_angle_deg) * np.sqrt((k + rng.uniform(-0.3, 0.3)) / max(n - 1, 1))
        phi = 2 * np.pi * k / max(n - 1, 1) * 0.618 * 5 + rng.uniform(-0.3, 0.3)
        d = np.array([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)])
        z = d  # board z axis away from the camera (the board faces the viewpoint)
        a = np.cross([0.0, 0.0, 1.0] if abs(d[2]) < 0.9 else [1.0, 0.0, 0.0], z)
        x = a / np.linalg.norm(a)
        y = np.cross(z, x)
        R = np.stack([x, y, z], axis=1)
        tilt = pose_from_translation_rotvec(np.zeros(3), np.radians(rng.uniform(-tilt_deg, tilt_deg, 3)))[:3, :3]
        R = R @ tilt
        T = np.eye(4)
        T[:3, :3] = R
        T[:3, 3] = distance_m * d * rng.uniform(0.9, 1.1) - R @ centre_b
        poses.append(T)
    return poses
