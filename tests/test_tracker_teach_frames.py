"""Real time: the tracker takes the newest image, but never lets a teach frame's image give way to
a newer one (``TrackerService.supersedable``). A run's first images overtaking the last teach
image left s* untaught ("no teach frame arrived before the first run frame"), seen with a loaded
machine and with tracker+features+controller composed, the camera apart."""

from __future__ import annotations

import threading

import numpy as np
import zenoh
from zenoh_inbox import Inbox, running_service, status_when_received

from catavs.pipeline.arm import arm_task
from catavs.runtime import RouterProcess, decode, encode, zenoh_config
from catavs.schemas import EdgeSites, Timestamp, View
from catavs.schemas.sim import pose_from_matrix
from catavs.services.camera import CameraParams, CameraService
from catavs.services.tracker import TrackerParams, TrackerService

TIMEOUT = 30.0


class _GatedTracker(TrackerService):
    """The tracker, held on its first image until the test has put every other frame."""

    def __init__(self, params) -> None:
        super().__init__(params)
        self.gate, self.busy = threading.Event(), threading.Event()

    def handle(self, key, message):
        if key == self.keys.image and not self.busy.is_set():
            self.busy.set()
            assert self.gate.wait(TIMEOUT)
        return super().handle(key, message)


def _frames(camera: CameraService, task) -> list:
    """(key, message) of 3 teach frames at the desired pose, then 5 run frames at the start pose."""
    T_run = np.linalg.inv(task.T_w_c0) @ task.T_w_o0
    out, t = [], 0
    for phase, n, T in (("teach", 3, task.T_c_o_star), ("run", 5, T_run)):
        for step in range(n):
            t += 1
            view = View(timestamp=Timestamp.from_ns(t * 5_000_000), step=step, phase=phase,
                        T_camera_scene=pose_from_matrix(T))
            out += [(k, m) for k, m in camera.handle(camera.keys.view, view) if k != camera.keys.camera_info]
    return out


def _tracked(supersede_teach: bool) -> list[tuple[str, int]]:
    camera = CameraService(CameraParams(scenario="arm-eye-in-hand", format="raw"))
    tracker = _GatedTracker(TrackerParams(scenario="arm-eye-in-hand"))
    if supersede_teach:  # the runtime's default answer: every image may give way (the old tracker)
        tracker.supersedable = lambda key, sample: True
    frames = _frames(camera, arm_task(camera.scenario))
    ns = "t_teach_frames"
    with RouterProcess() as router, \
            zenoh.open(zenoh_config("client", connect=[router.endpoint], namespace=ns)) as session:
        sites = Inbox(session.declare_subscriber(tracker.keys.sites, zenoh.handlers.FifoChannel(256)), TIMEOUT)
        mine = Inbox(session.declare_subscriber(tracker.keys.camera_all, zenoh.handlers.FifoChannel(256)), TIMEOUT)
        with running_service(session, tracker, router.port, ns, TIMEOUT) as (status, _):
            pubs = {k: session.declare_publisher(k, congestion_control=zenoh.CongestionControl.BLOCK)
                    for k, _ in frames}

            def put(key, message):
                payload, enc = encode(message)
                pubs[key].put(payload, encoding=enc)

            put(*frames[0])
            put(*frames[1])
            assert tracker.busy.wait(TIMEOUT)  # busy with the first teach image
            for key, message in frames[2:]:
                put(key, message)
            for _ in frames:  # every frame reached this process's subscriber too
                mine.get()
            tracker.gate.set()
            final = status_when_received(status, len(frames))
            n_out = final.counters.get(f"published:{tracker.keys.sites}", 0)
            got = [sites.get() for _ in range(n_out)]
    got = [decode(s.payload.to_bytes(), str(s.encoding), EdgeSites) for s in got]
    return [(m.phase, m.step) for m in got]


def test_teach_images_are_never_superseded_run_images_are():
    assert _tracked(False) == [("teach", 0), ("teach", 1), ("teach", 2), ("run", 4)]


def test_without_the_rule_the_run_overtakes_the_teach_frames():
    """The failure the rule prevents: the same frames, every image allowed to give way."""
    assert _tracked(True) == [("teach", 0), ("run", 4)]
