"""Services driven directly (no Zenoh): the camera's other sources, the simulator's real-time
mode; and the supervisor: restart after kill -9, Ctrl-C of `catavs up`."""

from __future__ import annotations

import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import cv2
import numpy as np
import pytest
import zenoh

from catavs.errors import CatavsError
from catavs.runtime.config import free_port, loopback, zenoh_config
from catavs.runtime.launch import Launch, LaunchFile
from catavs.runtime.router import wait_for_router
from catavs.runtime.service import wait_alive
from catavs.schemas import CompressedImage, FrameInfo, RawImage, View
from catavs.services.camera import CameraParams, CameraService
from catavs.services.simulator import SimulatorParams, SimulatorService

DATASET = Path(__file__).resolve().parent.parent / "datasets" / "pioneer-para.mcap"


def _kinds(outputs):
    return [type(m).__name__ for _, m in outputs]


def test_camera_from_a_recording_and_a_video_file(tmp_path):
    cam = CameraService(CameraParams(scenario="pioneer-para", source=f"mcap:{DATASET}", format="png"))
    first, second = cam.tick(), cam.tick()
    assert _kinds(first) == ["CameraInfo", "FrameInfo", "CompressedImage"] and _kinds(second) == ["FrameInfo",
                                                                                                   "CompressedImage"]
    assert second[0][1].step == 1 and second[1][1].format == "png"
    video = tmp_path / "v.avi"
    w = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 10, (64, 48))
    for i in range(3):
        w.write(np.full((48, 64, 3), 40 * i, np.uint8))
    w.release()
    cam = CameraService(CameraParams(scenario="pioneer-para", source=f"video:{video}", format="raw"))
    frames = [cam.tick() for _ in range(4)]
    images = [m for out in frames for _, m in out if isinstance(m, RawImage)]
    assert len(images) == 3 and images[0].width == 64 and images[0].encoding == "mono8"
    assert cam.done and frames[-1] == []  # the video ended: the service asks to stop
    with pytest.raises(CatavsError, match="cannot open"):
        CameraService(CameraParams(source=f"video:{tmp_path / 'none.avi'}"))
    with pytest.raises(CatavsError, match="device:N"):
        CameraService(CameraParams(source="device:front"))
    with pytest.raises(CatavsError, match="use sim"):
        CameraService(CameraParams(source="ftp:x"))


def test_camera_sim_source_initialises_the_tracker_on_the_first_frame_of_each_phase():
    cam = CameraService(CameraParams(scenario="pioneer-para", format="jpeg"))
    sim = SimulatorService(SimulatorParams(scenario="pioneer-para"))
    view = sim.on_start()[1][1]
    out = cam.handle("", view)
    info = next(m for _, m in out if isinstance(m, FrameInfo))
    assert len(info.init_s) == 2 and isinstance(out[-1][1], CompressedImage)
    later = cam.handle("", view.model_copy(update={"step": 1}))
    assert next(m for _, m in later if isinstance(m, FrameInfo)).init_s == ()


def _launch(port: int, out: Path) -> LaunchFile:
    return LaunchFile.model_validate({
        "name": "t", "router": {"port": port}, "params": {"scenario": "pioneer-para"},
        "restart": {"policy": "on-failure", "max_restarts": 2, "backoff_s": 0.1},
        "services": [{"name": "tracker", "service": "tracker"}, {"name": "recorder", "service": "recorder",
                                                                  "params": {"out": str(out)}}]})


#: deadlines only (a loaded machine, a first numba compile in the tracker: minutes), never timings
DEADLINE_S = 600.0


def _alive(port: int, names) -> None:
    with zenoh.open(zenoh_config("client", connect=[loopback(port)])) as s:
        wait_alive(s, names, threading.Event(), DEADLINE_S)


def test_supervisor_restarts_a_killed_service(tmp_path):
    events = []
    with Launch(_launch(free_port(), tmp_path / "r.mcap"), lambda *e: events.append(e)) as lx:
        _alive(lx.port, ["tracker", "recorder"])
        pid = lx.pid("tracker")
        subprocess.run(["kill", "-9", str(pid)], check=True)
        deadline = time.monotonic() + DEADLINE_S
        while not any(e[0] == "tracker" and e[1] == "restarted" for e in events):
            assert time.monotonic() < deadline, events
            lx.poll()
            time.sleep(0.05)  # supervision period
        assert lx.pid("tracker") not in (None, pid)
        _alive(lx.port, ["tracker"])
    assert ("tracker", "exited", "code -9; restarting in 0.10 s") in events


def test_catavs_up_stops_everything_on_ctrl_c(tmp_path):
    import yaml

    port = free_port()
    path = tmp_path / "l.yaml"
    path.write_text(yaml.safe_dump(_launch(port, tmp_path / "r.mcap").model_dump(mode="json")))
    proc = subprocess.Popen([sys.executable, "-m", "catavs.cli", "up", str(path)], stderr=subprocess.PIPE, text=True)
    try:
        wait_for_router(port, DEADLINE_S)
        _alive(port, ["tracker", "recorder"])
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=DEADLINE_S)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err
    assert "stopped on SIGINT" in err and err.count("stopped") >= 3  # tracker, recorder, router
    from catavs.recording import bag_info

    assert bag_info(tmp_path / "r.mcap")["finished"] is True


def test_images_downsampled_for_the_link_are_tracked_at_the_calibrated_size():
    from catavs.schemas import EdgeSites
    from catavs.services.tracker import TrackerParams, TrackerService

    sim = SimulatorService(SimulatorParams(scenario="arm-eye-in-hand"))
    view = next(m for _, m in sim.on_start() if isinstance(m, View))
    results = {}
    for scale in (1.0, 0.5):
        camera = CameraService(CameraParams(scenario="arm-eye-in-hand", format="raw", scale=scale))
        out = camera.handle("", view)
        (image,) = [m for _, m in out if isinstance(m, RawImage)]
        assert (image.width, image.height) == (round(1024 * scale), round(768 * scale))
        tracker = TrackerService(TrackerParams(scenario="arm-eye-in-hand"))
        for _, m in out:
            if isinstance(m, (FrameInfo, RawImage)):
                sites = tracker.handle("", m)
        (msg,) = [m for _, m in sites if isinstance(m, EdgeSites)]
        assert all(msg.valid)
        results[scale] = np.array(msg.n).reshape(-1, 3)
    # the same interpretation planes from the half-size image, to a fraction of a degree
    cos = np.abs(np.sum(results[1.0] * results[0.5], axis=1))
    assert np.degrees(np.arccos(np.clip(cos, -1, 1))).max() < 0.5


def test_a_tracker_started_mid_run_initialises_from_the_camera_offer():
    from catavs.schemas import EdgeSites
    from catavs.services.tracker import TrackerParams, TrackerService

    sim = SimulatorService(SimulatorParams(scenario="arm-eye-in-hand", teach_frames=0))
    view = next(m for _, m in sim.on_start() if isinstance(m, View)).model_copy(update={"step": 7})
    for every, valid in ((False, False), (True, True)):
        camera = CameraService(CameraParams(scenario="arm-eye-in-hand", format="raw", init_every_frame=every))
        tracker = TrackerService(TrackerParams(scenario="arm-eye-in-hand"))
        out = camera.handle("", view)
        (info,) = [m for _, m in out if isinstance(m, FrameInfo)]
        assert bool(info.init_s) is every
        tracker.handle("", info)
        image = next(m for _, m in out if isinstance(m, RawImage))
        if not valid:  # nothing to start from: refused (the runner counts it as a handler error)
            with pytest.raises(CatavsError, match="no initialisation"):
                tracker.handle("", image)
            continue
        (msg,) = [m for _, m in tracker.handle("", image) if isinstance(m, EdgeSites)]
        assert all(msg.valid)
