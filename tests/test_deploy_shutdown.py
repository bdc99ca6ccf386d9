"""SIGTERM of ``catavs deploy --host robot`` on the two-host deployment (issue 12, item 1): it
used to exit silently and leave its router, camera, driver and recorder running, the robot
following the base's commands for 8 s. Now the driver stops the robot within one watchdog period
(Watchdog "stopped: shutdown", zero velocity applied), every process of the robot's host ends
(none left in its network namespace), the black box is finished, and the supervisor exits 0.
Network namespaces as in tests/test_deploy.py (skipped, with the reason, where they cannot be
made); every wait is deadline-bounded (the machine may be loaded)."""

from __future__ import annotations

import math
import signal
import subprocess
import time

import psutil
import pytest

from catavs.deploy.example import write_manifest
from catavs.deploy.netns import Deployment, NetnsPair, skip_reason
from catavs.recording import bag_info, read_run

pytestmark = [pytest.mark.slow,
              pytest.mark.skipif(skip_reason() is not None, reason=f"network namespaces: {skip_reason()}")]

VEL = ("applied_v_x", "applied_v_y", "applied_v_z", "applied_w_x", "applied_w_y", "applied_w_z")


@pytest.fixture
def pair():
    p = NetnsPair()
    yield p
    p.close()


def _netns_pids(pair: NetnsPair, host: str) -> list[int]:
    out = subprocess.run(["ip", "netns", "pids", pair.ns[host]], capture_output=True, text=True, check=True)
    return [int(x) for x in out.stdout.split()]


def test_sigterm_of_deploy_robot_stops_the_robot_within_a_watchdog_period_and_leaves_nothing(pair, tmp_path):
    dep = Deployment(pair, write_manifest(tmp_path), tmp_path).start()
    robot = dep.procs["robot"]
    try:
        dep.wait_step(60, timeout_s=900, watchdog="running")  # servoing under the base's commands
        children = psutil.Process(robot.pid).children(recursive=True)
        assert len(children) >= 4  # the router, camera, simulator, black box
        in_ns = _netns_pids(pair, "robot")
        at_step = dep.robot_state()["step"]
        t_term = time.time_ns()
        robot.send_signal(signal.SIGTERM)
        code = robot.wait(300)
        robot_out = dep.output("robot")
        assert code == 0, robot_out
        assert "stopped on SIGTERM" in robot_out and "Traceback" not in robot_out
        _, alive = psutil.wait_procs(children, timeout=60)
        assert not alive, f"left behind: {alive}"
        assert _netns_pids(pair, "robot") == [], f"processes left in the robot's namespace (before: {in_ns})"
    finally:
        dep.stop()
    rec = tmp_path / "robot" / "robot.mcap"
    assert bag_info(rec)["finished"] is True  # the black box stopped last and finished its file
    messages = list(read_run(rec))
    dogs = [m.data for m in messages if m.topic == "catavs/arm/sim/watchdog"]
    (stop,) = [d for d in dogs if d["reason"] == "shutdown"]
    assert stop["state"] == "stopped" and stop is dogs[-1]
    cmds = {m.data["step"]: m.data for m in messages if m.topic == "catavs/arm/sim/command"}
    last = cmds[max(cmds)]
    assert all(last[f] == 0 for f in VEL), last  # the driver's last act: zero velocity
    assert max(cmds) <= stop["step"]  # nothing applied after it
    # within one watchdog period: the robot moved for at most command_timeout / dt ticks after SIGTERM
    moving_after = [k for k in range(at_step + 1, max(cmds) + 1) if k in cmds and any(cmds[k][f] != 0 for f in VEL)]
    assert len(moving_after) <= math.ceil(0.2 / 0.04), moving_after
    print(f"SIGTERM of deploy --host robot at step {at_step}: Watchdog 'stopped: shutdown' at step {stop['step']} "
          f"({(stop['wall_time_ns'] - t_term) / 1e6:.0f} ms after the signal), {len(moving_after)} moving ticks after "
          f"it, exit 0, {len(children)} child processes all gone")
