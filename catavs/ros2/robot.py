"""Each robot's side of the ``ros2-robot`` service (:mod:`catavs.services.ros2_robot`, the
simulator presenting itself as a ROS 2 robot): what it subscribes to, how a command sample becomes
a velocity, how the plant moves under it, and the state it publishes. The registry entry of each
robot names its class (:mod:`catavs.runner.robots`, ``ros2_robot``); the service does the rest
alike for every robot (the node, the drop counters, its firmware watchdog, the images).

* arm (UR10 of the scenario): ``arm_command: joint_velocities`` integrates the joint velocities of
  ``std_msgs/msg/Float64MultiArray`` (ros2_control's forward velocity controller: q += qd dt,
  clipped to the joint limits); ``twist`` moves the tool by ``geometry_msgs/msg/TwistStamped`` (the
  arm's damped pseudo-inverse, its limits). State: ``sensor_msgs/msg/JointState``.
* Pioneer: ``geometry_msgs/msg/Twist`` (or TwistStamped) on ``cmd_vel`` (wheel limits); state
  ``nav_msgs/msg/Odometry`` relative to where it started.
"""

from __future__ import annotations

import numpy as np

from catavs.pipeline.arm import ArmPlant
from catavs.pipeline.pioneer import PioneerPlant

from . import messages as M
from .driver import Ros2Params, arm_command, odometry_from_world, pioneer_command

__all__ = ["ArmRos2Robot", "PioneerRos2Robot"]


class ArmRos2Robot:
    """The arm of ``plant`` as a ros2_control robot; ``arm_command`` (joint_velocities or twist)
    says what moves it."""

    def __init__(self, plant: ArmPlant, params: Ros2Params, arm_command: str = "joint_velocities") -> None:
        self.plant, self.params = plant, params
        self.joint_velocities = arm_command == "joint_velocities"

    def open(self, node) -> None:
        """Subscribe to the command, advertise the joint state on ``node``."""
        p = self.params
        if self.joint_velocities:
            self.command_type = M.FLOAT64_MULTI_ARRAY
            topic = p.joint_velocity_topic or "forward_velocity_controller/commands"
        else:
            topic, self.command_type = arm_command(p)
        self.command = node.subscription(topic, self.command_type, depth=1)
        self.state = node.publisher(p.joint_state_topic, M.JOINT_STATE, depth=1)

    def read_command(self, payload: bytes) -> np.ndarray:
        """(6,) joint velocities rad/s, or the twist (v, w); Ros2DecodeError when it does not decode."""
        if self.command_type == M.FLOAT64_MULTI_ARRAY:
            v = M.read_float64_multi_array(payload)
            if v.shape != (6,):
                raise M.Ros2DecodeError(f"{len(v)} joint velocities, the UR10 has 6")
            return v
        return M.read_twist(payload, self.command_type).twist_vw

    def move(self, command: np.ndarray, dt_s: float) -> np.ndarray:
        """Apply ``command`` for ``dt_s``; the joint velocities applied (6,)."""
        q0 = self.plant.joint_state()
        if self.joint_velocities:
            lim = self.plant.robot.arm.q_limits
            q1 = np.clip(q0 + command * dt_s, lim[:, 0], lim[:, 1])
            self.plant.restore({"q": q1.tolist(), "limits": self.plant.limits})
        else:
            self.plant.apply(command, dt_s)
        return (self.plant.joint_state() - q0) / dt_s

    def publish_state(self, applied: np.ndarray, now_ns: int) -> None:
        """The JointState: the joints now, the velocities ``applied``."""
        self.state.publish(M.joint_state(self.params.joint_names, self.plant.joint_state(), applied, now_ns), now_ns)


class PioneerRos2Robot:
    """The Pioneer of ``plant`` as a ROS 2 base (``cmd_vel`` in, ``odom`` out); ``arm_command``
    is the arm's option (unused here)."""

    def __init__(self, plant: PioneerPlant, params: Ros2Params, arm_command: str = "twist") -> None:
        self.plant, self.params = plant, params
        self.start = np.array(plant.x0, float)

    def open(self, node) -> None:
        topic, self.command_type = pioneer_command(self.params)
        self.command = node.subscription(topic, self.command_type, depth=1)
        self.state = node.publisher(self.params.odometry_topic, M.ODOMETRY, depth=1)

    def read_command(self, payload: bytes) -> np.ndarray:
        """(v m/s, omega rad/s) of a Twist; Ros2DecodeError when it does not decode."""
        tw = M.read_twist(payload, self.command_type).twist_vw
        return np.array([tw[0], tw[5]])

    def move(self, command: np.ndarray, dt_s: float) -> np.ndarray:
        """Drive ``command`` for ``dt_s`` (wheel limits); the (v, omega) applied."""
        rep = self.plant.robot.step(command[0], command[1], dt_s)
        return np.array([rep.applied_v[0], rep.applied_omega[0]])

    def publish_state(self, applied: np.ndarray, now_ns: int) -> None:
        """The Odometry from the start pose, the velocity ``applied``."""
        x, y, th = odometry_from_world(self.start, self.plant.robot.state[0])
        self.state.publish(M.odometry(x, y, th, applied[0], applied[1], now_ns), now_ns)
