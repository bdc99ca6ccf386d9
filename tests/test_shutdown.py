"""Signals and supervision (issue 12, items 1 and 3): SIGTERM to ``catavs up`` left the robot
running as an orphan; a SIGKILLed supervisor left every child behind; a dead router was not
noticed and stopping then hung. Real processes, a real-time arm on one host; every wait polls a
condition with a generous deadline (the machine may be loaded)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import psutil
import pytest
import yaml
import zenoh

from catavs.recording import pipeline_keys, read_run
from catavs.runtime.config import free_port, loopback, zenoh_config
from catavs.runtime.launch import LaunchFile, default_launch
from catavs.runtime.run import run_launch
from catavs.runtime.wire import decode
from catavs.schemas import ArmCommandMessage, Watchdog
from tests.zenoh_inbox import Inbox

pytestmark = pytest.mark.slow
KEYS = pipeline_keys("arm")


def _realtime_launch(tmp: Path, port: int) -> Path:
    services = [
        {"name": "camera", "service": "camera", "params": {"format": "jpeg", "init_every_frame": True}},
        {"name": "tracker", "service": "tracker"},
        {"name": "features", "service": "features"},
        {"name": "controller-arm", "service": "controller-arm",
         "params": {"on_loss": "hold", "feature_timeout_s": 2.0}},
        {"name": "simulator", "service": "simulator",
         "params": {"mode": "realtime", "watch": ["controller-arm"], "command_timeout_s": 2.0}},
        {"name": "recorder", "service": "recorder", "params": {"out": str(tmp / "run.mcap")}},
    ]
    path = tmp / "launch.yaml"
    path.write_text(yaml.safe_dump({"name": "rt", "router": {"port": port, "start_timeout_s": 60},
                                    "params": {"scenario": "arm-eye-in-hand"}, "services": services}))
    return path


def _up(launch: Path, tmp: Path) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "catavs.cli", "up", str(launch), "--log-dir", str(tmp / "logs")],
                            stderr=open(tmp / "up.err", "wb"), start_new_session=True)


def _descendants(pid: int) -> list[psutil.Process]:
    return psutil.Process(pid).children(recursive=True)


def _wait_gone(procs: list[psutil.Process], timeout_s: float = 60.0) -> list[psutil.Process]:
    _, alive = psutil.wait_procs(procs, timeout=timeout_s)
    return alive


def _moving(sample) -> bool:
    if str(sample.key_expr) != KEYS.command:
        return False
    c = decode(sample.payload.to_bytes(), str(sample.encoding), ArmCommandMessage)
    return any(abs(v) > 0 for v in (c.applied_v_x, c.applied_v_y, c.applied_v_z, c.applied_w_x, c.applied_w_y,
                                    c.applied_w_z))


def test_sigterm_of_up_stops_the_robot_first_and_leaves_nothing(tmp_path):
    port = free_port()
    up = _up(_realtime_launch(tmp_path, port), tmp_path)
    try:
        deadline = time.monotonic() + 180
        session = None
        while session is None:  # the router comes up in the supervisor's child
            try:
                session = zenoh.open(zenoh_config("client", connect=[loopback(port)]))
            except zenoh.ZError:
                assert time.monotonic() < deadline and up.poll() is None, (tmp_path / "up.err").read_text()
                time.sleep(0.2)  # retry interval of a deadline-bounded wait
        with session:
            inbox = Inbox(session.declare_subscriber("catavs/arm/sim/*", zenoh.handlers.FifoChannel(100_000)),
                          timeout_s=180)
            inbox.wait_for(_moving)  # the robot moves under the pipeline's commands
            children = _descendants(up.pid)
            assert len(children) >= 7  # six services and the router
            up.send_signal(signal.SIGTERM)
            assert up.wait(120) == 0, (tmp_path / "up.err").read_text()
            after = []
            while True:
                try:
                    after.append(inbox.get(timeout=1.0))
                except Exception:  # queue.Empty: nothing more
                    break
        dogs = [decode(s.payload.to_bytes(), str(s.encoding), Watchdog) for s in after
                if str(s.key_expr) == KEYS.watchdog]
        assert any(d.state == "stopped" and d.reason == "shutdown" for d in dogs), dogs
        commands = [s for s in after if str(s.key_expr) == KEYS.command]
        assert commands and not _moving(commands[-1])  # the last command the driver applied is zero
        assert not _wait_gone(children), "processes left behind"
        err = (tmp_path / "up.err").read_text()
        assert "stopped on SIGTERM" in err and "Traceback" not in err
        # the recording was finished (the recorder stopped last) and holds the shutdown
        recorded = [m for m in read_run(tmp_path / "run.mcap") if m.topic == KEYS.watchdog]
        assert any(m.data["reason"] == "shutdown" for m in recorded)
    finally:
        if up.poll() is None:
            os.killpg(up.pid, signal.SIGKILL)


def test_children_die_with_a_sigkilled_supervisor(tmp_path):
    port = free_port()
    up = _up(_realtime_launch(tmp_path, port), tmp_path)
    try:
        deadline = time.monotonic() + 180
        while len(_descendants(up.pid)) < 7:
            assert time.monotonic() < deadline and up.poll() is None, (tmp_path / "up.err").read_text()
            time.sleep(0.2)  # poll interval of a deadline-bounded wait
        children = _descendants(up.pid)
        os.kill(up.pid, signal.SIGKILL)
        up.wait(30)
        assert not _wait_gone(children), "children outlived their supervisor"
    finally:
        if up.poll() is None:
            os.killpg(up.pid, signal.SIGKILL)


def test_a_killed_router_is_restarted_and_the_run_converges(tmp_path):
    launch = default_launch("arm-eye-in-hand", record=None, camera_format="jpeg")
    data = launch.model_dump(mode="json")
    for s in data["services"]:
        if s["service"] == "simulator":
            s["params"]["resend_after_s"] = 3.0
    launch = LaunchFile.model_validate(data)
    killed = {}

    def during(lx, step):
        if step == 5 and not killed:
            killed["pid"] = lx.router.pid
            os.kill(lx.router.pid, signal.SIGKILL)

    run = run_launch(launch, "arm", during=during, timeout_s=600)
    assert killed
    assert run.end is not None and run.end.converged, run.end
    states = [(n, s) for _, n, s, _ in run.events if n == "router"]
    assert ("router", "exited") in states and ("router", "restarted") in states
