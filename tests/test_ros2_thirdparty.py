"""A third-party pure-Python rmw_zenoh client, zenoh-ros2-sdk (PyPI), against our ROS 2 node on a
loopback router: it receives our TwistStamped commands, we receive its Image frames (its keys,
attachment and CDR), and its `ros2 topic list` equivalent (liveliness discovery) sees our node's
publisher and subscription with their types.

Offline caveat: the SDK fetches .msg definitions with git at run time; here the definitions are
given to it by hand (written from the ROS 2 .msg files, below) and the type hashes from the
published Jazzy table, so nothing is fetched. Its CDR is rosbags' too: the CDR cross-check with an
independent implementation is tests/test_ros2_cdr.py (pycdr2)."""

from __future__ import annotations

import json
import time

import numpy as np
import pytest
import zenoh

from catavs.ros2 import messages as M
from catavs.ros2.node import RosNode
from catavs.runtime.config import zenoh_config
from catavs.runtime.router import RouterProcess

sdk = pytest.importorskip("zenoh_ros2_sdk")

MSGS = {  # the ROS 2 .msg definitions, written by hand
    "builtin_interfaces/msg/Time": "int32 sec\nuint32 nanosec\n",
    "std_msgs/msg/Header": "builtin_interfaces/Time stamp\nstring frame_id\n",
    "geometry_msgs/msg/Vector3": "float64 x\nfloat64 y\nfloat64 z\n",
    "geometry_msgs/msg/Twist": "Vector3 linear\nVector3 angular\n",
    "geometry_msgs/msg/TwistStamped": "std_msgs/Header header\nTwist twist\n",
    "sensor_msgs/msg/Image": "std_msgs/Header header\nuint32 height\nuint32 width\nstring encoding\n"
                             "uint8 is_bigendian\nuint32 step\nuint8[] data\n",
}
PUBLISHED = {  # Jazzy's hashes as published (see tests/test_ros2_wire.py)
    "geometry_msgs/msg/TwistStamped": "RIHS01_5f0fcd4f81d5d06ad9b4c4c63e3ea51b82d6ae4d0558f1d475229b1121db6f64",
    "sensor_msgs/msg/Image": "RIHS01_d31d41a9a4c4bc8eae9be757b0beed306564f7526c88ea6a4588fb9582527d47",
}


def _until(predicate, timeout_s=10.0):
    deadline = time.monotonic() + timeout_s
    while not (value := predicate()):
        assert time.monotonic() < deadline, "timed out"
        time.sleep(0.05)  # poll interval of a deadline-bounded wait
    return value


def test_zenoh_ros2_sdk_hears_our_commands_and_we_hear_its_images(tmp_path, monkeypatch):
    with RouterProcess(timeout_s=30.0) as router:
        cfg = tmp_path / "session.json5"  # the SDK's session: client of our loopback router, no scouting
        cfg.write_text(json.dumps({"mode": "client", "connect": {"endpoints": [router.endpoint]},
                                   "listen": {"endpoints": []},
                                   "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}}}))
        monkeypatch.setenv("ZENOH_SESSION_CONFIG_URI", str(cfg))
        sdk.ZenohSession._instance = None
        theirs = sdk.ZenohSession.get_instance("127.0.0.1", router.port)
        try:
            for ros_type, text in MSGS.items():
                theirs.register_message_type(text, ros_type)
            heard = []
            sub = sdk.ROS2Subscriber(topic="/ur/servo_node/delta_twist_cmds", msg_type=M.TWIST_STAMPED,
                                     callback=heard.append, router_ip="127.0.0.1", router_port=router.port,
                                     msg_definition=MSGS[M.TWIST_STAMPED], type_hash=PUBLISHED[M.TWIST_STAMPED])
            pub = sdk.ROS2Publisher(topic="/ur/camera/image_raw", msg_type=M.IMAGE, router_ip="127.0.0.1",
                                    router_port=router.port, msg_definition=MSGS[M.IMAGE],
                                    type_hash=PUBLISHED[M.IMAGE])
            with zenoh.open(zenoh_config("client", connect=[router.endpoint])) as ours:
                node = RosNode(ours, "catavs_driver", namespace="/ur")
                cmd = node.publisher("servo_node/delta_twist_cmds", M.TWIST_STAMPED)
                images = node.subscription("camera/image_raw", M.IMAGE)
                # its discovery (ros2 topic list) finds our publisher and subscription from our tokens
                topics = dict(_until(lambda: {t: ty for t, ty in sdk.get_topic_names_and_types(
                    domain_id=0, router_ip="127.0.0.1", router_port=router.port)
                    if t in ("/ur/servo_node/delta_twist_cmds", "/ur/camera/image_raw")}))
                assert M.TWIST_STAMPED in topics["/ur/servo_node/delta_twist_cmds"]
                assert M.IMAGE in topics["/ur/camera/image_raw"]
                # our command, its subscriber
                _until(lambda: cmd.publish(M.twist_stamped([0.1, -0.2, 0.3, 0.0, 0.01, 0.2], 123_000_000_456,
                                                           "camera")) and heard)
                m = heard[0]
                assert (m.header.stamp.sec, m.header.stamp.nanosec, m.header.frame_id) == (123, 456, "camera")
                assert [m.twist.linear.x, m.twist.linear.y, m.twist.linear.z, m.twist.angular.x,
                        m.twist.angular.y, m.twist.angular.z] == [0.1, -0.2, 0.3, 0.0, 0.01, 0.2]
                # its image, our subscription
                px = np.random.default_rng(1).integers(0, 256, (6, 8), dtype=np.uint8)
                T, H = theirs.store.types["builtin_interfaces/msg/Time"], theirs.store.types["std_msgs/msg/Header"]
                got = _until(lambda: pub.publish(header=H(stamp=T(sec=7, nanosec=8), frame_id="cam"), height=6,
                                                 width=8, encoding="mono8", is_bigendian=0, step=8,
                                                 data=px.reshape(-1)) or images.take())
                assert got[0].attachment is not None  # rmw_zenoh's attachment, as it builds it
                im = M.read_image(got[0].payload)
                assert np.array_equal(im.pixels, px) and im.stamp_ns == 7_000_000_008 and im.frame_id == "cam"
                node.close()
            sub.close()
            pub.close()
        finally:
            theirs.close()
            sdk.ZenohSession._instance = None
