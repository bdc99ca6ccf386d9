"""Single-host authenticated mode (issue 12, item 5): on the loopback router anyone could
command the robot or end the run. With ``catavs up --auth`` the router takes only sessions with
a password and lets each put only on its service's own keys: a forged ControllerStatus or command
from another identity never reaches a subscriber, a process without a password cannot connect."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import zenoh

from catavs.recording import pipeline_keys
from catavs.runtime import RouterProcess
from catavs.runtime.auth import authenticated_launch
from catavs.runtime.config import free_port, loopback, zenoh_config
from catavs.runtime.launch import default_launch
from catavs.runtime.wire import encode
from catavs.schemas import ControllerStatus, FrameInfo, Timestamp
from catavs.services import REGISTRY
from tests.test_watchdogs import _cmd
from tests.zenoh_inbox import Inbox

KEYS = pipeline_keys("arm")
TS = Timestamp.from_ns(0)


def _status(text: str) -> ControllerStatus:
    return ControllerStatus(timestamp=TS, step=0, phase="run", mode="servo", error_norm=0.0, gain=0.1,
                            converged=True, status=text)


def _session(files: dict, name: str):
    return zenoh.open(zenoh.Config.from_json5(Path(files[name]).read_text()))


@pytest.mark.slow
def test_only_the_controller_may_end_the_run_and_strangers_cannot_connect(tmp_path):
    launch = default_launch("arm-eye-in-hand", record="run.mcap")
    port = free_port()
    options, probe = authenticated_launch(launch, port, tmp_path / "auth", REGISTRY)
    files = options["client_configs"]
    assert all(oct(Path(f).stat().st_mode)[-3:] == "600" for f in files.values())
    with RouterProcess(port, config_json5=options["router_json5"], probe_json5=probe):
        with pytest.raises(zenoh.ZError):  # no password: refused
            zenoh.open(zenoh_config("client", connect=[loopback(port)]))
        with zenoh.open(zenoh.Config.from_json5(probe)) as watcher, _session(files, "camera") as camera, \
                _session(files, "controller-arm") as controller:
            inbox = Inbox(watcher.declare_subscriber("catavs/**", zenoh.handlers.FifoChannel(1000)), timeout_s=60)
            seen = []

            def put(session, key, message):
                payload, enc = encode(message)
                session.put(key, payload, encoding=enc)

            # the camera's identity forges the controller's status and a command, then sends its own frame
            put(camera, KEYS.controller_status, _status("forged by the camera"))
            put(camera, KEYS.controller_command, _cmd(0))
            put(camera, KEYS.frame, FrameInfo(timestamp=TS, step=0, phase="run"))
            put(controller, KEYS.controller_status, _status("the controller's own"))
            while {KEYS.frame, KEYS.controller_status} - {k for k, _ in seen}:
                s = inbox.get()
                seen.append((str(s.key_expr), json.loads(s.payload.to_bytes()) if str(s.key_expr) != KEYS.frame
                             else None))
    statuses = [body["status"] for key, body in seen if key == KEYS.controller_status]
    assert statuses == ["the controller's own"]
    assert KEYS.controller_command not in [k for k, _ in seen]


@pytest.mark.slow
def test_up_auth_runs_the_pipeline_under_access_control(tmp_path):
    import subprocess
    import sys

    import yaml

    data = default_launch("arm-eye-in-hand", record=str(tmp_path / "run.mcap"), camera_format="jpeg",
                          max_steps=3).model_dump(mode="json")
    path = tmp_path / "launch.yaml"
    path.write_text(yaml.safe_dump(data))
    proc = subprocess.run([sys.executable, "-m", "catavs.cli", "up", str(path), "--auth", "--until-end", "--log-dir",
                           str(tmp_path / "logs")], capture_output=True, text=True, timeout=600)
    assert "run step limit reached after 3 steps" in proc.stderr, proc.stderr  # every service's traffic passed the ACL
    from catavs.recording import read_run

    assert sum(1 for m in read_run(tmp_path / "run.mcap") if m.topic == KEYS.controller_status) >= 3
