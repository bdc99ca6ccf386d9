"""ros2-robot: the simulator presenting itself as a ROS 2 robot over rmw_zenoh's wire format, so
the whole ROS 2 path (``driver: ros2``) runs end to end without a ROS installation.

Every ``dt_s`` of wall-clock time it applies the latest command for the time elapsed since its
previous tick (a real robot moves in physical time: a late tick moves it further) and publishes
its state, as a ros2_control / Pioneer driver would:

* arm (UR10 of the scenario): ``arm_command: joint_velocities`` (default) integrates the joint
  velocities of ``std_msgs/msg/Float64MultiArray`` on ``joint_velocity_topic`` (ros2_control's
  forward velocity controller: q += qd dt, clipped to the joint limits); ``arm_command: twist``
  moves the tool by the ``geometry_msgs/msg/TwistStamped`` on ``command_topic`` (in the
  controller's frame, through the arm's damped pseudo-inverse, with its velocity and position
  limits). It publishes ``sensor_msgs/msg/JointState`` (UR joint names, positions, the velocities
  applied) on ``joint_state_topic``;
* Pioneer: ``geometry_msgs/msg/Twist`` (or TwistStamped) on ``cmd_vel`` (wheel limits),
  ``nav_msgs/msg/Odometry`` on ``odom`` relative to where it started;
* ``images: true``: ``sensor_msgs/msg/Image`` (mono8) on ``image_topic`` (default ``camera/image_raw``)
  rendered through the scenario's true camera from the true pose.

Each robot's side (topics, command decoding, motion, state) is :mod:`catavs.ros2.robot`, named by
the robot's registry entry. Its own firmware watchdog: no command for ``command_timeout_ms`` -> it
stops (zero velocity). A sample without rmw_zenoh's attachment, or that does not decode, is dropped, counted and logged.
Stamps are wall-clock ns (header stamps and attachments).
"""

from __future__ import annotations

import logging
import time
from collections import Counter
from typing import Literal

import numpy as np
from pydantic import Field

from catavs.ros2 import messages as M
from catavs.runner.robots import robot_for
from catavs.runtime.service import Service
from catavs.scenario import Scenario

from .common import ServiceParams
from .ros2_driver import Ros2Params, ros2_session

__all__ = ["Ros2RobotParams", "Ros2RobotService"]

log = logging.getLogger(__name__)


class Ros2RobotParams(ServiceParams):
    ros2: Ros2Params = Field(default_factory=lambda: Ros2Params(node_name="catavs_sim_robot"))
    arm_command: Literal["joint_velocities", "twist"] = Field("joint_velocities",
                                                              description="Arm: what moves the robot.")
    command_timeout_ms: float = Field(500.0, gt=0, description="The robot's own watchdog.")
    images: bool = Field(False, description="Publish rendered sensor_msgs/Image frames.")


class Ros2RobotService(Service):
    name = "ros2-robot"

    def __init__(self, params: Ros2RobotParams, scenario: Scenario | None = None) -> None:
        self.params = params
        self.scenario, self.seed, self.keys = params.load(scenario)
        sc = self.scenario
        robot = robot_for(sc)  # the registry's entry: the plant, the robot's ROS 2 side, the velocity fields
        self.dt = sc.control.dt_s
        self.tick_period_s = self.dt
        self.router_port: int | None = None  # set by the service runner
        self.plant = robot.plant(sc)
        self.side = robot.ros2_robot(self.plant, params.ros2, params.arm_command)  # catavs.ros2.robot
        self.velocity = np.zeros(len(robot.velocity_fields))  # joint velocities / twist (arm), (v, omega) (Pioneer)
        self._last_command: float | None = None
        self._last_tick: float | None = None  # monotonic time of the previous tick
        self.dropped: Counter[str] = Counter()
        self.commands_received = 0
        self.session = self.node = None
        self._stage = None

    @property
    def robot(self):
        """The simulated robot (the plant's: the arm or free flyer, or the unicycle)."""
        return self.plant.robot

    # --- wiring -------------------------------------------------------------------------------------
    def on_start(self) -> list:
        from catavs.ros2.node import RosNode

        p = self.params.ros2
        self.session = ros2_session(p, self.router_port)
        self.node = RosNode(self.session, p.node_name, p.namespace, p.domain_id, p.distro)
        self.side.open(self.node)
        if self.params.images:
            from catavs.pipeline.camera import CameraStage
            from catavs.pipeline.streams import render_rng
            from catavs.scenario import cameras

            setup = robot_for(self.scenario).image_setup(self.scenario)
            true, est = cameras(self.scenario)
            self._stage = CameraStage(setup.scene, true, est, setup.spec, render_rng(self.seed), setup.lines_scene)
            self._image = self.node.publisher(p.image_topic or "camera/image_raw", M.IMAGE, depth=1)
        self._publish_state(np.zeros_like(self.velocity))
        return []

    def on_stop(self) -> list:
        if self.node is not None:
            self.node.close()
        if self.session is not None:
            self.session.close()
        return []

    def _drop(self, reason: str, detail: str) -> None:
        self.dropped[reason] += 1
        if self.dropped[reason] <= 10 or self.dropped[reason] % 1000 == 0:
            log.warning("ros2-robot: dropped a command (%s, %d so far): %s", reason, self.dropped[reason], detail)

    # --- the robot ----------------------------------------------------------------------------------
    def _take_command(self) -> None:
        for s in self.side.command.take():
            if s.attachment is None:
                self._drop("no_attachment", s.key)
                continue
            try:
                v = self.side.read_command(s.payload)
            except M.Ros2DecodeError as exc:
                self._drop("bad_command", str(exc))
                continue
            if not np.isfinite(v).all():
                self._drop("not_finite", s.key)
                continue
            self.velocity, self._last_command = v, time.monotonic()
            self.commands_received += 1

    def _elapsed_s(self, now: float) -> float:
        """The wall-clock time the robot moved for since its previous tick (a real robot moves in
        physical time, so a tick that came late moves it further): ``dt_s`` on the first tick, at
        most ``command_timeout_ms`` (its watchdog would have stopped it by then)."""
        last, self._last_tick = self._last_tick, now
        if last is None:
            return self.dt
        return min(now - last, self.params.command_timeout_ms / 1000.0)

    def tick(self) -> list:
        self._take_command()
        now = time.monotonic()
        dt = self._elapsed_s(now)
        stale = self._last_command is None or now - self._last_command > self.params.command_timeout_ms / 1000.0
        command = np.zeros_like(self.velocity) if stale else self.velocity
        self._publish_state(self.side.move(command, dt))
        return []

    def _publish_state(self, applied: np.ndarray) -> None:
        now = time.time_ns()
        self.side.publish_state(applied, now)
        if self._stage is not None:
            self._image.publish(M.image(self._stage.render(self.plant.T_camera_scene()).image, now), now)
