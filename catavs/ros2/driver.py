"""The ROS 2 implementation of the driver interface (:mod:`catavs.pipeline.driver`): the robot is
a ROS 2 robot reached over Zenoh in rmw_zenoh's wire format (:mod:`catavs.ros2`), no ROS
installation on our side. The simulator service runs it with ``driver: ros2`` (real time only;
``catavs.services.ros2_driver`` re-exports these names). Each robot's driver class is named by
its registry entry (:mod:`catavs.runner.robots`, ``ros2_driver``) and says which topics it uses
(:meth:`Ros2ArmDriver.ros_topics`, :meth:`Ros2PioneerDriver.ros_topics`).

Arm: each command is published as ``geometry_msgs/msg/TwistStamped`` on ``command_topic``
(default ``servo_node/delta_twist_cmds``, frame ``command_frame_id``, default the controller's
frame: ``camera`` eye-in-hand, ``base`` eye-to-hand) and, through the arm model's Jacobian, as
joint velocities (``std_msgs/msg/Float64MultiArray`` on ``joint_velocity_topic``, default
``forward_velocity_controller/commands``, as ros2_control's forward velocity controller takes
them); the state is ``sensor_msgs/msg/JointState`` on ``joint_state_topic`` (joints matched by
``joint_names``). Pioneer: ``geometry_msgs/msg/Twist`` (or TwistStamped) on ``cmd_vel``, the state
``nav_msgs/msg/Odometry`` on ``odom`` (relative to where the robot started: composed with the
scenario's initial pose). With ``image_topic``, ``sensor_msgs/msg/Image`` or ``CompressedImage``
is the camera source: republished as the pipeline's camera frames (no camera service needed).

The model (the arm's kinematics, the unicycle) predicts each step, so limits are reported as the
simulator reports them; every state received puts the model back where the robot really is. A
sample that does not decode, or comes without rmw_zenoh's attachment, is dropped, counted by
reason (``dropped``) and logged. The simulator's watchdog applies here unchanged: no fresh command
for ``command_timeout_s`` -> a zero command is published and a Watchdog message says why; a robot
whose state is older than ``state_timeout_ms`` is reported not alive (Watchdog "stopped").
"""

from __future__ import annotations

import logging
import time
from collections import Counter
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, field_validator

from catavs.errors import CatavsError
from catavs.pipeline.arm import ArmPlant
from catavs.pipeline.driver import DriverStep
from catavs.pipeline.pioneer import PioneerPlant
from catavs.ros2 import messages as M
from catavs.ros2.names import validate_namespace, validate_node_name, validate_topic
from catavs.sim.pioneer import SimulatedPioneer

__all__ = ["UR_JOINT_NAMES", "Ros2ArmDriver", "Ros2Params", "Ros2PioneerDriver", "arm_command", "driver_ros_keys",
           "odometry_from_world", "pioneer_command", "ros2_session", "world_from_odometry"]

log = logging.getLogger(__name__)

UR_JOINT_NAMES = ("shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint", "wrist_1_joint", "wrist_2_joint",
                  "wrist_3_joint")


class Ros2Params(BaseModel):
    """Where the ROS 2 robot is and what it speaks (defaults: loopback router, domain 0, root
    namespace, the usual topic names)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    connect: list[str] = Field(default_factory=list, description="Endpoints of the robot's Zenoh router "
                               "(rmw_zenohd), reached in client mode, e.g. tcp/192.168.1.10:7447; "
                               "empty: the catavs router on 127.0.0.1.")
    domain_id: int = Field(0, ge=0, le=232, description="ROS_DOMAIN_ID.")
    namespace: str = Field("", description="ROS namespace of the robot's topics, e.g. /ur.")
    node_name: str = Field("catavs_driver", description="Our node's name (ros2 node list).")
    distro: Literal["jazzy", "humble"] = Field("jazzy", description="Type hashes: jazzy (RIHS01) or humble (none).")
    command_topic: str | None = Field(None, description="Arm: TwistStamped (default servo_node/delta_twist_cmds); "
                                      "Pioneer: cmd_vel.")
    command_type: Literal["Twist", "TwistStamped"] | None = Field(None, description="Default: arm TwistStamped, "
                                                                  "Pioneer Twist.")
    command_frame_id: str | None = Field(None, description="frame_id of TwistStamped (default: the "
                                         "controller's frame, camera or base).")
    joint_velocity_topic: str | None = Field("forward_velocity_controller/commands",
                                             description="Arm: joint velocities (Float64MultiArray); null: none.")
    joint_state_topic: str = Field("joint_states", description="Arm: sensor_msgs/JointState.")
    joint_names: list[str] = Field(default_factory=lambda: list(UR_JOINT_NAMES), min_length=6, max_length=6)
    odometry_topic: str = Field("odom", description="Pioneer: nav_msgs/Odometry.")
    image_topic: str | None = Field(None, description="Camera source: sensor_msgs Image or CompressedImage.")
    image_type: Literal["Image", "CompressedImage"] = "Image"
    state_timeout_ms: float = Field(500.0, gt=0, description="The robot is not alive when its state is older.")
    zenoh_id: str | None = Field(None, pattern=r"^[0-9a-f]{1,32}$", description="Zenoh id of our session (the "
                                 "robot's access-control rules name it); default: random.")

    @field_validator("connect")
    @classmethod
    def _endpoints(cls, v: list[str]) -> list[str]:
        from catavs.runtime.config import validate_endpoint

        return [_checked(lambda e: validate_endpoint(e, allow_remote=True), e) for e in v]

    @field_validator("namespace")
    @classmethod
    def _ns(cls, v: str) -> str:
        return _checked(validate_namespace, v)

    @field_validator("node_name")
    @classmethod
    def _node(cls, v: str) -> str:
        return _checked(validate_node_name, v)

    @field_validator("command_topic", "joint_velocity_topic", "joint_state_topic", "odometry_topic", "image_topic")
    @classmethod
    def _topic(cls, v: str | None) -> str | None:
        return None if v is None else _checked(validate_topic, v)


def _checked(validate, value):
    """``validate(value)``, its CatavsError raised as the ValueError pydantic reports (one line)."""
    try:
        return validate(value)
    except CatavsError as err:
        raise ValueError(str(err)) from None


def ros2_session(params: Ros2Params, router_port: int | None):
    """A Zenoh client session to the robot's router (``params.connect``, or the catavs router at
    ``router_port`` on 127.0.0.1): multicast scouting and gossip off, explicit endpoints."""
    import zenoh

    from catavs.runtime.config import loopback, zenoh_config

    connect = list(params.connect) or ([loopback(router_port)] if router_port else [])
    if not connect:
        raise CatavsError("ros2 driver: no router to connect to (set ros2.connect)")
    config = zenoh_config("client", connect=connect, allow_remote=True)
    if params.zenoh_id is not None:
        config.insert_json5("id", f'"{params.zenoh_id}"')
    return zenoh.open(config)


def arm_command(params: Ros2Params) -> tuple[str, str]:
    """The arm's twist command: (topic, ROS type); default ``servo_node/delta_twist_cmds``, TwistStamped."""
    cmd_type = M.TWIST_STAMPED if (params.command_type or "TwistStamped") == "TwistStamped" else M.TWIST
    return params.command_topic or "servo_node/delta_twist_cmds", cmd_type


def pioneer_command(params: Ros2Params) -> tuple[str, str]:
    """The Pioneer's velocity command: (topic, ROS type); default ``cmd_vel``, Twist."""
    return params.command_topic or "cmd_vel", M.TWIST_STAMPED if params.command_type == "TwistStamped" else M.TWIST


def driver_ros_keys(scenario, params: Ros2Params) -> list[str]:
    """The rmw_zenoh keys the driver of ``scenario`` uses with ``params`` (data keys, then its
    liveliness space ``@ros2_lv/<domain>/**``): what the robot's router must let through."""
    from catavs.ros2.names import LIVELINESS_ROOT, data_key
    from catavs.runner.robots import robot_for

    topics = list(robot_for(scenario).ros2_driver.ros_topics(params))
    if params.image_topic:
        topics.append((params.image_topic, M.IMAGE if params.image_type == "Image" else M.COMPRESSED_IMAGE))
    keys = [data_key(params.domain_id, params.namespace, topic, ros_type, M.type_hash(ros_type, params.distro))
            for topic, ros_type in topics]
    return keys + [f"{LIVELINESS_ROOT}/{params.domain_id}/**"]


class _Ros2Base:
    kind = "ros2"

    def __init__(self, params: Ros2Params) -> None:
        self.params = params
        self.router_port: int | None = None  # set by the service runner (the catavs router)
        self.session = self.node = None
        self.dropped: Counter[str] = Counter()
        self.states_received = 0
        self._opened_at: float | None = None
        self._last_state: float | None = None
        self._images = None

    def _drop(self, reason: str, detail: str) -> None:
        self.dropped[reason] += 1
        n = self.dropped[reason]
        if n <= 10 or n % 1000 == 0:
            log.warning("ros2 driver: dropped a sample (%s, %d so far): %s", reason, n, detail)

    def _open_node(self) -> None:
        from catavs.ros2.node import RosNode

        self.session = ros2_session(self.params, self.router_port)
        p = self.params
        self.node = RosNode(self.session, p.node_name, p.namespace, p.domain_id, p.distro)
        if p.image_topic:
            ros_type = M.IMAGE if p.image_type == "Image" else M.COMPRESSED_IMAGE
            self._images = self.node.subscription(p.image_topic, ros_type, depth=2)
        self._opened_at = time.monotonic()

    def _samples(self, sub):
        """The samples of ``sub`` with an attachment; the others dropped and counted."""
        for s in sub.take():
            if s.attachment is None:
                self._drop("no_attachment", f"{s.key}: no rmw_zenoh attachment")
                continue
            yield s

    def _latest_state(self, sub, read, bad):
        """The newest good state message of ``sub`` since the last call, or None: each sample decoded
        by ``read`` (CDR; one that does not decode dropped as ``bad_cdr``), then dropped with the
        ``(reason, detail)`` that ``bad(message)`` gives unless that is None. A state kept counts as
        received (:meth:`keep_alive`)."""
        latest = None
        for s in self._samples(sub):
            try:
                msg = read(s.payload)
            except M.Ros2DecodeError as exc:
                self._drop("bad_cdr", str(exc))
                continue
            problem = bad(msg)
            if problem is not None:
                self._drop(*problem)
                continue
            latest = msg
        if latest is not None:
            self.states_received += 1
            self._last_state = time.monotonic()
        return latest

    def keep_alive(self) -> bool:
        now = time.monotonic()
        last = self._last_state if self._last_state is not None else self._opened_at
        return last is None or now - last <= self.params.state_timeout_ms / 1000.0

    def images(self) -> list:
        """The camera frames received since the last call: [(stamp ns, RawImage or
        CompressedImage)]."""
        from catavs.schemas import CompressedImage, RawImage, Timestamp

        if self._images is None:
            return []
        out = []
        for s in self._samples(self._images):
            try:
                if self.params.image_type == "Image":
                    im = M.read_image(s.payload)
                    h, w = im.pixels.shape[:2]
                    ch = 1 if im.pixels.ndim == 2 else 3
                    enc = "mono8" if ch == 1 else im.encoding
                    msg = RawImage(timestamp=Timestamp.from_ns(im.stamp_ns), frame_id=im.frame_id or "camera",
                                   width=w, height=h, encoding=enc, step=w * ch, data=im.pixels.tobytes())
                    out.append((im.stamp_ns, msg))
                else:
                    stamp, frame, fmt, data = M.read_compressed_image(s.payload)
                    fmt = "jpeg" if fmt.lower() in ("jpeg", "jpg") or "jpeg" in fmt.lower() else fmt.lower()
                    msg = CompressedImage(timestamp=Timestamp.from_ns(stamp), frame_id=frame or "camera",
                                          format=fmt if fmt in ("jpeg", "png", "webp") else "png", data=data)
                    out.append((stamp, msg))
            except (CatavsError, ValueError) as exc:
                self._drop("bad_image", str(exc).splitlines()[0])
        return out

    def close(self) -> None:
        """Close the node (its liveliness tokens), then its session; idempotent."""
        for name in ("node", "session"):
            opened = getattr(self, name)
            if opened is not None:
                opened.close()
                setattr(self, name, None)


class Ros2ArmDriver(_Ros2Base):
    """The arm of ``plant``'s task, a ROS 2 robot (module docstring)."""

    def __init__(self, plant: ArmPlant, params: Ros2Params) -> None:
        super().__init__(params)
        self.plant = plant
        self.frame_id = params.command_frame_id or plant.task.twist_frame
        self.command_topic, self.command_type = arm_command(params)

    @staticmethod
    def ros_topics(params: Ros2Params) -> list[tuple[str, str]]:
        """(topic, ROS type) of what the arm's driver publishes and subscribes (the image aside)."""
        out = [arm_command(params), (params.joint_state_topic, M.JOINT_STATE)]
        if params.joint_velocity_topic:
            out.append((params.joint_velocity_topic, M.FLOAT64_MULTI_ARRAY))
        return out

    def open(self) -> None:
        self._open_node()
        p = self.params
        self._twist_pub = self.node.publisher(self.command_topic, self.command_type, depth=1)
        self._qd_pub = self.node.publisher(p.joint_velocity_topic, M.FLOAT64_MULTI_ARRAY, depth=1) \
            if p.joint_velocity_topic else None
        self._state_sub = self.node.subscription(p.joint_state_topic, M.JOINT_STATE, depth=1)

    def _publish(self, twist_vw: np.ndarray, qd: np.ndarray) -> None:
        now = time.time_ns()
        cdr = M.twist_stamped(twist_vw, now, self.frame_id) if self.command_type == M.TWIST_STAMPED \
            else M.twist(twist_vw)
        self._twist_pub.publish(cdr, now)
        if self._qd_pub is not None:
            self._qd_pub.publish(M.float64_multi_array(qd), now)

    def apply_velocity(self, velocity: np.ndarray, dt_s: float) -> DriverStep:
        q0 = self.plant.joint_state()
        a = self.plant.apply(np.asarray(velocity, float).reshape(6), dt_s)  # the model predicts the step
        qd = (self.plant.joint_state() - q0) / dt_s if q0 is not None else np.zeros(6)
        self._publish(a.twist_vw, qd)
        return DriverStep(a.twist_vw, a.velocity_limited, a.position_limited, a.near_singular)

    def _bad_joint_state(self, js) -> tuple[str, str] | None:
        missing = [n for n in self.params.joint_names if n not in js.names]
        if missing or len(js.position_rad) != len(js.names) or not np.isfinite(js.position_rad).all():
            return "bad_joint_state", f"joints {js.names}: missing {missing} or bad positions"
        return None

    def read_state(self) -> np.ndarray:
        js = self._latest_state(self._state_sub, M.read_joint_state, self._bad_joint_state)
        if js is not None:
            index = {n: i for i, n in enumerate(js.names)}
            q = js.position_rad[[index[n] for n in self.params.joint_names]]
            self.plant.restore({"q": q.tolist(), "limits": self.plant.limits})
        q = self.plant.joint_state()
        return q if q is not None else np.zeros(6)

    def stop(self) -> None:
        if self.node is not None:
            self._publish(np.zeros(6), np.zeros(6))


class Ros2PioneerDriver(_Ros2Base):
    """The Pioneer of ``plant``, a ROS 2 robot (module docstring). The plant's robot holds the
    model's state, world frame (the line's); odometry is relative to where the run started (the
    plant's ``x0``: x, y, theta)."""

    def __init__(self, plant: PioneerPlant, params: Ros2Params) -> None:
        super().__init__(params)
        self.plant = plant
        self.start = np.array(plant.x0, float)
        self.command_topic, self.command_type = pioneer_command(params)
        self.frame_id = params.command_frame_id or "base_link"

    @property
    def robot(self) -> SimulatedPioneer:
        """The model (the plant's unicycle; a restored plant has a new one)."""
        return self.plant.robot

    @staticmethod
    def ros_topics(params: Ros2Params) -> list[tuple[str, str]]:
        """(topic, ROS type) of what the Pioneer's driver publishes and subscribes (the image aside)."""
        return [pioneer_command(params), (params.odometry_topic, M.ODOMETRY)]

    def open(self) -> None:
        self._open_node()
        self._cmd_pub = self.node.publisher(self.command_topic, self.command_type, depth=1)
        self._odom_sub = self.node.subscription(self.params.odometry_topic, M.ODOMETRY, depth=1)

    def _publish(self, v: float, omega: float) -> None:
        now = time.time_ns()
        tw = [v, 0, 0, 0, 0, omega]
        cdr = M.twist_stamped(tw, now, self.frame_id) if self.command_type == M.TWIST_STAMPED else M.twist(tw)
        self._cmd_pub.publish(cdr, now)

    def apply_velocity(self, velocity: np.ndarray, dt_s: float) -> DriverStep:
        v, omega = np.asarray(velocity, float).reshape(2)
        rep = self.robot.step(v, omega, dt_s)  # the model predicts the step (wheel limits)
        av, aw = float(rep.applied_v[0]), float(rep.applied_omega[0])
        self._publish(av, aw)
        return DriverStep(np.array([av, aw]), wheel_limited=bool(rep.wheel_limited[0]))

    @staticmethod
    def _bad_odometry(od) -> tuple[str, str] | None:
        return None if np.isfinite([od.x_m, od.y_m, od.theta_rad]).all() else ("bad_odometry", "non-finite pose")

    def read_state(self) -> np.ndarray:
        od = self._latest_state(self._odom_sub, M.read_odometry, self._bad_odometry)
        if od is not None:
            # the model is put where the robot is (SimulatedPioneer has no setter: its one state row)
            self.robot._state[0] = world_from_odometry(self.start, od.x_m, od.y_m, od.theta_rad)
        return self.robot.state[0]

    def stop(self) -> None:
        if self.node is not None:
            self._publish(0.0, 0.0)


def world_from_odometry(start_xyt: np.ndarray, x_m: float, y_m: float, theta_rad: float) -> np.ndarray:
    """The planar pose (x, y, theta) in the world of odometry (x, y, theta) taken from a robot that
    started at ``start_xyt`` (the odometry frame is the start pose): SE(2) composition."""
    x0, y0, t0 = np.asarray(start_xyt, float)
    c, s = np.cos(t0), np.sin(t0)
    th = np.arctan2(np.sin(t0 + theta_rad), np.cos(t0 + theta_rad))
    return np.array([x0 + c * x_m - s * y_m, y0 + s * x_m + c * y_m, th])


def odometry_from_world(start_xyt: np.ndarray, state_xyt: np.ndarray) -> tuple[float, float, float]:
    """Inverse of :func:`world_from_odometry`."""
    x0, y0, t0 = np.asarray(start_xyt, float)
    x, y, t = np.asarray(state_xyt, float)
    c, s = np.cos(t0), np.sin(t0)
    dx, dy = x - x0, y - y0
    th = float(np.arctan2(np.sin(t - t0), np.cos(t - t0)))
    return float(c * dx + s * dy), float(-s * dx + c * dy), th


