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
from catavs.schemas import CompressedImage, FrameInfo, RawImage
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


def _alive(port: int, names) -> None:
    with zenoh.open(zenoh_config("client", connect=[loopback(port)])) as s:
        wait_alive(s, names, threading.Event(), 60.0)


def test_supervisor_restarts_a_killed_service(tmp_path):
    events = []
    with Launch(_launch(free_port(), tmp_path / "r.mcap"), lambda *e: events.append(e)) as lx:
        _alive(lx.port, ["tracker", "recorder"])
        pid = lx.pid("tracker")
        subprocess.run(["kill", "-9", str(pid)], check=True)
        deadline = time.monotonic() + 60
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
        wait_for_router(port, 60)
        _alive(port, ["tracker", "recorder"])
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err
    assert "stopping" in err and err.count("stopped") >= 3  # tracker, recorder, router
    from catavs.runtime.bag import bag_info

    assert bag_info(tmp_path / "r.mcap")["finished"] is True
