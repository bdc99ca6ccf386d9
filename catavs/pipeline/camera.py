"""The camera stage in simulation: the scene rendered through the TRUE camera at a pose
(:func:`catavs.image.render.render`), with the ground truth a tracker is initialised from.

``expected_s`` are the features the measurement model predicts at that pose (true camera draws,
estimated camera reads: what a user's initial click on the lines gives); ``marks_px`` the
projected mark centres (the dot tracker's initial click).
"""

from __future__ import annotations

import numpy as np

from catavs.camera import CentralCamera
from catavs.image.render import Frame, RenderOptions, Scene, render
from catavs.lines import PluckerLine
from catavs.measurement import FeatureMeasurer, FeatureMode
from catavs.scenario import RenderSpec

__all__ = ["CameraStage"]


class CameraStage:
    """Renders ``scene`` (frame: the scene's, e.g. the target) with ``camera_true``; noise from
    ``rng`` (the run's render stream). ``lines_scene``: the scene's lines (strips), for
    :meth:`expected_s`."""

    def __init__(self, scene: Scene, camera_true: CentralCamera, camera_est: CentralCamera,
                 spec: RenderSpec, rng: np.random.Generator, lines_scene: PluckerLine | None = None) -> None:
        self.scene, self.camera_true, self.camera_est = scene, camera_true, camera_est
        self.options = RenderOptions(spec.blur_sigma_px, spec.noise_sigma)
        self.rng, self.lines_scene = rng, lines_scene
        self._predictor = FeatureMeasurer(camera_true, camera_est, FeatureMode.EXACT)

    def render(self, T_camera_scene: np.ndarray) -> Frame:
        """One frame (H, W) uint8 at ``T_camera_scene`` (4, 4), with its ground truth."""
        return render(self.scene, self.camera_true, T_camera_scene, self.options, self.rng)

    def expected_s(self, T_camera_scene: np.ndarray) -> np.ndarray:
        """(k, 2) predicted features of the scene's lines at ``T_camera_scene`` (NaN: not seen)."""
        if self.lines_scene is None:
            raise ValueError("expected_s needs the scene's lines")
        return self.predict(self.lines_scene.transformed(T_camera_scene))

    def predict(self, lines_c: PluckerLine) -> np.ndarray:
        """(k, 2) predicted features of lines given in the camera frame (NaN: not seen)."""
        s, seen, _ = self._predictor.measure(lines_c)
        return np.where(seen[:, None], s, np.nan)
