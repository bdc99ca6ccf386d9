"""camera: frames and calibration.

Sources (``source``):
* ``sim``: renders the scenario's scene at each View the simulator publishes (lock-step: one
  frame per view), through the TRUE camera, noise from the run's render stream; on the first frame
  of each phase it adds to the FrameInfo what the tracker initialises from.
* ``video:PATH`` / ``device:N``: ``cv2.VideoCapture`` frames at ``fps``, wall-clock timestamps.
* ``mcap:PATH``: the images of a recording, at ``fps``.
Images travel raw (``format: raw``, mono8, binary on the wire) or compressed (``jpeg``, ``png``),
optionally downsampled (``scale``; the tracker brings them back to the calibrated size).
The calibration published (CameraInfo) is the ESTIMATED camera, what the other stages use.
"""

from __future__ import annotations

import json
import logging
import time
from typing import Literal

import cv2
import numpy as np
from pydantic import Field

from catavs.errors import CatavsError, ScenarioError
from catavs.pipeline.camera import CameraStage
from catavs.pipeline.loop import initial_click
from catavs.pipeline.streams import render_rng
from catavs.runner.robots import robot_for
from catavs.runtime.service import Service
from catavs.runtime.wire import decode_image, encode_image
from catavs.scenario import Scenario, cameras
from catavs.schemas import CameraInfo, CompressedImage, FrameInfo, RawImage, Timestamp, View
from catavs.schemas.sim import matrix_from_pose

from .common import ServiceParams

log = logging.getLogger(__name__)

__all__ = ["CameraParams", "CameraService"]


class CameraParams(ServiceParams):
    source: str = Field("sim", description="sim, video:PATH, device:N or mcap:PATH.")
    format: Literal["raw", "jpeg", "png"] = "raw"
    jpeg_quality: int = Field(90, ge=1, le=100)
    fps: float = Field(30.0, gt=0, description="Frame rate of video, device and mcap sources.")
    scale: float = Field(1.0, gt=0, le=1, description="Downsample the images sent by this factor (a slow link).")
    init_every_frame: bool = Field(False, description="sim: offer the tracker its initialisation on every "
                                   "frame, not only the first of a phase (a restarted tracker picks up).")
    newest_view: bool = Field(False, description="sim, real time: render the newest View waiting, never a queue "
                              "of older ones (those are superseded, counted), as a camera shows the scene now.")


def camera_info(camera) -> CameraInfo:
    return CameraInfo(xi=camera.xi, K=camera.K.reshape(-1).tolist(), width=camera.width_px,
                      height=camera.height_px, max_view_angle_deg=float(np.degrees(camera.max_view_angle_rad)),
                      distortion=tuple(float(d) for d in camera.distortion))


class CameraService(Service):
    name = "camera"

    def __init__(self, params: CameraParams, scenario: Scenario | None = None) -> None:
        self.params = params
        sc, seed, self.keys = params.load(scenario)
        self.scenario = sc
        self.camera_true, self.camera_est = cameras(sc)
        self.outputs = [self.keys.camera_info, self.keys.frame, self.keys.image]
        self._capture = None
        self._step = 0
        self._phase: str | None = None  # the phase of the last view rendered
        if params.source == "sim":
            self.setup = robot_for(sc).image_setup(sc)
            self.stage = CameraStage(self.setup.scene, self.camera_true, self.camera_est, self.setup.spec,
                                     render_rng(seed), self.setup.lines_scene)
            self.inputs = [(self.keys.view, View)]
            if params.newest_view:  # a render slower than the driver's period must not queue views
                self.newest_only = [self.keys.view]
            from catavs.image.render_jit import warm_up  # the renderer's kernels: before the liveliness token

            log.info("camera: renderer kernels ready in %.2f s", warm_up())
        else:
            self.tick_period_s = 1.0 / params.fps
            self._open(params.source)

    def _open(self, source: str) -> None:
        kind, _, arg = source.partition(":")
        if kind == "video":
            self._capture = cv2.VideoCapture(arg)
        elif kind == "device":
            if not arg.isdigit():
                raise CatavsError(f"source {source!r}: device:N needs a device number")
            self._capture = cv2.VideoCapture(int(arg), cv2.CAP_V4L2)
        elif kind == "mcap":
            from catavs.recording import read_run

            classes = {c.SCHEMA_NAME: c for c in (RawImage, CompressedImage)}
            self._frames = (classes[m.schema_name].model_validate(m.data) for m in read_run(arg)
                            if m.schema_name in classes)
            return
        else:
            raise CatavsError(f"source {source!r}: use sim, video:PATH, device:N or mcap:PATH")
        if not self._capture.isOpened():
            raise CatavsError(f"source {source!r}: cannot open it")

    def supersedable(self, key: str, sample) -> bool:
        """Newest wins on the View (``newest_view``, or a process group that moved the tracker's
        newest-wins up here): a run's View gives way to a newer one, but never a teach View (s* is
        taught from the frames of the desired pose: every one is rendered) nor a phase's first View
        (``step`` 0: it carries the tracker's initialisation)."""
        try:
            view = json.loads(sample.payload.to_bytes())
            return view.get("phase") != "teach" and view.get("step") != 0
        except (ValueError, AttributeError):  # not a View: the runtime's decoding drops it, counted
            return True

    def image_message(self, image: np.ndarray, stamp: Timestamp):
        fmt = self.params.format
        if self.params.scale != 1.0:
            h, w = image.shape
            size = (max(1, round(w * self.params.scale)), max(1, round(h * self.params.scale)))
            image = cv2.resize(image, size, interpolation=cv2.INTER_AREA)
        return encode_image(image, stamp, fmt, self.params.jpeg_quality)

    def _offer(self, frame, T: np.ndarray) -> tuple[tuple, tuple]:
        """(init_s, init_marks_px) the tracker may initialise from at pose ``T`` (both empty when a
        line or a mark is not visible: the tracker waits for a frame that shows all). Lines: from
        the pose alone (``frame`` unused); dots: the marks visible in ``frame``."""
        try:
            s, marks = initial_click(self.stage, "lines" if self.setup.pairs is None else "dots", frame,
                                     self.setup.lines_scene.transformed(T))
        except ScenarioError:
            return (), ()
        return (() if s is None else tuple(s.reshape(-1).tolist()),
                () if marks is None else tuple(marks.reshape(-1).tolist()))

    def handle(self, key: str, view: View) -> list:
        T = matrix_from_pose(view.T_camera_scene)
        wanted, lines = view.step == 0 or self.params.init_every_frame, self.setup.pairs is None
        # the lines' offer needs only the pose: made before the render, it is not between the
        # frame's capture and its image leaving (1.2 ms at 1024x768 with four lines)
        init_s, init_marks = self._offer(None, T) if wanted and lines else ((), ())
        frame = self.stage.render(T)
        captured = time.time_ns()  # the frame exists: its capture stamp (frame-to-command latency)
        if wanted and not lines:
            init_s, init_marks = self._offer(frame, T)
        out = []
        if view.step == 0 or view.phase != self._phase:  # a phase's first frame (or first rendered: newest_view)
            out.append((self.keys.camera_info, camera_info(self.camera_est)))
        self._phase = view.phase
        out.append((self.keys.frame, FrameInfo(timestamp=view.timestamp, step=view.step, phase=view.phase,
                                               init_s=init_s, init_marks_px=init_marks, capture_ns=captured)))
        out.append((self.keys.image, self.image_message(frame.image, view.timestamp)))
        return out

    def tick(self) -> list:
        if self._capture is None:  # mcap source
            msg = next(self._frames, None)
            if msg is None:
                self.done = True
                return []
            image = decode_image(msg)
        else:
            ok, image = self._capture.read()
            if not ok:
                self.done = True
                return []
            image = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY) if image.ndim == 3 else image
        stamp = Timestamp.from_ns(time.time_ns())
        out = [(self.keys.camera_info, camera_info(self.camera_est))] if self._step == 0 else []
        out += [(self.keys.frame, FrameInfo(timestamp=stamp, step=self._step, phase="run", capture_ns=stamp.to_ns())),
                (self.keys.image, self.image_message(image, stamp))]
        self._step += 1
        return out

    def on_stop(self) -> list:
        if self._capture is not None:
            self._capture.release()
        return []
