"""``--features image``: s measured from rendered images, closing the loop through the trackers.

Per step: render the scene with the TRUE camera at the current pose
(:func:`catavs.image.render.render`), track it — line images with the moving-edge tracker
(:mod:`catavs.image.me`), or the target's white marks with the dot tracker
(:mod:`catavs.image.dots`), lines then defined by pairs of marks — and estimate s with the
ESTIMATED camera. The trackers are initialised on the first frame from the features the
measurement model predicts at that pose (what a user's initial click provides), and re-initialise
themselves after a loss.
"""

from __future__ import annotations

import numpy as np

from catavs.camera import CentralCamera
from catavs.errors import ScenarioError
from catavs.image.me import MEConfig
from catavs.image.render import Frame, Mark, Scene, Strip
from catavs.lines import PluckerLine
from catavs.pipeline.camera import CameraStage
from catavs.pipeline.estimate import FeatureStage
from catavs.pipeline.tracking import TrackerStage
from catavs.scenario import RenderSpec


def line_scene(lines_o: PluckerLine, spec: RenderSpec, surface_normal=None) -> Scene:
    """Strips along every line (scene frame = the lines' frame)."""
    return Scene(
        strips=tuple(Strip(lines_o[i], spec.strip_width_m, spec.strip_extent_m, spec.intensity, surface_normal)
                     for i in range(len(lines_o))),
        background=spec.background,
    )


def mark_scene(marks_m: np.ndarray, spec: RenderSpec) -> Scene:
    """White disks at the marks (scene frame = the target frame)."""
    return Scene(marks=tuple(Mark(tuple(m), spec.mark_radius_m) for m in marks_m), background=spec.background)


class ImageMeasurer:
    """Render, track, estimate: the camera, tracker and feature stages of :mod:`catavs.pipeline`
    chained in one process. ``pairs`` set: the scene's marks define the lines (dot tracker);
    otherwise its strips are tracked with the moving-edge tracker. ``average_frames`` > 1 tracks
    that many frames of the same pose and averages s (teaching s* from a desired image)."""

    def __init__(self, scene: Scene, camera_true: CentralCamera, camera_est: CentralCamera,
                 spec: RenderSpec, rng: np.random.Generator, pairs: list[tuple[int, int]] | None = None,
                 me_config: MEConfig | None = None, average_frames: int = 1,
                 lines_scene: PluckerLine | None = None) -> None:
        self.camera = CameraStage(scene, camera_true, camera_est, spec, rng, lines_scene)
        self.tracker = TrackerStage(camera_est, me_config, None if pairs is None else len(scene.marks),
                                    spec.dot_search_px)
        self.features = FeatureStage(camera_est, me_config, pairs)
        self.average_frames = average_frames
        self.last_frame: Frame | None = None
        self._started = False

    @property
    def lost_events(self) -> int:
        return self.tracker.lost_events

    def measure(self, lines_c: PluckerLine, T_camera_scene: np.ndarray
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """s (k, 2), valid (k,), points used (k,) from the image at ``T_camera_scene``; the lines
        in the camera frame (``lines_c``) only serve to initialise the trackers."""
        acc, ok, used = [], None, None
        for _ in range(self.average_frames):
            s, valid, used = self._measure_frame(lines_c, T_camera_scene)
            acc.append(s)
            ok = valid if ok is None else ok & valid
        return (acc[0] if len(acc) == 1 else np.mean(acc, axis=0)), ok, used

    def measure_normals(self, lines_c: PluckerLine, T_camera_scene: np.ndarray
                        ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Unit normals n (k, 3) (sign arbitrary, n_z = 0 included), valid (k,), points used (k,)
        from the image at ``T_camera_scene``: the ``sphere`` feature set's measurement. Averaged
        frames are oriented like the first before averaging."""
        acc, ok, used = [], None, None
        for _ in range(self.average_frames):
            est = self._estimate_frame(lines_c, T_camera_scene)
            n = est.n if not acc else np.where(np.sum(est.n * acc[0], axis=1, keepdims=True) < 0, -est.n, est.n)
            acc.append(n)
            ok = est.n_valid if ok is None else ok & est.n_valid
            used = est.n_sites
        n = acc[0] if len(acc) == 1 else np.mean(acc, axis=0)
        n = n / np.linalg.norm(n, axis=1, keepdims=True)
        return n, ok, used

    def _measure_frame(self, lines_c: PluckerLine, T_camera_scene: np.ndarray):
        est = self._estimate_frame(lines_c, T_camera_scene)
        return est.s, est.valid, est.n_sites

    def _estimate_frame(self, lines_c: PluckerLine, T_camera_scene: np.ndarray):
        frame = self.camera.render(T_camera_scene)
        self.last_frame = frame
        init_s = init_marks = None
        if not self._started:  # the first frame: a user's initial click
            if self.tracker.kind == "dots":
                if not frame.marks_visible.all():
                    raise ScenarioError("image features: a mark is not visible in the first frame")
                init_marks = frame.marks_px
            else:
                init_s = self.camera.predict(lines_c)
                if not np.isfinite(init_s).all():
                    raise ScenarioError("image features: a line is not visible in the first frame")
            self._started = True
        return self.features.estimate(self.tracker.process(frame.image, init_s, init_marks))
