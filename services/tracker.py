"""tracker: images to edge sites per line (moving edges) or dot centres.

Subscribes ``catavs/<robot>/camera/*`` with ONE subscription, so each FrameInfo arrives before its
image; the FrameInfo gives the frame's step and phase and, on a (re)initialisation, what the
tracker starts from. An image with no FrameInfo of the same timestamp (a camera that does not send
them) is tracked as the next "run" frame. The calibration is the scenario's estimated camera.

What a FrameInfo offers to initialise from is used on the first frame of a phase (step 0), or when
the tracker has nothing to track from yet (a tracker restarted in the middle of a run, fed by a
camera with ``init_every_frame``); otherwise the tracker tracks. An image smaller than the
calibration (downsampled for the link: ``camera.scale``) is brought back to the calibrated size
before tracking.

Real time: the tracker takes the NEWEST image (``newest_only``: an image superseded by a newer
one waiting is skipped and counted, ``superseded:<image key>``, never queued; when the first
frame of a phase is skipped, the next image initialises from its offer; a teach frame's image is
never skipped: :meth:`TrackerService.supersedable`). The compiled
moving-edge kernels are compiled (or loaded from numba's cache) before the service declares its
liveliness; the time it took is logged and reported (status figure ``kernel_compile_s``). Each
output carries the frame's ``capture_ns`` (stamped here at receipt when the camera sent none).
"""

from __future__ import annotations

import logging
import time

import cv2
import numpy as np

from catavs.pipeline.tracking import DotTracks, TrackerStage
from catavs.runner.robots import robot_for
from catavs.runtime.service import Service
from catavs.runtime.wire import decode_image
from catavs.scenario import Scenario, cameras
from catavs.schemas import CameraInfo, CompressedImage, Dots, EdgeSites, FrameInfo, RawImage

from .common import ServiceParams

__all__ = ["TrackerParams", "TrackerService"]

log = logging.getLogger(__name__)


class TrackerParams(ServiceParams):
    pass


class TrackerService(Service):
    name = "tracker"

    def __init__(self, params: TrackerParams, scenario: Scenario | None = None) -> None:
        sc, _, self.keys = params.load(scenario)
        setup = robot_for(sc).image_setup(sc)
        self.camera = cameras(sc)[1]
        self.stage = TrackerStage(self.camera, setup.me_config, setup.n_dots, setup.spec.dot_search_px)
        self.inputs = [(self.keys.camera_all, (FrameInfo, RawImage, CompressedImage, CameraInfo))]
        self.outputs = [self.keys.dots if setup.n_dots is not None else self.keys.sites]
        self.newest_only = [self.keys.image]
        self._figures: dict[str, float] = {}
        if setup.n_dots is None and setup.me_config.kernels == "compiled":
            from catavs.image.me_jit import warm_up

            self._figures["kernel_compile_s"] = warm_up()
            log.info("tracker: moving-edge kernels ready in %.2f s", self._figures["kernel_compile_s"])
        self._info: FrameInfo | None = None
        self._start: FrameInfo | None = None
        self._next_step = 0
        self._phase: str | None = None  # the phase of the last frame tracked

    def _full_size(self, image: np.ndarray) -> np.ndarray:
        w, h = self.camera.width_px, self.camera.height_px
        if image.shape == (h, w):
            return image
        if image.shape[1] > w or abs(image.shape[0] * w / image.shape[1] - h) > w / image.shape[1]:
            raise ValueError(f"image {image.shape[1]}x{image.shape[0]}: not the calibrated {w}x{h} nor a scaled copy")
        return cv2.resize(image, (w, h), interpolation=cv2.INTER_LINEAR)

    def figures(self) -> dict[str, float]:
        return self._figures

    def supersedable(self, key: str, sample) -> bool:
        """A teach frame's image never gives way to a newer one: s* is taught from them, and a run's
        first images overtaking the last teach one left s* untaught ("no teach frame arrived before
        the first run frame", real time with a loaded machine or a composed pipeline). The FrameInfo
        handled last is that image's (one subscription: each FrameInfo arrives before its image)."""
        return self._info is None or self._info.phase != "teach"

    def handle(self, key: str, message) -> list:
        if isinstance(message, CameraInfo):
            return []
        if isinstance(message, FrameInfo):
            self._info = message
            if message.step == 0 and (message.init_s or message.init_marks_px):
                self._start = message  # a phase's first frame: used even if its image is superseded
            return []
        info, self._info = self._info, None
        if info is None or info.timestamp != message.timestamp:
            info = FrameInfo(timestamp=message.timestamp, step=self._next_step, phase="run", capture_ns=time.time_ns())
        self._next_step = info.step + 1
        start, self._start = self._start, None
        offer = start if start is not None and start is not info and start.phase == info.phase else info
        image = self._full_size(decode_image(message, (self.camera.width_px, self.camera.height_px)))
        # a phase's first frame, or the first one seen of a phase (its first views were superseded at the camera)
        init = info.step == 0 or info.phase != self._phase or not self.stage.initialised or offer is not info
        self._phase = info.phase
        init_s = np.array(offer.init_s).reshape(-1, 2) if offer.init_s and init else None
        init_marks = np.array(offer.init_marks_px).reshape(-1, 2) if offer.init_marks_px and init else None
        tracks = self.stage.process(image, init_s, init_marks)
        head = {"timestamp": info.timestamp, "step": info.step, "phase": info.phase, "capture_ns": info.capture_ns}
        if isinstance(tracks, DotTracks):
            return [(self.keys.dots, Dots.from_tracks(tracks, **head))]
        return [(self.keys.sites, EdgeSites.from_tracks(tracks, **head))]
