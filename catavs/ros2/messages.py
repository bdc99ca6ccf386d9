"""The ROS 2 messages the driver speaks, in CDR through rosbags (its bundled message
definitions; no ROS installation), and their RIHS01 type hashes (REP 2011, computed by rosbags
from the same definitions; tests check them against a published table of Jazzy's hashes).

Builders take SI values and integer ns stamps and return CDR bytes (4-byte encapsulation header,
little endian); readers take CDR bytes and return plain numpy/python values. A payload that does
not decode as its type raises :class:`Ros2DecodeError` (the driver drops and counts it).

Twists are ``(v, w)`` (linear m/s, angular rad/s), as everywhere in catavs.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from catavs.errors import CatavsError

from .names import HASH_NOT_SUPPORTED

__all__ = [
    "COMPRESSED_IMAGE", "FLOAT64_MULTI_ARRAY", "IMAGE", "JOINT_STATE", "ODOMETRY", "TWIST", "TWIST_STAMPED",
    "ImageData", "JointStateData", "OdometryData", "Ros2DecodeError", "TwistData", "compressed_image",
    "decode", "encode", "float64_multi_array", "image", "joint_state", "odometry", "read_compressed_image",
    "read_float64_multi_array", "read_image", "read_joint_state", "read_odometry", "read_twist", "twist",
    "twist_stamped", "type_hash", "typestore",
]

TWIST = "geometry_msgs/msg/Twist"
TWIST_STAMPED = "geometry_msgs/msg/TwistStamped"
FLOAT64_MULTI_ARRAY = "std_msgs/msg/Float64MultiArray"
JOINT_STATE = "sensor_msgs/msg/JointState"
ODOMETRY = "nav_msgs/msg/Odometry"
IMAGE = "sensor_msgs/msg/Image"
COMPRESSED_IMAGE = "sensor_msgs/msg/CompressedImage"


class Ros2DecodeError(CatavsError):
    """A payload that is not CDR of the expected type."""


@lru_cache(maxsize=2)
def typestore(distro: str = "jazzy"):
    """rosbags' type store of ``distro`` (jazzy or humble)."""
    from rosbags.typesys import Stores, get_typestore

    stores = {"jazzy": Stores.ROS2_JAZZY, "humble": Stores.ROS2_HUMBLE}
    if distro not in stores:
        raise CatavsError(f"ROS distribution {distro!r}: use jazzy or humble")
    return get_typestore(stores[distro])


def type_hash(ros_type: str, distro: str = "jazzy") -> str:
    """``RIHS01_<sha256>`` of ``ros_type`` (REP 2011); Humble builds of rmw_zenoh use
    ``TypeHashNotSupported``."""
    if distro == "humble":
        return HASH_NOT_SUPPORTED
    try:
        return typestore(distro).hash_rihs01(ros_type)
    except KeyError:
        raise CatavsError(f"ROS type {ros_type!r} is not in the {distro} message definitions") from None


def _t(name: str):
    return typestore().types[name]


def _stamp(stamp_ns: int):
    stamp_ns = int(stamp_ns)
    if stamp_ns < 0:
        raise CatavsError(f"a ROS stamp is >= 0 ns, not {stamp_ns}")
    return _t("builtin_interfaces/msg/Time")(sec=stamp_ns // 1_000_000_000, nanosec=stamp_ns % 1_000_000_000)


def _header(stamp_ns: int, frame_id: str):
    return _t("std_msgs/msg/Header")(stamp=_stamp(stamp_ns), frame_id=str(frame_id))


def _ns(stamp) -> int:
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def _vec3(x):
    x = np.asarray(x, float).reshape(3)
    return _t("geometry_msgs/msg/Vector3")(x=float(x[0]), y=float(x[1]), z=float(x[2]))


def encode(msg, ros_type: str) -> bytes:
    """CDR bytes of a rosbags message object."""
    return bytes(typestore().serialize_cdr(msg, ros_type))


def decode(data: bytes, ros_type: str):
    """The rosbags message object in CDR ``data``; Ros2DecodeError when it does not decode."""
    try:
        return typestore().deserialize_cdr(bytes(data), ros_type)
    except Exception as exc:  # rosbags raises struct/index/value errors on a short or bad payload
        raise Ros2DecodeError(f"{ros_type}: the payload does not decode ({type(exc).__name__}: {exc})") from None


# --- builders ------------------------------------------------------------------------------------
def _twist(twist_vw):
    tw = np.asarray(twist_vw, float).reshape(6)
    return _t(TWIST)(linear=_vec3(tw[:3]), angular=_vec3(tw[3:]))


def twist(twist_vw) -> bytes:
    """geometry_msgs/msg/Twist of ``twist_vw`` (6,) = (v m/s, w rad/s)."""
    return encode(_twist(twist_vw), TWIST)


def twist_stamped(twist_vw, stamp_ns: int, frame_id: str) -> bytes:
    """geometry_msgs/msg/TwistStamped: ``twist_vw`` (6,) in frame ``frame_id`` at ``stamp_ns``."""
    return encode(_t(TWIST_STAMPED)(header=_header(stamp_ns, frame_id), twist=_twist(twist_vw)), TWIST_STAMPED)


def float64_multi_array(values, label: str = "") -> bytes:
    """std_msgs/msg/Float64MultiArray of ``values`` (n,) (one dimension labelled ``label``, or
    no layout when ``label`` is empty, as ros2_control's forward controllers take it)."""
    v = np.asarray(values, float).reshape(-1)
    dims = [_t("std_msgs/msg/MultiArrayDimension")(label=label, size=len(v), stride=len(v))] if label else []
    layout = _t("std_msgs/msg/MultiArrayLayout")(dim=dims, data_offset=0)
    return encode(_t(FLOAT64_MULTI_ARRAY)(layout=layout, data=v.copy()), FLOAT64_MULTI_ARRAY)


def joint_state(names, position_rad, velocity_radps, stamp_ns: int, frame_id: str = "") -> bytes:
    """sensor_msgs/msg/JointState (no efforts)."""
    q, qd = np.asarray(position_rad, float).reshape(-1), np.asarray(velocity_radps, float).reshape(-1)
    names = [str(n) for n in names]
    if not len(names) == len(q) == len(qd):
        raise CatavsError(f"joint state: {len(names)} names, {len(q)} positions, {len(qd)} velocities")
    return encode(_t(JOINT_STATE)(header=_header(stamp_ns, frame_id), name=names, position=q.copy(),
                                  velocity=qd.copy(), effort=np.zeros(0)), JOINT_STATE)


def odometry(x_m: float, y_m: float, theta_rad: float, v_mps: float, omega_radps: float, stamp_ns: int,
             frame_id: str = "odom", child_frame_id: str = "base_link") -> bytes:
    """nav_msgs/msg/Odometry of a planar robot: pose (x, y, θ about z) in ``frame_id``, twist
    (v along x, ω about z) in ``child_frame_id``; zero covariances."""
    q = _t("geometry_msgs/msg/Quaternion")(x=0.0, y=0.0, z=float(np.sin(theta_rad / 2)), w=float(np.cos(theta_rad / 2)))
    p = _t("geometry_msgs/msg/Point")(x=float(x_m), y=float(y_m), z=0.0)
    pose = _t("geometry_msgs/msg/PoseWithCovariance")(pose=_t("geometry_msgs/msg/Pose")(position=p, orientation=q),
                                                       covariance=np.zeros(36))
    tw = _t("geometry_msgs/msg/TwistWithCovariance")(twist=_twist([v_mps, 0, 0, 0, 0, omega_radps]),
                                                      covariance=np.zeros(36))
    return encode(_t(ODOMETRY)(header=_header(stamp_ns, frame_id), child_frame_id=child_frame_id, pose=pose,
                               twist=tw), ODOMETRY)


def image(pixels: np.ndarray, stamp_ns: int, frame_id: str = "camera") -> bytes:
    """sensor_msgs/msg/Image, ``mono8`` of (H, W) uint8 or ``rgb8`` of (H, W, 3) uint8."""
    px = np.ascontiguousarray(pixels)
    if px.dtype != np.uint8 or px.ndim not in (2, 3) or (px.ndim == 3 and px.shape[2] != 3):
        raise CatavsError(f"image: (H, W) or (H, W, 3) uint8, not {px.shape} {px.dtype}")
    h, w = px.shape[:2]
    enc, ch = ("mono8", 1) if px.ndim == 2 else ("rgb8", 3)
    return encode(_t(IMAGE)(header=_header(stamp_ns, frame_id), height=h, width=w, encoding=enc, is_bigendian=0,
                            step=w * ch, data=px.reshape(-1).copy()), IMAGE)


def compressed_image(data: bytes, fmt: str, stamp_ns: int, frame_id: str = "camera") -> bytes:
    """sensor_msgs/msg/CompressedImage (``fmt``: jpeg or png)."""
    return encode(_t(COMPRESSED_IMAGE)(header=_header(stamp_ns, frame_id), format=fmt,
                                       data=np.frombuffer(bytes(data), np.uint8).copy()), COMPRESSED_IMAGE)


# --- readers -------------------------------------------------------------------------------------
@dataclass(frozen=True)
class TwistData:
    twist_vw: np.ndarray  # (6,)
    stamp_ns: int | None = None  # TwistStamped only
    frame_id: str | None = None


@dataclass(frozen=True)
class JointStateData:
    stamp_ns: int
    names: list[str]
    position_rad: np.ndarray
    velocity_radps: np.ndarray


@dataclass(frozen=True)
class OdometryData:
    stamp_ns: int
    x_m: float
    y_m: float
    theta_rad: float
    v_mps: float
    omega_radps: float


@dataclass(frozen=True)
class ImageData:
    stamp_ns: int
    frame_id: str
    pixels: np.ndarray  # (H, W) mono8 or (H, W, 3) for rgb8/bgr8, as in the message
    encoding: str


def _tw(m) -> np.ndarray:
    return np.array([m.linear.x, m.linear.y, m.linear.z, m.angular.x, m.angular.y, m.angular.z], float)


def read_twist(data: bytes, ros_type: str = TWIST) -> TwistData:
    m = decode(data, ros_type)
    if ros_type == TWIST_STAMPED:
        return TwistData(_tw(m.twist), _ns(m.header.stamp), m.header.frame_id)
    return TwistData(_tw(m))


def read_float64_multi_array(data: bytes) -> np.ndarray:
    return np.asarray(decode(data, FLOAT64_MULTI_ARRAY).data, float)


def read_joint_state(data: bytes) -> JointStateData:
    m = decode(data, JOINT_STATE)
    return JointStateData(_ns(m.header.stamp), list(m.name), np.asarray(m.position, float),
                          np.asarray(m.velocity, float))


def read_odometry(data: bytes) -> OdometryData:
    m = decode(data, ODOMETRY)
    q = m.pose.pose.orientation
    theta = float(np.arctan2(2 * (q.w * q.z + q.x * q.y), 1 - 2 * (q.y * q.y + q.z * q.z)))
    return OdometryData(_ns(m.header.stamp), float(m.pose.pose.position.x), float(m.pose.pose.position.y), theta,
                        float(m.twist.twist.linear.x), float(m.twist.twist.angular.z))


_CHANNELS = {"mono8": 1, "8UC1": 1, "rgb8": 3, "bgr8": 3}


def read_image(data: bytes) -> ImageData:
    """An 8-bit Image (mono8, 8UC1, rgb8, bgr8); Ros2DecodeError for other encodings or sizes."""
    m = decode(data, IMAGE)
    ch = _CHANNELS.get(m.encoding)
    if ch is None:
        raise Ros2DecodeError(f"image encoding {m.encoding!r}: the driver reads mono8, rgb8 or bgr8")
    if m.step < m.width * ch or len(m.data) != m.step * m.height:
        raise Ros2DecodeError(f"image {m.width}x{m.height} {m.encoding}: step {m.step}, {len(m.data)} bytes")
    rows = np.asarray(m.data, np.uint8).reshape(m.height, m.step)[:, : m.width * ch]
    px = rows.reshape(m.height, m.width) if ch == 1 else rows.reshape(m.height, m.width, 3)
    return ImageData(_ns(m.header.stamp), m.header.frame_id, px, m.encoding)


def read_compressed_image(data: bytes) -> tuple[int, str, str, bytes]:
    """(stamp ns, frame_id, format, bytes) of a CompressedImage."""
    m = decode(data, COMPRESSED_IMAGE)
    return _ns(m.header.stamp), m.header.frame_id, m.format, bytes(np.asarray(m.data, np.uint8))
