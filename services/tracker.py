"""tracker: images to edge sites per line (moving edges) or dot centres.

Subscribes ``catavs/<robot>/camera/*`` with ONE subscription, so each FrameInfo arrives before its
image; the FrameInfo gives the frame's step and phase and, on a (re)initialisation, what the
tracker starts from. An image with no FrameInfo of the same timestamp (a camera that does not send
them) is tracked as the next "run" frame. The calibration is the scenario's estimated camera.
"""

from __future__ import annotations

import numpy as np

from catavs.pipeline.scene import scenario_image_setup
from catavs.pipeline.tracking import DotTracks, TrackerStage
from catavs.runtime.service import Service
from catavs.scenario import cameras
from catavs.schemas import CameraInfo, CompressedImage, Dots, EdgeSites, FrameInfo, RawImage

from .common import ServiceParams, frame_image

__all__ = ["TrackerParams", "TrackerService"]


class TrackerParams(ServiceParams):
    pass


class TrackerService(Service):
    name = "tracker"

    def __init__(self, params: TrackerParams) -> None:
        sc, _, self.keys = params.load()
        setup = scenario_image_setup(sc)
        self.stage = TrackerStage(cameras(sc)[1], setup.me_config, setup.n_dots, setup.spec.dot_search_px)
        self.inputs = [(self.keys.camera_all, (FrameInfo, RawImage, CompressedImage, CameraInfo))]
        self.outputs = [self.keys.dots if setup.n_dots is not None else self.keys.sites]
        self._info: FrameInfo | None = None
        self._next_step = 0

    def handle(self, key: str, message) -> list:
        if isinstance(message, CameraInfo):
            return []
        if isinstance(message, FrameInfo):
            self._info = message
            return []
        info, self._info = self._info, None
        if info is None or info.timestamp != message.timestamp:
            info = FrameInfo(timestamp=message.timestamp, step=self._next_step, phase="run")
        self._next_step = info.step + 1
        image = frame_image(message)
        init_s = np.array(info.init_s).reshape(-1, 2) if info.init_s else None
        init_marks = np.array(info.init_marks_px).reshape(-1, 2) if info.init_marks_px else None
        tracks = self.stage.process(image, init_s, init_marks)
        head = {"timestamp": info.timestamp, "step": info.step, "phase": info.phase}
        if isinstance(tracks, DotTracks):
            c = np.where(tracks.found[:, None], tracks.centres, 0.0)
            return [(self.keys.dots, Dots(**head, u_px=c[:, 0].tolist(), v_px=c[:, 1].tolist(),
                                          found=tracks.found.tolist()))]
        sites = [np.asarray(p).reshape(-1, 2) for p in tracks.sites]
        allp = np.concatenate(sites) if sites else np.zeros((0, 2))
        n = np.where(tracks.valid[:, None], np.nan_to_num(tracks.n), 0.0)
        return [(self.keys.sites, EdgeSites(**head, counts=[len(p) for p in sites], u_px=allp[:, 0].tolist(),
                                            v_px=allp[:, 1].tolist(), n=n.reshape(-1).tolist(),
                                            valid=tracks.valid.tolist(), status=[str(x) for x in tracks.status]))]
