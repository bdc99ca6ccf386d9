"""Feature measurement models: how the simulator turns true geometry into measured s.

* ``exact``: the line's exact image conic, drawn with the *true* camera, read back with the
  *estimated* one (eq. (5) normalisation). No noise; calibration error still acts. With lens
  distortion (either camera) the image is no conic: its noise-free samples are lifted (undistorted)
  with the estimated camera and the great circle fitted, as ``sampled``/``sphere`` without noise.
* ``sampled``: the paper's simulation (Section III-B-1): the exact conic sampled every
  ``step_px`` pixels, uniform noise added along the conic normal, the conic refitted
  then read back with the estimated camera: ``fit="sphere"`` lifts the noisy points to the sphere
  and fits the interpretation plane (:mod:`catavs.estimation`); ``fit="conic"`` is the paper's
  general five-parameter conic fit (:func:`catavs.conics.fit_conic`) and the normalisation of
  eq. (5). The conic fit is unusable on the short, nearly straight arcs of lines with large
  (B3, B4) (feature errors of order 1 at 2 px^2 noise), so ``sphere`` is the default.

Noise level (ERRATA 8): the paper's "uniformly distributed random noise with a variance of 2
pixels" is read as a variance of 2 px^2, i.e. uniform on ``[-a, a]`` with ``a = sqrt(3 * 2)`` =
2.45 px. ``noise_amplitude_px`` sets ``a`` directly (the Pioneer simulations quote +-5 px).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import Enum

import numpy as np

from catavs.camera import CentralCamera
from catavs.conics import (
    MIN_FIT_POINTS,
    features_from_pixel_conic,
    fit_conic,
    fit_double_line,
    sample_line_image,
)
from catavs.estimation import features_from_points_sphere, fit_great_circle
from catavs.lines import PluckerLine, conic_pixels


class FeatureMode(str, Enum):
    EXACT = "exact"
    SAMPLED = "sampled"
    IMAGE = "image"  # rendered images, tracked: catavs.pipeline.loop.ImageMeasurer


def amplitude_from_variance(variance_px2: float) -> float:
    """Half-width a of a uniform distribution on [-a, a] with the given variance: sqrt(3 var)."""
    return float(np.sqrt(3.0 * variance_px2))


@dataclass
class FeatureMeasurer:
    """Measure s for lines in the mirror frame. Holds the rng of the ``sampled`` mode.

    ``camera_true`` draws the image; ``camera_est`` (the controller's calibration) reads it.
    """

    camera_true: CentralCamera
    camera_est: CentralCamera
    mode: FeatureMode = FeatureMode.EXACT
    step_px: float = 10.0
    noise_amplitude_px: float = 0.0
    rng: np.random.Generator = field(default_factory=lambda: np.random.default_rng(0))
    fit: str = "sphere"

    def measure(self, lines_c: PluckerLine, T_camera_scene: np.ndarray | None = None
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Measured features of k lines (batched PluckerLine, (k, 3)) in the mirror frame.

        ``T_camera_scene`` is not needed here (the lines are already in the camera frame); it is
        accepted so that every measurer, :class:`catavs.pipeline.loop.ImageMeasurer` included,
        is called the same way.

        Returns: (s (k, 2), valid (k,), n_points (k,) the image points used; 0 for ``exact``
        when the line is seen). A line not seen, or whose image is degenerate, is not valid and
        its s is NaN.
        """
        k = lines_c.n.shape[0]
        s = np.full((k, 2), np.nan)
        valid = np.zeros(k, dtype=bool)
        n_points = np.zeros(k, dtype=int)
        for i in range(k):
            line = lines_c[i]
            if self.mode is FeatureMode.EXACT:
                if not line_is_seen(line, self.camera_true):
                    continue
                if self.camera_true.has_distortion or self.camera_est.has_distortion:
                    # a distorted line image is no conic: its noise-free samples, lifted (undistorted)
                    pts, _ = sample_line_image(line, self.camera_true, self.step_px)
                    s[i], valid[i] = features_from_points_sphere(pts, self.camera_est)
                    continue
                Omega = conic_pixels(line.n, self.camera_true.xi, self.camera_true.K)
            else:
                pts, normals = sample_line_image(line, self.camera_true, self.step_px)
                n_points[i] = pts.shape[0]
                if pts.shape[0] < MIN_FIT_POINTS:
                    continue
                if self.noise_amplitude_px > 0:
                    eps = self.rng.uniform(-self.noise_amplitude_px, self.noise_amplitude_px, pts.shape[0])
                    pts = pts + eps[:, None] * normals
                if self.fit == "sphere":
                    s[i], valid[i] = features_from_points_sphere(pts, self.camera_est)
                    continue
                # a straight image (xi = 0) is a double line: the general conic fit is ill-posed
                Omega = fit_double_line(pts) if self.camera_est.xi == 0 else fit_conic(pts)
            s[i], valid[i] = features_from_pixel_conic(Omega, self.camera_est.K)
        return s, valid, n_points

    def measure_normals(self, lines_c: PluckerLine, T_camera_scene: np.ndarray | None = None
                        ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Measured unit normals n (k, 3) of the interpretation planes, defined for every line
        (n_z = 0 included), for the ``sphere`` feature set (:mod:`catavs.feature_sets`).

        ``exact``: the true n when the estimated camera is the true one; otherwise the line's exact
        image points (every ``step_px``, no noise) lifted with the estimated camera and the plane
        fitted (total least squares, :func:`catavs.estimation.fit_great_circle`). ``sampled``:
        the noisy points of :meth:`measure`, lifted and fitted the same way. The sign of n is
        arbitrary (n_z >= 0); the controller orients it. Returns (n, valid, n_points) as
        :meth:`measure`, n NaN where not valid.
        """
        k = lines_c.n.shape[0]
        n = np.full((k, 3), np.nan)
        valid = np.zeros(k, dtype=bool)
        n_points = np.zeros(k, dtype=int)
        same = (self.camera_est.xi == self.camera_true.xi
                and np.array_equal(self.camera_est.K, self.camera_true.K))
        for i in range(k):
            line = lines_c[i]
            if self.mode is FeatureMode.EXACT and same:
                if line_is_seen(line, self.camera_true):
                    n[i], valid[i] = line.n, True
                continue
            pts, normals = sample_line_image(line, self.camera_true, self.step_px)
            n_points[i] = pts.shape[0]
            if pts.shape[0] < MIN_FIT_POINTS:
                continue
            if self.mode is not FeatureMode.EXACT and self.noise_amplitude_px > 0:
                eps = self.rng.uniform(-self.noise_amplitude_px, self.noise_amplitude_px, pts.shape[0])
                pts = pts + eps[:, None] * normals
            X_s, ok = self.camera_est.lift(pts)
            if np.count_nonzero(ok) < 3:
                continue
            n[i], _ = fit_great_circle(X_s[ok])
            valid[i] = True
        return n, valid, n_points


def line_is_seen(line_c: PluckerLine, camera: CentralCamera, samples: int = 64) -> bool:
    """Whether at least two points of a line's image fall in the field of view and the image."""
    p_hat = np.cross(line_c.u, line_c.n)
    phi = np.linspace(-np.pi / 2, np.pi / 2, samples + 2)[1:-1]
    dirs = np.cos(phi)[:, None] * p_hat + np.sin(phi)[:, None] * line_c.u
    uv, visible = camera.project(dirs)
    return int(np.count_nonzero(visible & camera.in_image(uv))) >= 2
