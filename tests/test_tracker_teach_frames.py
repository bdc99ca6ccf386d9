"""Real time: the tracker takes the newest image, but never lets a teach frame's image give way to
a newer one (``TrackerService.supersedable``). A run's first images overtaking the last teach
image left s* untaught ("no teach frame arrived before the first run frame"), seen with a loaded
machine and with tracker+features+controller composed, the camera apart.

The runtime's real receive loop (``_Runner.receive``) and the real tracker are driven by a channel
already holding every frame (what a busy tracker finds waiting), so what is skipped does not
depend on when samples arrive."""

from __future__ import annotations

import numpy as np
from fake_channel import Channel, Sample, Session

from catavs.pipeline.arm import arm_task
from catavs.runtime import decode
from catavs.runtime.service import _Runner
from catavs.schemas import CameraInfo, CompressedImage, EdgeSites, FrameInfo, RawImage, Timestamp, View
from catavs.schemas.sim import pose_from_matrix
from catavs.services.camera import CameraParams, CameraService
from catavs.services.tracker import TrackerParams, TrackerService


def _frames(camera: CameraService, task) -> list:
    """Samples of 3 teach frames at the desired pose, then 5 run frames at the start pose."""
    T_run = np.linalg.inv(task.T_w_c0) @ task.T_w_o0
    out, t = [], 0
    for phase, n, T in (("teach", 3, task.T_c_o_star), ("run", 5, T_run)):
        for step in range(n):
            t += 1
            view = View(timestamp=Timestamp.from_ns(t * 5_000_000), step=step, phase=phase,
                        T_camera_scene=pose_from_matrix(T))
            out += [Sample(k, m) for k, m in camera.handle(camera.keys.view, view) if k != camera.keys.camera_info]
    return out


def _tracked(supersede_teach: bool) -> tuple[list[tuple[str, int]], dict]:
    camera = CameraService(CameraParams(scenario="arm-eye-in-hand", format="raw"))
    tracker = TrackerService(TrackerParams(scenario="arm-eye-in-hand"))
    if supersede_teach:  # the runtime's default answer: every image may give way (the old tracker)
        tracker.supersedable = lambda key, sample: True
    session = Session()
    runner = _Runner(tracker, session)
    runner.receive(Channel(_frames(camera, arm_task(camera.scenario))),
                   (FrameInfo, RawImage, CompressedImage, CameraInfo))
    sites = [decode(p, e, EdgeSites) for k, p, e in session.put if k == tracker.keys.sites]
    return [(m.phase, m.step) for m in sites], dict(runner.counters)


def test_teach_images_are_never_superseded_run_images_are():
    got, counters = _tracked(False)
    assert got == [("teach", 0), ("teach", 1), ("teach", 2), ("run", 4)]
    assert counters["superseded"] == 4 and counters["received"] == 16 and counters["dropped"] == 0


def test_without_the_rule_the_run_overtakes_the_teach_frames():
    """The failure the rule prevents: the same frames, every image allowed to give way."""
    got, counters = _tracked(True)
    assert got == [("run", 4)] and counters["superseded"] == 7
