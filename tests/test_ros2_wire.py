"""rmw_zenoh's wire format: keys, liveliness tokens, QoS strings and the attachment match the
examples of ros2/rmw_zenoh ``docs/design.md`` (copied here by hand, not produced by our encoder);
type hashes match the published table of Jazzy's RIHS01 hashes; a node on a loopback router is
seen and heard in that format by a plain Zenoh session."""

from __future__ import annotations

import time

import pytest
import zenoh

from catavs.errors import CatavsError
from catavs.ros2 import messages as M
from catavs.ros2.attachment import decode_attachment, encode_attachment
from catavs.ros2.names import (
    data_key,
    dds_type_name,
    entity_token,
    fully_qualified_name,
    node_token,
    qos_keyexpr,
)
from catavs.ros2.node import RosNode
from catavs.runtime.config import zenoh_config
from catavs.runtime.router import RouterProcess

STRING_HASH = "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18"  # design.md
ADD_TWO_INTS_HASH = "RIHS01_e118de6bf5eeb66a2491b5bda11202e7b68f198d6f67922cf30364858239c81a"

# Jazzy's hashes as published (copper-project/copper-rs components/payloads/cu_ros_payloads/all_rihs.md,
# extracted from a Jazzy installation; Twist's also in the ROS 2 docs' `ros2 topic info -v` output)
PUBLISHED_JAZZY = {
    "std_msgs/msg/String": STRING_HASH,
    "geometry_msgs/msg/Twist": "RIHS01_9c45bf16fe0983d80e3cfe750d6835843d265a9a6c46bd2e609fcddde6fb8d2a",
    "geometry_msgs/msg/TwistStamped": "RIHS01_5f0fcd4f81d5d06ad9b4c4c63e3ea51b82d6ae4d0558f1d475229b1121db6f64",
    "std_msgs/msg/Float64MultiArray": "RIHS01_1025ddc6b9552d191f89ef1a8d2f60f3d373e28b283d8891ddcc974e8c55397f",
    "sensor_msgs/msg/JointState": "RIHS01_a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e",
    "nav_msgs/msg/Odometry": "RIHS01_3cc97dc7fb7502f8714462c526d369e35b603cfc34d946e3f2eda2766dfec6e0",
    "sensor_msgs/msg/Image": "RIHS01_d31d41a9a4c4bc8eae9be757b0beed306564f7526c88ea6a4588fb9582527d47",
    "sensor_msgs/msg/CompressedImage": "RIHS01_15640771531571185e2efc8a100baf923961a4d15d5569652e6cb6691e8e371a",
}


@pytest.mark.parametrize("ros_type", sorted(PUBLISHED_JAZZY))
def test_type_hashes_match_the_published_jazzy_table(ros_type):
    assert M.type_hash(ros_type, "jazzy") == PUBLISHED_JAZZY[ros_type]


def test_humble_has_no_type_hash():
    assert M.type_hash(M.TWIST, "humble") == "TypeHashNotSupported"


def test_data_keys_of_the_design_document():
    assert data_key(0, "", "chatter", "std_msgs/msg/String", STRING_HASH) == \
        "0/chatter/std_msgs::msg::dds_::String_/" + STRING_HASH
    assert data_key(0, "/robot1", "chatter", "std_msgs/msg/String", STRING_HASH) == \
        "0/robot1/chatter/std_msgs::msg::dds_::String_/" + STRING_HASH
    assert data_key(2, "", "add_two_ints", "example_interfaces/srv/AddTwoInts", ADD_TWO_INTS_HASH) == \
        "2/add_two_ints/example_interfaces::srv::dds_::AddTwoInts_/" + ADD_TWO_INTS_HASH
    assert dds_type_name("geometry_msgs/msg/Twist") == "geometry_msgs::msg::dds_::Twist_"
    assert fully_qualified_name("/robot1", "/cmd_vel") == "/cmd_vel"  # absolute: no namespace


def test_liveliness_tokens_of_the_design_document():
    assert node_token(2, "aac3178e146ba6f1fc6e6a4085e77f21", 0, "", "listener") == \
        "@ros2_lv/2/aac3178e146ba6f1fc6e6a4085e77f21/0/0/NN/%/%/listener"
    assert entity_token(2, "aac3178e146ba6f1fc6e6a4085e77f21", 0, 10, "MS", "", "listener", "chatter",
                        "std_msgs/msg/String", STRING_HASH, qos_keyexpr(10)) == (
        "@ros2_lv/2/aac3178e146ba6f1fc6e6a4085e77f21/0/10/MS/%/%/listener/%chatter/std_msgs::msg::dds_::String_/"
        "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18/::,10:,:,:,,")
    assert entity_token(2, "8b20917502ee955ac4476e0266340d5c", 0, 10, "MP", "", "talker", "chatter",
                        "std_msgs/msg/String", STRING_HASH, qos_keyexpr(7)) == (
        "@ros2_lv/2/8b20917502ee955ac4476e0266340d5c/0/10/MP/%/%/talker/%chatter/std_msgs::msg::dds_::String_/"
        "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18/::,7:,:,:,,")
    assert entity_token(2, "f9980ee0495eaafb3e38f0d19e2eae12", 0, 10, "SS", "", "add_two_ints_server",
                        "add_two_ints", "example_interfaces/srv/AddTwoInts", ADD_TWO_INTS_HASH, qos_keyexpr(10)) == (
        "@ros2_lv/2/f9980ee0495eaafb3e38f0d19e2eae12/0/10/SS/%/%/add_two_ints_server/%add_two_ints/"
        "example_interfaces::srv::dds_::AddTwoInts_/"
        "RIHS01_e118de6bf5eeb66a2491b5bda11202e7b68f198d6f67922cf30364858239c81a/::,10:,:,:,,")


def test_namespaces_are_mangled():
    tok = entity_token(0, "abc", 0, 3, "MP", "/ur/arm", "catavs", "cmd_vel", M.TWIST, "H", qos_keyexpr(1))
    assert tok == ("@ros2_lv/0/abc/0/3/MP/%/%ur%arm/catavs/%ur%arm%cmd_vel/geometry_msgs::msg::dds_::Twist_/H/"
                   "::,1:,:,:,,")


def test_qos_string_fields_follow_the_documented_order():
    # rmw_zenoh liveliness_utils.hpp: "<Reliability>:<Durability>:<History>,<Depth>:<Deadline>:<Lifespan>:<Liveliness>"
    assert qos_keyexpr(5, "best_effort") == "2::,5:,:,:,,"
    assert qos_keyexpr(1, durability="transient_local") == ":1:,1:,:,:,,"


def test_attachment_layout_of_the_design_document():
    gid = bytes(range(16))
    # int64 LE sequence number, int64 LE ns timestamp, one length byte (16), 16 GID bytes
    expected = bytes.fromhex("0700000000000000" "00e1f50500000000" "10") + gid
    assert encode_attachment(7, 100_000_000, gid) == expected
    att = decode_attachment(expected)
    assert (att.sequence_number, att.source_timestamp_ns, att.gid) == (7, 100_000_000, gid)


@pytest.mark.parametrize("bad", [b"", bytes(32), bytes(34), bytes(16) + b"\x0f" + bytes(16)])
def test_bad_attachments_are_refused(bad):
    with pytest.raises(CatavsError):
        decode_attachment(bad)


@pytest.mark.parametrize("call", [
    lambda: data_key(0, "", "bad topic", M.TWIST, "H"),
    lambda: data_key(0, "no_slash_ns", "cmd_vel", M.TWIST, "H"),
    lambda: data_key(300, "", "cmd_vel", M.TWIST, "H"),
    lambda: dds_type_name("Twist"),
    lambda: node_token(0, "z", 0, "", "bad-name"),
])
def test_bad_names_are_one_line_errors(call):
    with pytest.raises(CatavsError) as exc:
        call()
    assert "\n" not in str(exc.value)


def _wait(predicate, timeout_s=10.0):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(0.02)  # poll interval of a deadline-bounded wait
    raise AssertionError("timed out")


def test_a_node_is_seen_and_heard_in_rmw_zenohs_format():
    with RouterProcess(timeout_s=30.0) as router, \
            zenoh.open(zenoh_config("client", connect=[router.endpoint])) as ours, \
            zenoh.open(zenoh_config("client", connect=[router.endpoint])) as other:
        node = RosNode(ours, "catavs_driver", namespace="/ur", domain_id=3)
        pub = node.publisher("cmd_vel", M.TWIST_STAMPED, depth=1)
        sub = node.subscription("joint_states", M.JOINT_STATE)
        zid = str(ours.zid())
        # what `ros2 node list` / `ros2 topic list` read: tokens under @ros2_lv (not matched by **)
        def graph() -> set[str] | None:  # the node, its publisher and its subscription, once all arrived
            found = {str(r.ok.key_expr) for r in other.liveliness().get("@ros2_lv/3/**", timeout=2.0)
                     if r.ok is not None}
            return found if len(found) >= 3 else None

        tokens = _wait(graph)
        assert f"@ros2_lv/3/{zid}/0/0/NN/%/%ur/catavs_driver" in tokens
        assert (f"@ros2_lv/3/{zid}/0/1/MP/%/%ur/catavs_driver/%ur%cmd_vel/geometry_msgs::msg::dds_::TwistStamped_/"
                f"{PUBLISHED_JAZZY[M.TWIST_STAMPED]}/::,1:,:,:,,") in tokens
        assert any("/0/2/MS/%/%ur/catavs_driver/%ur%joint_states/sensor_msgs::msg::dds_::JointState_/" in t
                   for t in tokens)
        assert not [r for r in other.liveliness().get("**", timeout=1.0) if r.ok is not None
                    and str(r.ok.key_expr).startswith("@ros2_lv")]
        # data: the documented key, CDR payload, the attachment
        inbox = other.declare_subscriber("3/ur/cmd_vel/geometry_msgs::msg::dds_::TwistStamped_/*",
                                         zenoh.handlers.FifoChannel(16))
        time.sleep(0.2)  # let the subscription reach the router before the put
        sent = pub.publish(M.twist_stamped([0.1, 0, 0, 0, 0, 0.2], 5, "tool0"))
        sample = inbox.recv()
        assert str(sample.key_expr) == \
            f"3/ur/cmd_vel/geometry_msgs::msg::dds_::TwistStamped_/{PUBLISHED_JAZZY[M.TWIST_STAMPED]}"
        att = decode_attachment(sample.attachment.to_bytes())
        assert att == sent and att.sequence_number == 1
        assert M.read_twist(sample.payload.to_bytes(), M.TWIST_STAMPED).twist_vw.tolist() == [0.1, 0, 0, 0, 0, 0.2]
        # and we hear a publisher that uses the documented key (any hash) with an attachment
        other.put(f"3/ur/joint_states/sensor_msgs::msg::dds_::JointState_/{PUBLISHED_JAZZY[M.JOINT_STATE]}",
                  M.joint_state(["j1"], [0.5], [0.0], 9), attachment=encode_attachment(4, 9, bytes(16)))
        got = _wait(sub.take)
        assert got[0].attachment.sequence_number == 4
        assert M.read_joint_state(got[0].payload).position_rad.tolist() == [0.5]
        node.close()
        gone = _wait(lambda: not [r for r in other.liveliness().get("@ros2_lv/3/**", timeout=1.0)
                                  if r.ok is not None] or None)
        assert gone
