"""The ROS 2 driver of the simulator service (``driver: ros2``): it lives in the library,
:mod:`catavs.ros2.driver` (each robot's driver class is named by its registry entry); these names
are re-exported here for the services and the deployment."""

from __future__ import annotations

from catavs.ros2.driver import (
    UR_JOINT_NAMES,
    Ros2ArmDriver,
    Ros2Params,
    Ros2PioneerDriver,
    _Ros2Base,
    arm_command,
    driver_ros_keys,
    odometry_from_world,
    pioneer_command,
    ros2_session,
    world_from_odometry,
)

__all__ = ["UR_JOINT_NAMES", "Ros2ArmDriver", "Ros2Params", "Ros2PioneerDriver", "_Ros2Base", "arm_command",
           "driver_ros_keys", "odometry_from_world", "pioneer_command", "ros2_session", "world_from_odometry"]
