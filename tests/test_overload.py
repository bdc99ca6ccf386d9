"""Overload on the console (issue 12, item 10): a deployment starved of CPU dropped and staled its
frames, the robot stood still, and the console of ``catavs up`` / ``catavs deploy`` showed only
"running" (the reason was in simulator.log alone). Now the supervisor's console says
"overloaded: N frames dropped, latency X ms" and why the robot is stopped.

The monitor's rules on synthetic statuses first, then the real thing: ``catavs up`` of a real-time
arm whose tracker is frozen (SIGSTOP) for a while: frames pile up, the tracker skips them for the
newest once it runs again (counted ``superseded``), the driver stops the robot for want of
commands; the console of ``up`` says both."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import psutil
import pytest
import yaml
import zenoh

from catavs.recording import pipeline_keys
from catavs.runtime.config import free_port, loopback, zenoh_config
from catavs.runtime.overload import LoopMonitor
from catavs.runtime.wire import decode
from catavs.schemas import ArmCommandMessage, Timestamp, Watchdog
from catavs.schemas.runtime import ServiceStatus
from tests.zenoh_inbox import Inbox

KEYS = pipeline_keys("arm")


def _moving(sample) -> bool:
    c = decode(sample.payload.to_bytes(), str(sample.encoding), ArmCommandMessage)
    return any(abs(v) > 0 for v in (c.applied_v_x, c.applied_v_y, c.applied_v_z, c.applied_w_x, c.applied_w_y,
                                    c.applied_w_z))


def _st(name: str, superseded: int = 0, p99: float | None = None, p50: float | None = None) -> ServiceStatus:
    figures = {} if p99 is None else {"frame_to_command_ms_p99": p99, "frame_to_command_ms_p50": p50 or p99 / 2}
    return ServiceStatus(name=name, counters={"superseded": superseded, "received": 100}, state="running",
                         figures=figures)


def _wd(state: str, step: int, reason: str) -> Watchdog:
    return Watchdog(timestamp=Timestamp.from_ns(step * 40_000_000), step=step, state=state, reason=reason,
                    command_age_s=None, wall_time_ns=0)


def test_a_loop_that_keeps_up_says_nothing():
    m = LoopMonitor()
    lines = []
    for i in range(100):
        lines += m.status(_st("tracker"), i * 0.5) + m.status(_st("simulator", p99=35.0, p50=20.0), i * 0.5)
    assert lines == []


def test_dropped_frames_are_reported_with_the_latency_at_most_once_per_period():
    m = LoopMonitor(period_s=5.0)
    assert m.status(_st("simulator", p99=480.0, p50=300.0), 0.0) == ["overloaded: 0 frames dropped, latency 480 ms "
                                                                      "(frame->command p99; p50 300 ms)"]
    assert m.status(_st("tracker", superseded=7), 1.0) == []  # within the period: later
    assert m.status(_st("tracker", superseded=12), 4.9) == []
    (line,) = m.check(5.0)
    assert line == "overloaded: 12 frames dropped, latency 480 ms (frame->command p99; p50 300 ms), 12 in the last 5 s"


def test_drops_without_latency_figures_and_in_a_lockstep_run():
    m = LoopMonitor(realtime=False)
    assert m.status(_st("simulator", p99=5000.0), 0.0) == []  # lock-step: waiting is not overload
    (line,) = m.status(_st("tracker", superseded=3), 1.0)
    assert line.startswith("overloaded: 3 frames dropped, latency 5000 ms")
    fresh = LoopMonitor()
    assert fresh.status(_st("tracker", superseded=2), 0.0) == ["overloaded: 2 frames dropped, latency unknown "
                                                                "(no command timed yet)"]


def test_a_restarted_service_counts_from_zero_without_losing_or_double_counting():
    m = LoopMonitor(period_s=1.0)
    m.status(_st("tracker", superseded=10), 0.0)
    m.status(_st("tracker", superseded=10), 0.5)  # the same status again: nothing new
    m.status(_st("tracker", superseded=2), 2.0)  # restarted: 2 new ones
    m.status(_st("camera", superseded=1), 2.5)
    assert m.dropped == 13


def test_keeping_up_again_after_a_period_without_drops_and_with_a_low_latency():
    m = LoopMonitor(period_s=5.0)
    assert m.status(_st("tracker", superseded=4), 0.0)
    assert m.status(_st("simulator", p99=500.0), 6.0)  # slow: overloaded again
    m.status(_st("simulator", p99=50.0, p50=30.0), 12.0)
    assert m.check(12.0) == []  # calm from now...
    assert m.check(16.0) == []
    assert m.check(17.5) == ["keeping up again: no frame dropped for 6 s, latency 50 ms "
                             "(frame->command p99; p50 30 ms)"]
    assert m.check(30.0) == []  # said once


def test_a_stale_latency_is_reported_once_and_a_stopped_driver_neither_overloads_nor_calms():
    m = LoopMonitor(period_s=5.0)
    assert m.status(_st("simulator", p99=600.0), 0.0)  # a running driver, slow: reported
    for t in (1.0, 6.0, 11.0, 16.0):  # no new figure since: the same p99 is not news
        assert m.check(t) == []
    stopped = _st("simulator", p99=600.0).model_copy(update={"state": "stopped"})
    assert m.status(stopped, 20.0) == [] and m.check(40.0) == []  # its last figures: neither overload nor calm
    assert m.status(_st("simulator", p99=700.0), 41.0)[0].startswith("overloaded: 0 frames dropped, latency 700 ms")


def test_every_change_of_the_watchdog_says_why():
    m = LoopMonitor()
    assert m.watchdog_message(_wd("running", 0, "commands are back")) == ["robot moving again at step 0: commands "
                                                                          "are back"]
    assert m.watchdog_message(_wd("stopped", 130, "no command for 480 ms (timeout 200 ms)")) == [
        "robot stopped at step 130: no command for 480 ms (timeout 200 ms)"]
    assert m.watchdog_message(_wd("stopped", 131, "no command for 520 ms (timeout 200 ms)")) == []  # no change
    assert m.watchdog_message(_wd("running", 170, "commands are back")) == ["robot moving again at step 170: commands "
                                                                            "are back"]


def _realtime_launch(tmp: Path, port: int) -> Path:
    services = [
        {"name": "camera", "service": "camera", "params": {"format": "jpeg"}},
        {"name": "tracker", "service": "tracker"},
        {"name": "features", "service": "features"},
        {"name": "controller-arm", "service": "controller-arm", "params": {"on_loss": "hold",
                                                                             "feature_timeout_s": 30.0}},
        {"name": "simulator", "service": "simulator", "params": {"mode": "realtime", "command_timeout_s": 0.2}},
    ]
    path = tmp / "launch.yaml"
    path.write_text(yaml.safe_dump({"name": "rt", "router": {"port": port, "start_timeout_s": 120},
                                    "params": {"scenario": "arm-eye-in-hand"}, "services": services}))
    return path


def _wait_text(path: Path, pred, proc: subprocess.Popen, timeout_s: float) -> str:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        text = path.read_text(errors="replace") if path.exists() else ""
        if pred(text):
            return text
        assert proc.poll() is None, text
        time.sleep(0.2)  # poll interval of a deadline-bounded wait
    raise AssertionError(f"not seen in {timeout_s} s:\n{path.read_text(errors='replace')}")


def _service_pid(up: subprocess.Popen, name: str) -> int:
    for child in psutil.Process(up.pid).children(recursive=True):
        argv = child.cmdline()
        if "service" in argv and "--name" in argv and argv[argv.index("--name") + 1] == name:
            return child.pid
    raise AssertionError(f"no process for {name}")


@pytest.mark.slow
def test_a_frozen_tracker_makes_the_console_of_up_say_overloaded_and_why_the_robot_stopped(tmp_path):
    port = free_port()
    err = tmp_path / "up.err"
    up = subprocess.Popen([sys.executable, "-m", "catavs.cli", "up", str(_realtime_launch(tmp_path, port)),
                           "--log-dir", str(tmp_path / "logs")], stderr=open(err, "wb"), start_new_session=True)
    try:
        deadline = time.monotonic() + 600
        session = None
        while session is None:  # the router comes up in the supervisor's child
            try:
                session = zenoh.open(zenoh_config("client", connect=[loopback(port)]))
            except zenoh.ZError:
                assert time.monotonic() < deadline and up.poll() is None, err.read_text()
                time.sleep(0.2)  # retry interval of a deadline-bounded wait
        with session:
            inbox = Inbox(session.declare_subscriber(KEYS.command, zenoh.handlers.FifoChannel(100_000)), timeout_s=600)
            inbox.wait_for(_moving)  # servoing
            tracker = _service_pid(up, "tracker")
            os.kill(tracker, signal.SIGSTOP)
            try:  # frames pile up (the camera renders at 25 Hz), commands stop: the watchdog stops the robot
                _wait_text(err, lambda t: "robot stopped at step" in t, up, 300)
                time.sleep(1.5)  # the fault's length: a backlog of frames for the tracker
            finally:
                os.kill(tracker, signal.SIGCONT)
            text = _wait_text(err, lambda t: _dropped(t) > 0 and "robot moving again" in t
                              and re.search(r"frames dropped, latency \d+ ms", t), up, 300)
        up.send_signal(signal.SIGTERM)
        assert up.wait(120) == 0, err.read_text()
    finally:
        if up.poll() is None:
            os.killpg(up.pid, signal.SIGKILL)
    stopped = [line for line in text.splitlines() if "robot stopped at step" in line]
    assert "no command for" in stopped[0], stopped
    over = [line for line in text.splitlines() if "overloaded: " in line and _dropped(line) > 0]
    timed = [line for line in over if re.search(r"latency \d+ ms \(frame->command p99; p50 \d+ ms\)", line)]
    assert timed, over  # (before the first command, the latency is "unknown (no command timed yet)")
    print("\n".join(stopped[:1] + timed[:2]))


def _dropped(text: str) -> int:
    """The largest N of the "overloaded: N frames dropped" lines in ``text`` (0: none)."""
    return max([int(line.split("overloaded: ")[1].split(" frames dropped")[0]) for line in text.splitlines()
                if "overloaded: " in line and " frames dropped" in line] or [0])
