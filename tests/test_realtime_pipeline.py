"""The pipelined real-time loop's pieces: newest-wins subscriptions (a slow stage takes the newest
frame, skipped ones counted, the other messages of the backlog still handled in order), status
figures, capture stamps carried from the frame to the command and timed by the driver."""

from __future__ import annotations

import threading
import time

import pytest
import zenoh
from zenoh_inbox import Inbox, running_service, status_when_received

from catavs.runtime import RouterProcess, Service, encode, topic, zenoh_config
from catavs.schemas import FrameInfo, RawImage, Timestamp

TIMEOUT_S = 20.0
IMG, INFO, OUT = topic("test", "nw", "image"), topic("test", "nw", "frame"), topic("test", "nw", "out")


def image(step: int) -> RawImage:
    return RawImage(timestamp=Timestamp.from_ns(step), frame_id="camera", width=4, height=1, encoding="mono8", step=4,
                    data=bytes([step % 256] * 4))


class Slow(Service):
    """Blocks on its first image until ``gate`` is set; records what it handled."""

    name = "slow"
    inputs = [(IMG.rsplit("/", 1)[0] + "/*", (RawImage, FrameInfo))]
    outputs = [OUT]
    newest_only = [IMG]

    def __init__(self) -> None:
        self.gate, self.first, self.seen = threading.Event(), threading.Event(), []

    def handle(self, key, message):
        self.seen.append((key, message.step if isinstance(message, FrameInfo) else message.timestamp.to_ns()))
        if key == IMG and not self.first.is_set():
            self.first.set()
            assert self.gate.wait(TIMEOUT_S)
        return []

    def figures(self):
        return {"answer": 42.0, "not_finite": float("nan")}  # the NaN is left out of the status


@pytest.fixture(scope="module")
def router():
    with RouterProcess() as r:
        yield r


def test_newest_wins_skips_superseded_images_and_keeps_the_rest_in_order(router):
    ns, svc = "t_newest", Slow()
    with zenoh.open(zenoh_config("client", connect=[router.endpoint], namespace=ns)) as session:
        mine = Inbox(session.declare_subscriber(IMG, zenoh.handlers.FifoChannel(256)), TIMEOUT_S)
        with running_service(session, svc, router.port, ns, TIMEOUT_S) as (status, result):
            pubs = {k: session.declare_publisher(k, congestion_control=zenoh.CongestionControl.BLOCK)
                    for k in (IMG, INFO)}
            payload, enc = encode(image(0))
            pubs[IMG].put(payload, encoding=enc)
            assert svc.first.wait(TIMEOUT_S)  # the service is busy with frame 0
            for k in range(1, 11):
                for key, msg in ((INFO, FrameInfo(timestamp=Timestamp.from_ns(k), step=k, phase="run")),
                                 (IMG, image(k))):
                    payload, enc = encode(msg)
                    pubs[key].put(payload, encoding=enc)
            for _ in range(11):  # every image reached this process's subscriber too
                mine.get()
            svc.gate.set()
            final = status_when_received(status, 21)
    infos = [v for k, v in svc.seen if k == INFO]
    images = [v for k, v in svc.seen if k == IMG]
    assert infos == list(range(1, 11))  # every FrameInfo, in order
    assert images[0] == 0 and images[-1] == 10 and images == sorted(images)  # the newest last, none twice
    skipped = final.counters.get("superseded", 0)
    assert skipped == 11 - len(images) and skipped >= 1
    assert final.counters.get(f"superseded:{ns}/{IMG}", final.counters.get(f"superseded:{IMG}", 0)) == skipped
    assert final.figures == {"answer": 42.0}
    assert result["superseded"] == skipped


def test_the_driver_times_commands_from_their_frames_capture():
    """The simulator (driver) stamps each command carrying capture_ns with its latency and
    reports p50/p99 figures; a command without a stamp is applied, not timed."""
    from catavs.schemas import ArmCommandMessage
    from catavs.services.simulator import SimulatorParams, SimulatorService

    sim = SimulatorService(SimulatorParams(scenario="arm-eye-in-hand"))
    assert sim.figures() == {}
    stamp = time.time_ns() - 5_000_000  # a frame captured 5 ms ago
    cmd = ArmCommandMessage(timestamp=Timestamp.from_ns(0), step=0, frame="camera", v_x=0.0, v_y=0.0, v_z=0.0,
                            w_x=0.0, w_y=0.0, w_z=0.0, gain=0.1, saturated=False, rank=6, condition_number=1.0,
                            capture_ns=stamp)
    sim.handle(sim.keys.controller_command, cmd)
    assert sim.command.frame_to_command_ms >= 5.0
    sim.handle(sim.keys.controller_command, cmd.model_copy(update={"capture_ns": None}))
    assert sim.command.frame_to_command_ms is None
    f = sim.figures()
    assert f["commands_timed"] == 1 and f["frame_to_command_ms_p50"] >= 5.0
    assert f["frame_to_command_ms_p99"] >= f["frame_to_command_ms_p50"]
    executed = sim._apply(cmd.model_copy(update={"frame_to_command_ms": 7.5}))[0][1]
    assert executed.frame_to_command_ms == 7.5 and executed.applied_v_x is not None


def test_stages_carry_the_capture_stamp():
    """camera -> tracker -> features -> controller, driven by hand in one process (lock-step
    messages): every output carries the camera's capture_ns."""
    from catavs.pipeline.arm import arm_task
    from catavs.schemas import View
    from catavs.schemas.sim import pose_from_matrix
    from catavs.services.camera import CameraParams, CameraService
    from catavs.services.features import FeaturesParams, FeaturesService
    from catavs.services.tracker import TrackerParams, TrackerService

    cam = CameraService(CameraParams(scenario="arm-eye-in-hand"))
    trk = TrackerService(TrackerParams(scenario="arm-eye-in-hand"))
    fea = FeaturesService(FeaturesParams(scenario="arm-eye-in-hand"))
    assert trk.figures()["kernel_compile_s"] >= 0.0
    T = arm_task(cam.scenario).T_c_o_star
    view = View(timestamp=Timestamp.from_ns(0), step=0, phase="teach", T_camera_scene=pose_from_matrix(T))
    before = time.time_ns()
    out = dict((k, m) for k, m in cam.handle(cam.keys.view, view))
    info, img = out[cam.keys.frame], out[cam.keys.image]
    assert before <= info.capture_ns <= time.time_ns()
    assert trk.handle(cam.keys.frame, info) == []
    (key, sites), = trk.handle(cam.keys.image, img)
    assert sites.capture_ns == info.capture_ns
    (key, est), = fea.handle(key, sites)
    assert est.capture_ns == info.capture_ns and all(est.valid)
