"""The live view: a real WebSocket client (the ``websockets`` library, subprotocol
foxglove.websocket.v1, not the server's classes) against ``catavs view`` during a replay; every
decoded message validates against the schema the server advertised, and each foxglove.* one
against Foxglove's published JSON schemas (tests/data/foxglove_schemas). Also the scene builder on
a shipped dataset, the image scaling, and the shipped layout."""

from __future__ import annotations

import asyncio
import json
import os
import struct
import subprocess
import sys
import threading
import time
from functools import cache
from pathlib import Path

import jsonschema
import numpy as np
import pytest

from catavs.camera import CentralCamera
from catavs.lines import PluckerLine
from catavs.recording import read_run
from catavs.runtime.config import free_port
from catavs.runtime.replay import replay
from catavs.runtime.router import RouterProcess
from catavs.schemas.runtime import MESSAGE_REGISTRY
from catavs.view.images import scale_annotations
from catavs.view.layout import SHIPPED, layout_json
from catavs.view.scene import SceneBuilder, line_image_px

ROOT = Path(__file__).resolve().parents[1]
DATA = Path(__file__).resolve().parent / "data" / "foxglove_schemas"
DATASET = ROOT / "datasets" / "arm-eye-in-hand.mcap"


@cache
def published_validator(schema_name: str):
    """A validator of Foxglove's published schema for ``schema_name`` (built once: validate() rebuilds)."""
    schema = json.loads((DATA / f"{schema_name}.json").read_text())
    return jsonschema.validators.validator_for(schema)(schema)


def check_published(schema_name: str, data: dict) -> None:
    if schema_name.startswith("foxglove."):
        published_validator(schema_name).validate(data)


# --- the scene builder --------------------------------------------------------------------------

def feed_dataset(path: Path, robot: str, every: int = 1) -> dict[str, list]:
    builder = SceneBuilder(robot)
    out: dict[str, list] = {}
    for m in read_run(path):
        cls = MESSAGE_REGISTRY.get(m.schema_name)
        if cls is None or "/camera/image" in m.topic:
            continue
        for topic, message in builder.feed(m.topic.split("/", 2)[2], cls.model_validate(m.data)):
            out.setdefault(topic, []).append(message)
    return out


@pytest.mark.parametrize("dataset, robot", [("arm-eye-in-hand", "arm"), ("pioneer-para", "pioneer")])
def test_derived_messages_validate_against_published_schemas(dataset, robot):
    out = feed_dataset(ROOT / "datasets" / f"{dataset}.mcap", robot)
    assert set(out) == {f"catavs/{robot}/view/{t}" for t in ("tf", "scene", "annotations", "calibration")}
    for messages in out.values():
        for message in messages[::7] + messages[-1:]:
            check_published(message.SCHEMA_NAME, json.loads(message.model_dump_json()))
    frames = {(t.parent_frame_id, t.child_frame_id) for m in out[f"catavs/{robot}/view/tf"] for t in m.transforms}
    if robot == "arm":  # UR10 eye-in-hand: world -> base -> flange -> camera, and the target
        assert {("world", "base"), ("base", "flange"), ("flange", "camera"), ("world", "target"),
                ("world", "camera_desired")} <= frames
    else:
        assert {("world", "base"), ("base", "camera")} <= frames
    annotations = out[f"catavs/{robot}/view/annotations"]
    assert annotations and all(a.points for a in annotations)


def test_arm_transforms_chain_to_the_recorded_camera_pose():
    """world -> base -> flange -> camera composes to the true camera pose of the same step."""
    from catavs.schemas.sim import matrix_from_pose

    builder = SceneBuilder("arm")
    chain, poses = {}, {}
    for m in read_run(DATASET):
        cls = MESSAGE_REGISTRY.get(m.schema_name)
        if cls is None or "/camera/image" in m.topic:
            continue
        msg = cls.model_validate(m.data)
        kind = m.topic.split("/", 2)[2]
        if kind == "sim/pose":
            poses[msg.timestamp.to_ns()] = msg.to_matrix()
        for _, out in builder.feed(kind, msg):
            if out.SCHEMA_NAME == "foxglove.FrameTransforms" and len(out.transforms) == 3:
                T = np.eye(4)
                for tf in out.transforms:
                    T = T @ matrix_from_pose(type("P", (), {"position": tf.translation, "orientation": tf.rotation}))
                chain[out.transforms[0].timestamp.to_ns()] = T
    common = sorted(set(chain) & set(poses))
    assert len(common) > 100
    for t in common:
        np.testing.assert_allclose(chain[t], poses[t], atol=1e-6)


def test_line_image_lies_on_the_line_conic():
    """Each annotated pixel lifts to a sphere point on the line's interpretation plane (n . X = 0)."""
    rng = np.random.default_rng(3)
    K = np.array([[300.0, 0, 320], [0, 300.0, 240], [0, 0, 1]])
    camera = CentralCamera(xi=0.8, K=K, width_px=640, height_px=480)
    from catavs.features import normal_from_features

    for _ in range(50):
        P = rng.normal(size=3) + np.array([0, 0, 1.0])
        line = PluckerLine.from_point_direction(P[None], rng.normal(size=(1, 3)))
        n = line.n[0] / np.linalg.norm(line.n[0])
        n = n if n[2] > 0 else -n
        if n[2] < 1e-3:  # a line through the optical axis: n_z = 0, s undefined (its own branch elsewhere)
            continue
        s = n[:2] / n[2]
        runs = line_image_px(s[None], camera)[0]
        assert np.allclose(normal_from_features(s), n)
        for run in runs:
            X, ok = camera.lift(run)
            assert ok.all()
            np.testing.assert_allclose(X @ n, 0.0, atol=1e-9)


def test_annotations_scale_with_the_image():
    data = {"points": [{"points": [{"x": 10.0, "y": 4.0}]}], "circles": [{"position": {"x": 2.0, "y": 6.0},
            "diameter": 8.0}], "texts": []}
    out = scale_annotations(data, 0.5)
    assert out["points"][0]["points"] == [{"x": 5.0, "y": 2.0}]
    assert out["circles"][0]["position"] == {"x": 1.0, "y": 3.0} and out["circles"][0]["diameter"] == 4.0


def test_shipped_layout_is_generated():
    assert SHIPPED.read_text() == layout_json()
    layout = json.loads(SHIPPED.read_text())
    text = json.dumps(layout)
    for topic in ("catavs/arm/camera/image", "catavs/arm/view/annotations", "catavs/arm/view/scene",
                  "catavs/arm/controller/features.error[0]", "catavs/arm/sim/command.applied_v_x",
                  "catavs/arm/sim/state.translation_error_m"):
        assert topic in text


def test_view_layout_command_writes_the_layout(tmp_path):
    out = tmp_path / "layout.json"
    proc = subprocess.run([sys.executable, "-m", "catavs.cli", "view", "--layout", str(out)],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert json.loads(out.read_text()) == json.loads(SHIPPED.read_text())


def test_view_refuses_a_bad_image_scale():
    proc = subprocess.run([sys.executable, "-m", "catavs.cli", "view", "--image-scale", "3", "--router-port",
                           str(free_port())], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    assert proc.stderr.strip().count("\n") == 0 and "error" in proc.stderr


# --- a real WebSocket client ----------------------------------------------------------------------

WANTED = {"catavs/arm/camera/image", "catavs/arm/sim/pose", "catavs/arm/controller/features",
          "catavs/arm/view/scene", "catavs/arm/view/annotations", "catavs/arm/view/tf",
          "catavs/arm/view/calibration"}


PROTOCOLS = ["foxglove.sdk.v1", "foxglove.websocket.v1"]


async def foxglove_client(ws_port: int, deadline_s: float, stop: threading.Event,
                          subscribe: threading.Event | None = None) -> tuple[dict, dict]:
    """Connect, subscribe to the WANTED channels advertised (once ``subscribe`` is set, if given),
    collect decoded messages."""
    import websockets

    channels, received = {}, {}
    # foxglove-sdk's server (since it replaced foxglove-websocket, 2025) names the Foxglove WebSocket
    # protocol v1 "foxglove.sdk.v1" and answers 400 to a client offering only the older
    # "foxglove.websocket.v1"; the frames are the same. Offer both, as Foxglove's app does.
    async with websockets.connect(f"ws://127.0.0.1:{ws_port}", subprotocols=PROTOCOLS, max_size=None) as ws:
        assert ws.subprotocol == "foxglove.sdk.v1"
        subs: dict[int, int] = {}
        end = time.monotonic() + deadline_s
        while time.monotonic() < end and not (stop.is_set() and all(received.get(t) for t in WANTED)):
            if subscribe is None or subscribe.is_set():
                new = []
                for ch in channels.values():
                    if ch["topic"] in WANTED and ch["id"] not in subs.values():
                        sub_id = len(subs) + 1
                        subs[sub_id] = ch["id"]
                        new.append({"id": sub_id, "channelId": ch["id"]})
                if new:
                    await ws.send(json.dumps({"op": "subscribe", "subscriptions": new}))
            try:
                frame = await asyncio.wait_for(ws.recv(), timeout=0.5)
            except asyncio.TimeoutError:
                continue
            if isinstance(frame, str):
                op = json.loads(frame)
                if op["op"] == "advertise":
                    for ch in op["channels"]:
                        channels[ch["id"]] = ch
                elif op["op"] == "status" and "unknown channel" in op.get("message", ""):
                    # foxglove-sdk 0.30 can advertise a channel created while a client connects
                    # before it accepts subscriptions to it: subscribe again
                    channel_id = int(op["message"].rsplit(":", 1)[1])
                    await asyncio.sleep(0.1)
                    sub_id = len(subs) + 1
                    subs[sub_id] = channel_id
                    again = [{"id": sub_id, "channelId": channel_id}]
                    await ws.send(json.dumps({"op": "subscribe", "subscriptions": again}))
                continue
            opcode = frame[0]
            if opcode != 1:  # message data: opcode, uint32 subscription id, uint64 log time, payload
                continue
            sub_id, _log_time = struct.unpack_from("<IQ", frame, 1)
            ch = channels[subs[sub_id]]
            received.setdefault(ch["topic"], []).append(json.loads(frame[13:]))
    return channels, received


@pytest.mark.slow
def test_websocket_client_during_a_replay(tmp_path):
    ws_port = free_port()
    with RouterProcess() as router:
        env = {**os.environ, "PYTHONUNBUFFERED": "1"}
        view = subprocess.Popen([sys.executable, "-m", "catavs.cli", "view", "--port", str(ws_port),
                                 "--router-port", str(router.port), "--image-rate", "5"],
                                stderr=subprocess.PIPE, text=True, env=env)
        try:
            line = view.stderr.readline()
            assert "live view on ws://127.0.0.1:" in line, line
            stop, subscribe = threading.Event(), threading.Event()
            result: dict = {}

            def client() -> None:
                result["out"] = asyncio.run(foxglove_client(ws_port, 90.0, stop, subscribe))

            thread = threading.Thread(target=client)
            thread.start()
            time.sleep(0.5)  # the client's connection
            # A first pass makes the viewer create and advertise every channel; the client subscribes
            # after it (foxglove-sdk 0.30 may refuse a subscription to a channel while it is being
            # advertised), and the next pass delivers; the client ends once every wanted channel has.
            replay(DATASET, router.port, rate=0)
            time.sleep(1.0)
            subscribe.set()
            replay(DATASET, router.port, rate=1.0)
            stop.set()
            for _ in range(3):  # more passes only while a wanted channel has delivered nothing yet
                if not thread.is_alive():
                    break
                replay(DATASET, router.port, rate=1.0)
            thread.join(timeout=120)
        finally:
            view.terminate()
            view.wait(timeout=30)
    channels, received = result["out"]
    assert WANTED <= set(received), sorted(received)
    by_topic = {ch["topic"]: ch for ch in channels.values()}
    for topic in WANTED:
        ch = by_topic[topic]
        assert ch["encoding"] == "json" and ch["schemaEncoding"] == "jsonschema"
        advertised = json.loads(ch["schema"])
        validator = jsonschema.validators.validator_for(advertised)(advertised)
        for data in received[topic]:
            validator.validate(data)
            check_published(ch["schemaName"], data)
    assert by_topic["catavs/arm/camera/image"]["schemaName"] == "foxglove.CompressedImage"
    assert by_topic["catavs/arm/view/scene"]["schemaName"] == "foxglove.SceneUpdate"
    assert by_topic["catavs/arm/view/annotations"]["schemaName"] == "foxglove.ImageAnnotations"
    # images throttled (5 Hz at most, of the dataset's 25 Hz stream: a limit far enough below the
    # stream that a replay slowed by a loaded machine still exceeds it) and scaled by 0.5
    import cv2

    frame = received["catavs/arm/camera/image"][0]
    import base64

    pixels = cv2.imdecode(np.frombuffer(base64.b64decode(frame["data"]), np.uint8), cv2.IMREAD_UNCHANGED)
    assert pixels.shape[:2] == (384, 512)
    assert len(received["catavs/arm/camera/image"]) < len(received["catavs/arm/controller/features"])


def test_quaternion_matches_scipy_on_every_branch():
    """quaternion_xyzw against scipy: random rotations, and ones near each of Shepperd's branches
    (trace largest; x, y or z largest: rotations by ~pi about each axis), and the identity."""
    from scipy.spatial.transform import Rotation

    from catavs.view.scene import quaternion_xyzw

    rng = np.random.default_rng(7)
    cases = list(Rotation.random(300, random_state=rng).as_matrix())
    for axis in np.eye(3):
        for angle in (np.pi, np.pi - 1e-9, np.pi - 1e-3):
            cases.append(Rotation.from_rotvec(angle * (axis + 1e-4 * rng.normal(size=3))).as_matrix())
    cases.append(np.eye(3))
    for R in cases:
        q = np.array(quaternion_xyzw(R))
        q_ref = Rotation.from_matrix(R).as_quat()
        q_ref = q_ref if q_ref[3] >= 0 else -q_ref
        assert abs(np.linalg.norm(q) - 1.0) < 1e-12
        np.testing.assert_allclose(Rotation.from_quat(q).as_matrix(), R, atol=1e-9)
        if q_ref[3] > 1e-6:  # away from w = 0 the sign convention makes them equal
            np.testing.assert_allclose(q, q_ref, atol=1e-9)


def test_annotations_rounded_for_the_live_view():
    data = {"points": [{"points": [{"x": 10.123456, "y": 4.987654}]}], "circles": [], "texts": []}
    assert scale_annotations(data, 0.5, decimals=1)["points"][0]["points"] == [{"x": 5.1, "y": 2.5}]
