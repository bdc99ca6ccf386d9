"""Every ROS 2 message the driver encodes decodes with a second, independent CDR implementation
(pycdr2, the IDL part of Cyclone DDS; the message structures below are written from the ROS 2
.msg definitions, not generated from rosbags) to the same values, on 1000 seeded random messages
per type; what pycdr2 encodes our readers decode to the same values; the bytes are identical."""

# no `from __future__ import annotations`: pycdr2 reads the field types at class creation
from dataclasses import dataclass

import numpy as np
import pytest
from pycdr2 import IdlStruct
from pycdr2.types import array, float64, int32, sequence, uint8, uint32

from catavs.ros2 import messages as M

N = 1000


@dataclass
class Time(IdlStruct, typename="builtin_interfaces/msg/Time"):
    sec: int32
    nanosec: uint32


@dataclass
class Header(IdlStruct, typename="std_msgs/msg/Header"):
    stamp: Time
    frame_id: str


@dataclass
class Vector3(IdlStruct, typename="geometry_msgs/msg/Vector3"):
    x: float64
    y: float64
    z: float64


@dataclass
class Twist(IdlStruct, typename="geometry_msgs/msg/Twist"):
    linear: Vector3
    angular: Vector3


@dataclass
class TwistStamped(IdlStruct, typename="geometry_msgs/msg/TwistStamped"):
    header: Header
    twist: Twist


@dataclass
class MultiArrayDimension(IdlStruct, typename="std_msgs/msg/MultiArrayDimension"):
    label: str
    size: uint32
    stride: uint32


@dataclass
class MultiArrayLayout(IdlStruct, typename="std_msgs/msg/MultiArrayLayout"):
    dim: sequence[MultiArrayDimension]
    data_offset: uint32


@dataclass
class Float64MultiArray(IdlStruct, typename="std_msgs/msg/Float64MultiArray"):
    layout: MultiArrayLayout
    data: sequence[float64]


@dataclass
class JointState(IdlStruct, typename="sensor_msgs/msg/JointState"):
    header: Header
    name: sequence[str]
    position: sequence[float64]
    velocity: sequence[float64]
    effort: sequence[float64]


@dataclass
class Point(IdlStruct, typename="geometry_msgs/msg/Point"):
    x: float64
    y: float64
    z: float64


@dataclass
class Quaternion(IdlStruct, typename="geometry_msgs/msg/Quaternion"):
    x: float64
    y: float64
    z: float64
    w: float64


@dataclass
class Pose(IdlStruct, typename="geometry_msgs/msg/Pose"):
    position: Point
    orientation: Quaternion


@dataclass
class PoseWithCovariance(IdlStruct, typename="geometry_msgs/msg/PoseWithCovariance"):
    pose: Pose
    covariance: array[float64, 36]


@dataclass
class TwistWithCovariance(IdlStruct, typename="geometry_msgs/msg/TwistWithCovariance"):
    twist: Twist
    covariance: array[float64, 36]


@dataclass
class Odometry(IdlStruct, typename="nav_msgs/msg/Odometry"):
    header: Header
    child_frame_id: str
    pose: PoseWithCovariance
    twist: TwistWithCovariance


@dataclass
class Image(IdlStruct, typename="sensor_msgs/msg/Image"):
    header: Header
    height: uint32
    width: uint32
    encoding: str
    is_bigendian: uint8
    step: uint32
    data: sequence[uint8]


@dataclass
class CompressedImage(IdlStruct, typename="sensor_msgs/msg/CompressedImage"):
    header: Header
    format: str
    data: sequence[uint8]


def _rng(name: str) -> np.random.Generator:
    return np.random.default_rng(sum(map(ord, name)))  # seeded per type


def _stamp(rng) -> int:
    return int(rng.integers(0, 2**31 - 1)) * 1_000_000_000 + int(rng.integers(0, 1_000_000_000))


def _frame(rng) -> str:
    return "".join(rng.choice(list("abcdefghijklmnopqrstuvwxyz_0123456789/"), int(rng.integers(0, 20))))


def _floats(rng, n):
    # wide range, signs, zeros, tiny and huge values
    x = rng.standard_normal(n) * 10.0 ** rng.integers(-300, 300, n)
    x[rng.random(n) < 0.1] = 0.0
    return x


def _hdr(h: Header) -> tuple[int, str]:
    return h.stamp.sec * 1_000_000_000 + h.stamp.nanosec, h.frame_id


def _tw(t: Twist) -> list[float]:
    return [t.linear.x, t.linear.y, t.linear.z, t.angular.x, t.angular.y, t.angular.z]


def test_twist_and_twist_stamped():
    rng = _rng("twist")
    for _ in range(N):
        tw, stamp, frame = _floats(rng, 6), _stamp(rng), _frame(rng)
        b = M.twist(tw)
        assert _tw(Twist.deserialize(b)) == tw.tolist()
        assert Twist(Vector3(*tw[:3]), Vector3(*tw[3:])).serialize() == b
        b = M.twist_stamped(tw, stamp, frame)
        m = TwistStamped.deserialize(b)
        assert _hdr(m.header) == (stamp, frame) and _tw(m.twist) == tw.tolist()
        theirs = TwistStamped(Header(Time(stamp // 10**9, stamp % 10**9), frame),
                              Twist(Vector3(*tw[:3]), Vector3(*tw[3:]))).serialize()
        assert theirs == b
        back = M.read_twist(theirs, M.TWIST_STAMPED)
        assert back.twist_vw.tolist() == tw.tolist() and back.stamp_ns == stamp and back.frame_id == frame


def test_float64_multi_array():
    rng = _rng("f64")
    for i in range(N):
        v = _floats(rng, int(rng.integers(0, 13)))
        label = "" if i % 2 else _frame(rng)
        b = M.float64_multi_array(v, label)
        m = Float64MultiArray.deserialize(b)
        assert list(m.data) == v.tolist()
        assert [(d.label, d.size, d.stride) for d in m.layout.dim] == ([(label, len(v), len(v))] if label else [])
        assert M.read_float64_multi_array(b).tolist() == v.tolist()


def test_joint_state():
    rng = _rng("joint")
    for _ in range(N):
        n = int(rng.integers(0, 9))
        names = [_frame(rng) for _ in range(n)]
        q, qd, stamp, frame = _floats(rng, n), _floats(rng, n), _stamp(rng), _frame(rng)
        b = M.joint_state(names, q, qd, stamp, frame)
        m = JointState.deserialize(b)
        assert _hdr(m.header) == (stamp, frame) and list(m.name) == names
        assert list(m.position) == q.tolist() and list(m.velocity) == qd.tolist() and list(m.effort) == []
        theirs = JointState(Header(Time(stamp // 10**9, stamp % 10**9), frame), names, q.tolist(), qd.tolist(), [])
        assert theirs.serialize() == b
        back = M.read_joint_state(theirs.serialize())
        assert back.names == names and back.position_rad.tolist() == q.tolist() and back.stamp_ns == stamp


def test_odometry():
    rng = _rng("odom")
    for _ in range(N):
        x, y, v, w = _floats(rng, 4)
        th = float(rng.uniform(-np.pi, np.pi))
        stamp, frame, child = _stamp(rng), _frame(rng), _frame(rng)
        b = M.odometry(x, y, th, v, w, stamp, frame, child)
        m = Odometry.deserialize(b)
        assert _hdr(m.header) == (stamp, frame) and m.child_frame_id == child
        assert (m.pose.pose.position.x, m.pose.pose.position.y, m.pose.pose.position.z) == (x, y, 0.0)
        q = m.pose.pose.orientation
        assert (q.x, q.y, q.z, q.w) == (0.0, 0.0, np.sin(th / 2), np.cos(th / 2))
        assert _tw(m.twist.twist) == [v, 0, 0, 0, 0, w]
        assert list(m.pose.covariance) == [0.0] * 36 and list(m.twist.covariance) == [0.0] * 36
        back = M.read_odometry(b)
        assert (back.x_m, back.y_m, back.v_mps, back.omega_radps) == (x, y, v, w)
        assert back.theta_rad == pytest.approx(th, abs=1e-12)


def test_image_and_compressed_image():
    rng = _rng("image")
    for i in range(N):
        h, w = int(rng.integers(1, 9)), int(rng.integers(1, 9))
        px = rng.integers(0, 256, (h, w) if i % 2 else (h, w, 3), dtype=np.uint8)
        stamp, frame = _stamp(rng), _frame(rng)
        b = M.image(px, stamp, frame)
        m = Image.deserialize(b)
        assert _hdr(m.header) == (stamp, frame) and (m.height, m.width) == (h, w)
        assert m.encoding == ("rgb8" if px.ndim == 3 else "mono8") and m.is_bigendian == 0
        assert m.step == w * (3 if px.ndim == 3 else 1) and bytes(m.data) == px.tobytes()
        theirs = Image(Header(Time(stamp // 10**9, stamp % 10**9), frame), h, w, m.encoding, 0, m.step,
                       list(px.tobytes())).serialize()
        assert theirs == b
        back = M.read_image(theirs)
        assert np.array_equal(back.pixels, px) and back.stamp_ns == stamp
        data = rng.integers(0, 256, int(rng.integers(0, 64)), dtype=np.uint8).tobytes()
        b = M.compressed_image(data, "jpeg" if i % 2 else "png", stamp, frame)
        m = CompressedImage.deserialize(b)
        assert _hdr(m.header) == (stamp, frame) and bytes(m.data) == data and m.format in ("jpeg", "png")
        assert M.read_compressed_image(b) == (stamp, frame, m.format, data)


@pytest.mark.parametrize("ros_type", [M.TWIST, M.TWIST_STAMPED, M.JOINT_STATE, M.ODOMETRY, M.IMAGE,
                                      M.COMPRESSED_IMAGE, M.FLOAT64_MULTI_ARRAY])
def test_truncated_payloads_raise_a_decode_error(ros_type):
    good = {M.TWIST: M.twist(np.ones(6)), M.TWIST_STAMPED: M.twist_stamped(np.ones(6), 1, "f"),
            M.JOINT_STATE: M.joint_state(["a"], [1.0], [2.0], 3), M.ODOMETRY: M.odometry(1, 2, 3, 4, 5, 6),
            M.IMAGE: M.image(np.zeros((2, 2), np.uint8), 1), M.COMPRESSED_IMAGE: M.compressed_image(b"xy", "png", 1),
            M.FLOAT64_MULTI_ARRAY: M.float64_multi_array([1.0, 2.0])}[ros_type]
    with pytest.raises(M.Ros2DecodeError):
        M.decode(good[: len(good) // 2], ros_type)
