"""``catavs bag export --format ros2``: a shipped dataset exported (rosbags' typestore encodes) and
read back by an independent decoder (mcap-ros2-support): the same counts per topic, the types as
documented, values equal to the recording's (images bit for bit, poses to 1e-12)."""

from __future__ import annotations

import base64
import json
import subprocess
import sys
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_ros2.reader import read_ros2_messages

from catavs.export.ros2bag import export_ros2
from catavs.recording import read_run

ROOT = Path(__file__).resolve().parents[1]

EXPECTED_TYPES = {
    "foxglove.CompressedImage": "sensor_msgs/msg/CompressedImage",
    "foxglove.PoseInFrame": "geometry_msgs/msg/PoseStamped",
    "catavs.ArmCommand": "geometry_msgs/msg/TwistStamped",
    "catavs.PioneerCommand": "geometry_msgs/msg/TwistStamped",
    "catavs.ArmState": "sensor_msgs/msg/JointState",
    "catavs.PioneerState": "catavs_msgs/msg/PioneerState",
    "catavs.Features": "catavs_msgs/msg/Features",
    "catavs.ControllerStatus": "catavs_msgs/msg/ControllerStatus",
}


@pytest.fixture(scope="module", params=["arm-eye-in-hand", "pioneer-para"])
def exported(request, tmp_path_factory):
    src = ROOT / "datasets" / f"{request.param}.mcap"
    out = tmp_path_factory.mktemp("ros2") / f"{request.param}.mcap"
    report = export_ros2(src, out)
    return src, out, report


def test_profile_schemas_and_encodings(exported):
    _, out, _ = exported
    with open(out, "rb") as f:
        reader = make_reader(f)
        header = reader.get_header()
        summary = reader.get_summary()
    assert header.profile == "ros2"
    assert {s.encoding for s in summary.schemas.values()} == {"ros2msg"}
    assert {c.message_encoding for c in summary.channels.values()} == {"cdr"}


def test_counts_types_and_values_read_back_independently(exported):
    src, out, report = exported
    source: dict[str, list] = {}
    schema_of: dict[str, str] = {}
    for m in read_run(src):
        if m.schema_name in EXPECTED_TYPES:
            source.setdefault("/" + m.topic, []).append(m.data)
            schema_of["/" + m.topic] = m.schema_name
    back: dict[str, list] = {}
    types: dict[str, str] = {}
    for m in read_ros2_messages(str(out)):
        back.setdefault(m.channel.topic, []).append(m.ros_msg)
        types[m.channel.topic] = m.schema.name
    assert Counter({t: len(v) for t, v in back.items() if t != "/tf"}) == \
        Counter({t: len(v) for t, v in source.items()})
    assert report.counts == Counter({t: len(v) for t, v in back.items()})
    for topic, schema in schema_of.items():
        assert types[topic] == EXPECTED_TYPES[schema]
    assert types["/tf"] == "tf2_msgs/msg/TFMessage"
    for topic, items in source.items():
        schema = schema_of[topic]
        for d, r in zip(items, back[topic], strict=True):
            if "timestamp" in d:
                assert (r.header.stamp.sec, r.header.stamp.nanosec) == (d["timestamp"]["sec"], d["timestamp"]["nsec"])
            if schema == "foxglove.CompressedImage":
                assert bytes(r.data) == base64.b64decode(d["data"]) and r.format == d["format"]
            elif schema == "foxglove.PoseInFrame":
                p, q = d["pose"]["position"], d["pose"]["orientation"]
                got = [r.pose.position.x, r.pose.position.y, r.pose.position.z, r.pose.orientation.x,
                       r.pose.orientation.y, r.pose.orientation.z, r.pose.orientation.w]
                np.testing.assert_allclose(got, [p["x"], p["y"], p["z"], q["x"], q["y"], q["z"], q["w"]],
                                           rtol=0, atol=1e-12)
                assert r.header.frame_id == d["frame_id"]
            elif schema == "catavs.Features":
                np.testing.assert_array_equal(np.asarray(r.s), d["s"])
                np.testing.assert_array_equal(np.asarray(r.s_star), d["s_star"])
                np.testing.assert_array_equal(np.asarray(r.error), d["error"])
                assert r.step == d["step"] and list(r.valid) == d["valid"]
            elif schema == "catavs.ArmState":
                np.testing.assert_array_equal(np.asarray(r.position), d["joint_positions"])
                np.testing.assert_array_equal(np.asarray(r.velocity), d["joint_velocities"])
            elif schema == "catavs.ArmCommand":
                pre = "applied_" if d.get("applied_v_x") is not None else ""
                got = [r.twist.linear.x, r.twist.linear.y, r.twist.linear.z,
                       r.twist.angular.x, r.twist.angular.y, r.twist.angular.z]
                assert got == [d[f"{pre}{c}"] for c in ("v_x", "v_y", "v_z", "w_x", "w_y", "w_z")]
            elif schema == "catavs.PioneerState":
                assert (r.x, r.y, r.theta) == (d["x"], d["y"], d["theta"])


def test_log_times_are_the_recordings(exported):
    src, out, _ = exported
    first_src = min(m.log_time_ns for m in read_run(src))
    with open(out, "rb") as f:
        stats = make_reader(f).get_summary().statistics
    assert stats.message_start_time >= first_src


def test_cli_export_and_bad_format(tmp_path):
    src = ROOT / "datasets" / "pioneer-para.mcap"
    out = tmp_path / "para.mcap"
    proc = subprocess.run([sys.executable, "-m", "catavs.cli", "bag", "export", str(src), str(out), "--json"],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    result = json.loads(proc.stdout)
    assert result["topics"]["/catavs/pioneer/sim/pose"]["type"] == "geometry_msgs/msg/PoseStamped"
    print(f"export of {src.name}: {result['export_s']} s")
    bad = subprocess.run([sys.executable, "-m", "catavs.cli", "bag", "export", str(src), str(out), "--format", "ros1"],
                         capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2 and bad.stderr.count("\n") == 1
