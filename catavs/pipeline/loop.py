"""The closed loop in one process, written once for every robot: teach s* at the desired pose,
then per step measure s at the plant's pose, ask the controller, move the plant, test the end.

The robot's side is a :class:`RobotLoop` (the arm's :class:`catavs.runner.arm.ArmLoop`, the
Pioneer's :class:`catavs.runner.pioneer.PioneerLoop`), chosen once from the scenario's kind by the
registry :mod:`catavs.runner.robots`. ``catavs sim`` (:func:`catavs.runner.simulate`) and the
in-process benchmark (``catavs bench loop``) run :func:`run_loop`.

What the stages share here, once each:

* :data:`TEACH_FRAMES` and :func:`measurers`: s* is measured at the desired pose through the same
  measurement model as s, without noise (teach by showing); for images, the desired image tracked
  the same way, :data:`TEACH_FRAMES` frames averaged;
* :func:`initial_click`: the trackers are initialised on the first frame from what the
  measurement model predicts at that pose (the features of the lines, or the marks' centres: what
  a user's initial click provides);
* :class:`ImageMeasurer`: the camera, tracker and feature stages chained (``--features image``).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from catavs.camera import CentralCamera
from catavs.errors import ScenarioError
from catavs.image.me import MEConfig
from catavs.image.render import Frame, Scene
from catavs.lines import PluckerLine
from catavs.measurement import FeatureMeasurer, FeatureMode
from catavs.scenario import ArmScenario, PioneerScenario, RenderSpec

from .camera import CameraStage
from .estimate import FeatureStage
from .scene import ImageSetup
from .tracking import TrackerStage

__all__ = ["TEACH_FRAMES", "ImageMeasurer", "LoopStep", "RobotLoop", "StageTimer", "image_measurer",
           "initial_click", "measurers", "run_loop", "summary_head", "teach"]

#: Frames of the desired image tracked and averaged to teach s* (image features); the simulator
#: service's default ``teach_frames``.
TEACH_FRAMES = 5

#: ``timer[stage]`` collects the durations (s) of the stages of each step (``render``, ``track``,
#: ``features``, ``control``, ``step``): the in-process benchmark's figures.
StageTimer = dict[str, list[float]]


def initial_click(camera: CameraStage, tracker_kind: str, frame: Frame, lines_c: PluckerLine
                  ) -> tuple[np.ndarray | None, np.ndarray | None]:
    """(init_s (k, 2) or None, init_marks (m, 2) px or None) for a tracker's first ``frame``: the
    marks' centres (dot tracker) or the features the model predicts for ``lines_c`` (lines in the
    camera frame). Raises ScenarioError when a mark or a line is not visible."""
    if tracker_kind == "dots":
        if not frame.marks_visible.all():
            raise ScenarioError("image features: a mark is not visible in the first frame")
        return None, frame.marks_px
    init_s = camera.predict(lines_c)
    if not np.isfinite(init_s).all():
        raise ScenarioError("image features: a line is not visible in the first frame")
    return init_s, None


class ImageMeasurer:
    """Render, track, estimate: the camera, tracker and feature stages of :mod:`catavs.pipeline`
    chained in one process. ``pairs`` set: the scene's marks define the lines (dot tracker);
    otherwise its strips are tracked with the moving-edge tracker. ``average_frames`` > 1 tracks
    that many frames of the same pose and averages s (teaching s* from a desired image).
    ``timer``: the stages' durations are appended to it (:data:`StageTimer`)."""

    def __init__(self, scene: Scene, camera_true: CentralCamera, camera_est: CentralCamera,
                 spec: RenderSpec, rng: np.random.Generator, pairs: list[tuple[int, int]] | None = None,
                 me_config: MEConfig | None = None, average_frames: int = 1,
                 lines_scene: PluckerLine | None = None, timer: StageTimer | None = None) -> None:
        self.camera = CameraStage(scene, camera_true, camera_est, spec, rng, lines_scene)
        self.tracker = TrackerStage(camera_est, me_config, None if pairs is None else len(scene.marks),
                                    spec.dot_search_px)
        self.features = FeatureStage(camera_est, me_config, pairs)
        self.average_frames = average_frames
        self.last_frame: Frame | None = None
        self.timer = timer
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
            est = self._estimate_frame(lines_c, T_camera_scene)
            s, valid, used = est.s, est.valid, est.n_sites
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

    def _estimate_frame(self, lines_c: PluckerLine, T_camera_scene: np.ndarray):
        t0 = time.perf_counter()
        frame = self.camera.render(T_camera_scene)
        self.last_frame = frame
        init_s = init_marks = None
        if not self._started:  # the first frame: a user's initial click
            init_s, init_marks = initial_click(self.camera, self.tracker.kind, frame, lines_c)
            self._started = True
        t1 = time.perf_counter()
        tracks = self.tracker.process(frame.image, init_s, init_marks)
        t2 = time.perf_counter()
        est = self.features.estimate(tracks)
        if self.timer is not None:
            t3 = time.perf_counter()
            for name, dt in (("render", t1 - t0), ("track", t2 - t1), ("features", t3 - t2)):
                self.timer.setdefault(name, []).append(dt)
        return est


def image_measurer(setup: ImageSetup, camera_true: CentralCamera, camera_est: CentralCamera,
                   rng: np.random.Generator, average_frames: int = 1, timer: StageTimer | None = None
                   ) -> ImageMeasurer:
    """The in-process ``--features image`` measurer of an image set-up
    (:func:`catavs.runner.robots.Robot.image_setup`)."""
    return ImageMeasurer(setup.scene, camera_true, camera_est, setup.spec, rng, pairs=setup.pairs,
                         me_config=setup.me_config, average_frames=average_frames, timer=timer)


def measurers(scenario: ArmScenario | PioneerScenario, mode: FeatureMode, setup: Callable[[], ImageSetup],
              camera_true: CentralCamera, camera_est: CentralCamera, rng: np.random.Generator,
              timer: StageTimer | None = None) -> tuple:
    """(teach, run) measurers of ``scenario`` in ``mode``: the teaching one without noise (images:
    :data:`TEACH_FRAMES` frames averaged), the run's with the scenario's noise from ``rng`` (the
    render stream). ``setup`` gives the image set-up (called for ``image`` only)."""
    f = scenario.features
    if mode is FeatureMode.IMAGE:
        image = setup()
        return (image_measurer(image, camera_true, camera_est, rng, TEACH_FRAMES),
                image_measurer(image, camera_true, camera_est, rng, timer=timer))
    return (FeatureMeasurer(camera_true, camera_est, mode, f.step_px, 0.0, fit=f.fit),
            FeatureMeasurer(camera_true, camera_est, mode, f.step_px, f.amplitude_px(), rng, f.fit))


def teach(measurer, lines_scene: PluckerLine, T_camera_scene_star: np.ndarray, normals: bool = False
          ) -> tuple[np.ndarray, np.ndarray]:
    """(s* (k, d), valid (k,)): the teaching ``measurer`` at the desired pose
    ``T_camera_scene_star`` (4, 4); ``normals``: the unit normals (the ``sphere`` set)."""
    fn = measurer.measure_normals if normals else measurer.measure
    s_star, valid, _ = fn(lines_scene.transformed(T_camera_scene_star), T_camera_scene_star)
    return s_star, valid


def summary_head(result, **after_kind) -> dict:
    """The first fields of every run's JSON summary (``catavs sim --json``), ``after_kind`` (a
    robot's own, e.g. the arm's configuration) after ``kind``; ``result`` an Arm/PioneerRunResult."""
    return {"scenario": result.scenario.name, "kind": result.scenario.kind, **after_kind,
            "features": result.feature_mode, "seed": result.seed, "converged": bool(result.converged),
            "status": result.status, "tracking_losses": result.tracking_losses, "iterations": int(result.t_s.size)}


@dataclass(frozen=True)
class LoopStep:
    """A controller's answer to one measured step: the command (None: the run stops, ``status``
    says why), whether the run converged with it (the controller's own test)."""

    command: object | None
    status: str
    converged: bool = False


class RobotLoop(Protocol):
    """One robot's run in one process: its plant's view, its controller, its plant's motion."""

    lines_scene: PluckerLine  # the scene's lines (scene frame)
    budget: int  # steps allowed

    def view(self, step: int) -> tuple[np.ndarray, PluckerLine] | str:
        """(T_camera_scene (4, 4), the lines in the camera frame) at the plant's pose, or a
        status sentence when the plant cannot be seen from there (the run stops)."""

    def control(self, step: int, s_k: np.ndarray, valid: np.ndarray, T_camera_scene: np.ndarray) -> LoopStep:
        """The controller's answer to the measured ``s_k`` (k, d), ``valid`` (k,)."""

    def apply(self, step: int, answer: LoopStep) -> None:
        """Move the plant under ``answer.command`` for one period; record the step."""

    def end_of_run(self, step: int) -> str | None:
        """After step ``step`` was applied: the status when the run ends there (else None)."""

    def progress_error(self, answer: LoopStep) -> float:
        """The error the progress shows after ``answer`` was applied."""


def run_loop(robot: RobotLoop, measure: Callable, progress: Callable[[int, int, float], None] | None = None,
             timer: StageTimer | None = None) -> tuple[str, bool, int]:
    """Run ``robot`` to its end with ``measure(lines_c, T_camera_scene) -> (s, valid, used)``:
    (status, converged, steps applied). ``progress(step, budget, error)`` after every step."""
    n = robot.budget
    for step in range(n):
        t0 = time.perf_counter()
        view = robot.view(step)
        if isinstance(view, str):
            return view, False, step
        T_camera_scene, lines_c = view
        s_k, valid, _ = measure(lines_c, T_camera_scene)
        t1 = time.perf_counter()
        answer = robot.control(step, s_k, valid, T_camera_scene)
        t2 = time.perf_counter()
        if answer.command is None:
            return answer.status, False, step
        robot.apply(step, answer)
        if timer is not None:
            timer.setdefault("control", []).append(t2 - t1)
            timer.setdefault("step", []).append(time.perf_counter() - t0)
        if progress is not None:
            progress(step + 1, n, robot.progress_error(answer))
        if answer.converged:
            return answer.status, True, step + 1
        ended = robot.end_of_run(step)
        if ended is not None:
            return ended, False, step + 1
    return "step limit reached", False, n
