"""The unified central camera model (Geyer-Daniilidis / Barreto), Section II-A of the paper.

A point ``X_m`` of the mirror frame is projected onto the unit sphere, then from the point
``(0, 0, -xi)`` onto the normalised plane, then to pixels by ``K = Kc M`` (eq. (1), ERRATA 1):

    x = X / (Z + xi rho),  y = Y / (Z + xi rho),  rho = |X_m|,   [u, v, 1]^T = K [x, y, 1]^T

with ``M = diag(phi - xi, xi - phi, 1)``, so the image v axis points opposite to the mirror's y
axis. (xi, phi) come from the mirror type and its parameters (Table I). The features used for
control do not depend on xi (ERRATA 9): the camera type only enters the mapping between pixels and
the sphere, which this module holds.

Lens distortion (OpenCV's ``cv::omnidir`` and Kalibr's ``omni-radtan`` models): the
radial-tangential map acts on the normalised plane between the sphere projection and ``K``,

    x_d = x (1 + k1 r^2 + k2 r^4) + 2 p1 x y + p2 (r^2 + 2 x^2)
    y_d = y (1 + k1 r^2 + k2 r^4) + p1 (r^2 + 2 y^2) + 2 p2 x y,      r^2 = x^2 + y^2,

then ``[u, v, 1]^T = K [x_d, y_d, 1]^T`` (``K`` may carry a skew ``K[0, 1]``). Lifting undoes it by
Newton iterations on the normalised plane to 1e-10. The coefficients of :class:`CentralCamera`
act on ITS normalised plane (the mirror frame's); calibration files (OpenCV, Kalibr) are written
in a frame whose y axis is reversed (their ``f_y > 0``), see :meth:`CentralCamera.from_generalized_focal`.
The distortion is used only where it is invertible: where the radial map ``r (1 + k1 r^2 + k2 r^4)``
still grows (``r < r_max``); beyond, points are not visible.

Points the model cannot see (behind the viewpoint ``Z + xi rho <= 0``, outside the mirror's field
of view, the centre itself, beyond the distortion's ``r_max``) are reported as not visible and
their pixels are NaN: never silently projected.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import Enum

import numpy as np

from catavs.errors import GeometryError, ShapeError

#: Accuracy of the iterative undistortion on the normalised plane.
UNDISTORT_TOL = 1e-10
UNDISTORT_MAX_ITER = 60


class UndistortionError(GeometryError):
    """Iterative undistortion did not converge (pixels with no undistorted preimage)."""


class MirrorType(str, Enum):
    """The central catadioptric cameras of Table I."""

    PARABOLIC = "parabolic"
    HYPERBOLIC = "hyperbolic"
    ELLIPTICAL = "elliptical"
    PLANAR = "planar"
    PERSPECTIVE = "perspective"
    #: a camera calibrated with the unified model (OpenCV omnidir, Kalibr omni): any xi >= 0 from
    #: its calibration file (xi > 1: the fisheye-like cameras of Mei and Rives's model)
    UNIFIED = "unified"


def mirror_xi_phi(mirror: MirrorType | str, d: float = 0.0, p: float = 0.0) -> tuple[float, float]:
    """(xi, phi) of a mirror from its type, focal distance d (m) and latus-rectum parameter p (m).

    Table I. Parabolic: (1, 1 + 2p); hyperbolic: (d, d + 2p) / sqrt(d^2 + 4p^2); elliptical:
    (d, d - 2p) / sqrt(d^2 + 4p^2); planar and perspective: (0, 1).
    """
    try:
        mirror = MirrorType(mirror)
    except ValueError:
        names = ", ".join(m.value for m in MirrorType)
        raise GeometryError(f"unknown mirror {mirror!r} (use one of {names})") from None
    if mirror is MirrorType.UNIFIED:
        raise GeometryError("a unified (calibrated) camera has no mirror geometry: give its xi")
    if mirror in (MirrorType.PLANAR, MirrorType.PERSPECTIVE):
        return 0.0, 1.0
    if not np.isfinite(p) or p <= 0:
        raise GeometryError(f"{mirror.value} mirror: p must be finite and > 0 (got {p})")
    if mirror is MirrorType.PARABOLIC:
        return 1.0, 1.0 + 2.0 * p
    if not np.isfinite(d) or d <= 0:
        raise GeometryError(f"{mirror.value} mirror: d must be finite and > 0 (got {d})")
    r = np.sqrt(d * d + 4.0 * p * p)
    if mirror is MirrorType.HYPERBOLIC:
        return float(d / r), float((d + 2.0 * p) / r)
    return float(d / r), float((d - 2.0 * p) / r)


def intrinsic_matrix(
    xi: float, phi: float, alpha_u: float, alpha_v: float, u0: float, v0: float, alpha_uv: float = 0.0
) -> np.ndarray:
    """``K = Kc M`` (eq. (1)) from the conventional camera's intrinsics and the mirror's (xi, phi)."""
    Kc = np.array([[alpha_u, alpha_uv, u0], [0.0, alpha_v, v0], [0.0, 0.0, 1.0]])
    M = np.diag([phi - xi, xi - phi, 1.0])
    return Kc @ M


def lift_normalized(xy: np.ndarray, xi: float) -> tuple[np.ndarray, np.ndarray]:
    """Undistorted normalised image points xy (..., 2) lifted to the unit sphere (eq. (4)'s inverse):
    ``eta = (xi + sqrt(1 + (1 - xi^2) r^2)) / (r^2 + 1)``, ``X_s = (eta x, eta y, eta - xi)``.

    Returns (X_s (..., 3), ok (...,)): not ok where r^2 is not finite or the square root's argument
    is negative (outside an elliptical mirror's image); X_s is then meaningless (the field of view is
    the caller's test, :meth:`CentralCamera.lift`)."""
    xy = np.asarray(xy, dtype=float)
    r2 = np.sum(xy * xy, axis=-1)
    disc = 1.0 + (1.0 - xi**2) * r2
    ok = np.isfinite(r2) & (disc >= 0)
    eta = (xi + np.sqrt(np.where(ok, disc, 1.0))) / (r2 + 1.0)
    return np.concatenate([eta[..., None] * xy, (eta - xi)[..., None]], axis=-1), ok


@dataclass(frozen=True)
class CentralCamera:
    """A calibrated central camera: xi, the 3x3 collineation ``K`` (pixels), image size.

    ``max_view_angle_rad``: the largest angle between a viewing ray and the mirror axis (+Z) that
    the mirror reflects into the camera (its rim). The model itself cannot see rays with
    ``cos(angle) <= -xi``; the effective limit is the smaller of the two.

    ``distortion``: ``(k1, k2, p1, p2)`` radial-tangential coefficients on this camera's normalised
    plane (module docstring); all zero (the default) is the distortion-free model of eq. (1).
    """

    xi: float
    K: np.ndarray = field(repr=False)
    width_px: int = 640
    height_px: int = 480
    max_view_angle_rad: float = np.pi
    distortion: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        K = np.asarray(self.K, dtype=float)
        if K.shape != (3, 3):
            raise ShapeError(f"K: expected shape (3, 3), got {K.shape}")
        if not np.isfinite(K).all() or abs(np.linalg.det(K)) < 1e-12:
            raise GeometryError("K must be finite and invertible")
        if K[1, 0] != 0 or K[2, 0] != 0 or K[2, 1] != 0 or K[2, 2] != 1:
            raise GeometryError("K must be upper triangular with last row (0, 0, 1) (K = Kc M, eq. (1))")
        if not (np.isfinite(self.xi) and self.xi >= 0.0):
            raise GeometryError(f"xi must be finite and >= 0 (got {self.xi})")
        dist = tuple(float(c) for c in np.asarray(self.distortion, dtype=float).reshape(-1))
        if len(dist) != 4 or not np.isfinite(dist).all():
            raise GeometryError(
                f"distortion: expected four finite coefficients (k1, k2, p1, p2), got {self.distortion}")
        object.__setattr__(self, "K", K)
        object.__setattr__(self, "K_inv", np.linalg.inv(K))
        object.__setattr__(self, "distortion", dist)
        object.__setattr__(self, "r2_max", _radial_r2_max(dist[0], dist[1]))

    @classmethod
    def from_generalized_focal(
        cls, xi: float, gamma_u_px: float, gamma_v_px: float, u0_px: float, v0_px: float,
        width_px: int = 640, height_px: int = 480, max_view_angle_deg: float = 180.0,
        skew_px: float = 0.0, k1: float = 0.0, k2: float = 0.0, p1: float = 0.0, p2: float = 0.0,
    ) -> CentralCamera:
        """Camera from generalised focal lengths ``gamma = alpha (phi - xi)`` (px), as calibration
        results are quoted (the paper's experiments: 161 px, principal point (300, 270)).

        ``skew_px`` and ``(k1, k2, p1, p2)`` are given as OpenCV's omnidir and Kalibr's omni-radtan
        calibrations give them, with ``gamma_u = f_x``, ``gamma_v = f_y``, ``skew = s``: in their
        camera frame, which is this mirror frame with y reversed (``X_cv = (X, -Y, Z)``; a
        catadioptric image is a mirror image, eq. (1)'s ``M``). Hence ``K = [[gamma_u, -s, u0],
        [0, -gamma_v, v0], [0, 0, 1]]`` and the coefficients on the mirror frame's plane are
        ``(k1, k2, -p1, p2)``: the pixels are exactly those OpenCV's ``omnidir.projectPoints`` gives.
        """
        K = np.array([[gamma_u_px, -skew_px if skew_px else 0.0, u0_px], [0.0, -gamma_v_px, v0_px], [0.0, 0.0, 1.0]])
        return cls(xi, K, width_px, height_px, np.radians(max_view_angle_deg), (k1, k2, -p1 if p1 else 0.0, p2))

    @classmethod
    def from_mirror(
        cls, mirror: MirrorType | str, alpha_u: float, alpha_v: float, u0_px: float, v0_px: float,
        d: float = 0.0, p: float = 0.0,
        width_px: int = 640, height_px: int = 480, max_view_angle_deg: float = 180.0,
    ) -> CentralCamera:
        """Camera from a mirror of Table I and the conventional camera's intrinsics."""
        xi, phi = mirror_xi_phi(mirror, d, p)
        K = intrinsic_matrix(xi, phi, alpha_u, alpha_v, u0_px, v0_px)
        return cls(xi, K, width_px, height_px, np.radians(max_view_angle_deg))

    @property
    def cos_view_limit(self) -> float:
        """cos of the effective field-of-view limit (rays with cos(angle) above it are seen):
        ``-xi`` for xi <= 1 (the viewpoint), ``-1/xi`` for xi > 1 (where the image folds back)."""
        return max(float(np.cos(self.max_view_angle_rad)), -self.xi if self.xi <= 1.0 else -1.0 / self.xi)

    @property
    def has_distortion(self) -> bool:
        """Whether any distortion coefficient is non-zero."""
        return any(c != 0.0 for c in self.distortion)

    @property
    def undistorted(self) -> CentralCamera:
        """The same camera without lens distortion."""
        return self.with_intrinsics(self.K, distortion=(0.0, 0.0, 0.0, 0.0))

    # ---------------------------------------------------------------- distortion
    def _radial(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``(x, y, r^2, f = 1 + k1 r^2 + k2 r^4)`` of normalised points xy (..., 2), each (...,):
        the terms :meth:`distort` and :meth:`distortion_jacobian` share."""
        xy = _last(xy, 2, "xy")
        x, y = xy[..., 0], xy[..., 1]
        r2 = x * x + y * y
        return x, y, r2, 1.0 + r2 * (self.distortion[0] + self.distortion[1] * r2)

    def distort(self, xy: np.ndarray) -> np.ndarray:
        """Radial-tangential distortion (module docstring) of normalised points xy (..., 2)."""
        x, y, r2, f = self._radial(xy)
        p1, p2 = self.distortion[2:]
        xd = x * f + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
        yd = y * f + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
        return np.stack([xd, yd], axis=-1)

    def distortion_jacobian(self, xy: np.ndarray) -> np.ndarray:
        """``d(x_d, y_d) / d(x, y)`` (..., 2, 2) of :meth:`distort` at xy (..., 2), analytic."""
        x, y, r2, f = self._radial(xy)
        k1, k2, p1, p2 = self.distortion
        g = k1 + 2.0 * k2 * r2  # d f / d r^2
        off = 2.0 * x * y * g + 2.0 * p1 * x + 2.0 * p2 * y
        J = np.empty(x.shape + (2, 2))
        J[..., 0, 0] = f + 2.0 * x * x * g + 2.0 * p1 * y + 6.0 * p2 * x
        J[..., 0, 1] = off
        J[..., 1, 0] = off
        J[..., 1, 1] = f + 2.0 * y * y * g + 6.0 * p1 * y + 2.0 * p2 * x
        return J

    def undistort(self, xy_d: np.ndarray, strict: bool = True,
                  max_iter: int = UNDISTORT_MAX_ITER) -> tuple[np.ndarray, np.ndarray]:
        """Invert :meth:`distort`: Newton iterations on the normalised plane, from ``xy_d``.

        Parameters: xy_d (..., 2) distorted normalised points. Returns (xy (..., 2), ok (...,)):
        ok where the iteration converged to ``UNDISTORT_TOL`` (1e-10; the Newton estimate of the
        remaining error) inside the invertible region ``r < r_max``; elsewhere xy is NaN. With
        ``strict`` (the default) a finite point that does not converge raises
        :class:`UndistortionError` naming how many and the first one.
        """
        xy_d = _last(xy_d, 2, "xy_d")
        if not self.has_distortion:
            return xy_d.copy(), np.isfinite(xy_d).all(axis=-1)
        finite = np.isfinite(xy_d).all(axis=-1)
        target = np.where(finite[..., None], xy_d, 0.0).reshape(-1, 2)
        xy = target.copy()
        r_lim = np.sqrt(self.r2_max) * (1.0 - 1e-9) if np.isfinite(self.r2_max) else np.inf
        active = np.arange(xy.shape[0])  # points still moving
        with np.errstate(all="ignore"):
            for _ in range(max_iter):
                if active.size == 0:
                    break
                p = xy[active]
                step = _solve2(self.distortion_jacobian(p), self.distort(p) - target[active])
                step = np.where(np.isfinite(step), step, 0.0)
                p = p - step
                if np.isfinite(r_lim):  # keep the iterate inside the invertible region
                    r = np.sqrt(np.sum(p * p, axis=-1))
                    p = p * np.where(r > r_lim, r_lim / np.maximum(r, 1e-300), 1.0)[:, None]
                xy[active] = p
                active = active[np.sum(step * step, axis=-1) >= 1e-30]
            err = _solve2(self.distortion_jacobian(xy), self.distort(xy) - target)
            xy, err = xy.reshape(xy_d.shape), err.reshape(xy_d.shape)
            err_n = np.sqrt(np.sum(err * err, axis=-1))
            ok = finite & (err_n <= UNDISTORT_TOL) & (np.sum(xy * xy, axis=-1) < self.r2_max)
        bad = finite & ~ok
        if strict and bad.any():
            first = xy_d[bad][0]
            raise UndistortionError(
                f"undistortion did not converge to {UNDISTORT_TOL:g} on the normalised plane for "
                f"{int(bad.sum())} point(s), first (x_d, y_d) = ({first[0]:.6g}, {first[1]:.6g}): no "
                f"preimage where the distortion {self.distortion} is invertible (r < {np.sqrt(self.r2_max):.4g})"
            )
        return np.where(ok[..., None], xy, np.nan), ok

    # ---------------------------------------------------------------- normalised <-> pixels
    def normalized_to_pixels(self, xy: np.ndarray) -> np.ndarray:
        """Normalised image points (..., 2) to pixels (..., 2): ``K [x, y, 1]^T``."""
        return _apply_upper_triangular(self.K, _last(xy, 2, "xy"))

    def pixels_to_normalized(self, uv_px: np.ndarray) -> np.ndarray:
        """Pixels (..., 2) to normalised image points (..., 2): ``K^-1 [u, v, 1]^T``."""
        return _apply_upper_triangular(self.K_inv, _last(uv_px, 2, "uv_px"))

    # ---------------------------------------------------------------- sphere <-> image
    def project(self, X_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Project 3-D points of the mirror frame to pixels (eq. (1), then the distortion).

        Parameters: X_m, array (..., 3), metres, mirror frame.
        Returns: (uv_px (..., 2), visible (...,) bool). Points not visible get NaN pixels.
        """
        X_m = _last(X_m, 3, "X_m")
        rho = np.linalg.norm(X_m, axis=-1)
        safe_rho = np.where(rho > 0, rho, 1.0)
        cos_axis = X_m[..., 2] / safe_rho
        visible = (rho > 0) & (cos_axis > self.cos_view_limit + 1e-12)
        denom = X_m[..., 2] + self.xi * rho
        denom = np.where(visible, denom, 1.0)
        xy = X_m[..., :2] / denom[..., None]
        if self.has_distortion:
            visible = visible & (np.sum(xy * xy, axis=-1) < self.r2_max)
            xy = self.distort(np.where(visible[..., None], xy, 0.0))
        uv = self.normalized_to_pixels(xy)
        uv = np.where(visible[..., None], uv, np.nan)
        return uv, visible

    def lift(self, uv_px: np.ndarray, strict: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """Lift pixels to the unit sphere (the inverse of :meth:`project` up to scale).

        ``K^-1``, then the undistortion (:meth:`undistort`, where there is distortion), then
        ``eta = (xi + sqrt(1 + (1 - xi^2) r^2)) / (r^2 + 1)``, ``X_s = (eta x, eta y, eta - xi)``.
        Parameters: uv_px (..., 2). Returns: (X_s (..., 3) unit vectors, valid (...,) bool);
        pixels outside the camera's field of view are not valid and get NaN. Pixels whose
        undistortion does not converge are not valid either, or, with ``strict``, raise
        :class:`UndistortionError` (a clear one-line message).
        """
        xy = self.pixels_to_normalized(uv_px)
        if self.has_distortion:
            xy = self.undistort(xy, strict=strict)[0]
        Xs, ok = lift_normalized(xy, self.xi)
        valid = ok & (Xs[..., 2] > self.cos_view_limit + 1e-12)
        return np.where(valid[..., None], Xs, np.nan), valid

    def in_image(self, uv_px: np.ndarray) -> np.ndarray:
        """True where pixel coordinates (..., 2) fall inside the image (NaN counts as outside)."""
        uv_px = np.asarray(uv_px, dtype=float)
        with np.errstate(invalid="ignore"):
            return (
                (uv_px[..., 0] >= 0)
                & (uv_px[..., 0] <= self.width_px - 1)
                & (uv_px[..., 1] >= 0)
                & (uv_px[..., 1] <= self.height_px - 1)
            )

    def with_intrinsics(self, K: np.ndarray, xi: float | None = None,
                        distortion: tuple[float, float, float, float] | None = None) -> CentralCamera:
        """The same camera with other intrinsics (an estimated calibration, say)."""
        return CentralCamera(
            self.xi if xi is None else xi, K, self.width_px, self.height_px, self.max_view_angle_rad,
            self.distortion if distortion is None else distortion,
        )


def _radial_r2_max(k1: float, k2: float) -> float:
    """Smallest r^2 > 0 where ``d/dr [r (1 + k1 r^2 + k2 r^4)] = 1 + 3 k1 r^2 + 5 k2 r^4`` vanishes
    (inf if never): the radial distortion is invertible for r^2 below it."""
    roots = np.roots([5.0 * k2, 3.0 * k1, 1.0]) if (k1 or k2) else np.array([])
    real = [float(r.real) for r in np.atleast_1d(roots) if abs(r.imag) < 1e-12 and r.real > 0]
    return min(real) if real else float("inf")


def _solve2(J: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Solve the 2x2 systems ``J x = b``, J (..., 2, 2), b (..., 2), by Cramer's rule."""
    det = J[..., 0, 0] * J[..., 1, 1] - J[..., 0, 1] * J[..., 1, 0]
    x = (J[..., 1, 1] * b[..., 0] - J[..., 0, 1] * b[..., 1]) / det
    y = (J[..., 0, 0] * b[..., 1] - J[..., 1, 0] * b[..., 0]) / det
    return np.stack([x, y], axis=-1)


def _apply_upper_triangular(A: np.ndarray, p: np.ndarray) -> np.ndarray:
    """The first two rows of ``A [p_0, p_1, 1]^T`` for points p (..., 2) and a 3x3 ``A`` upper
    triangular with last row (0, 0, 1) (``K`` or ``K^-1``, eq. (1)); (..., 2)."""
    a = A[0, 0] * p[..., 0] + A[0, 1] * p[..., 1] + A[0, 2]
    b = A[1, 1] * p[..., 1] + A[1, 2]
    return np.stack([a, b], axis=-1)


def _last(a: np.ndarray, n: int, name: str) -> np.ndarray:
    a = np.asarray(a, dtype=float)
    if a.ndim < 1 or a.shape[-1] != n:
        raise ShapeError(f"{name}: expected shape (..., {n}), got {a.shape}")
    return a
