"""Each robot's parts, named by its registry entry (catavs.runner.robots): the drivers hold the
plant (a plant restored mid-run is the one they move, no new driver needed), the ROS 2 driver and
the simulated ROS 2 robot speak the same topics, the simulator takes only its robot's commands."""

from __future__ import annotations

import numpy as np
import pytest

from catavs.ros2 import messages as M
from catavs.ros2.driver import Ros2Params
from catavs.runner.robots import ROBOTS, robot_for
from catavs.scenario import load_scenario
from catavs.services.simulator import SimulatorParams, SimulatorService

SCENARIOS = ["arm-eye-in-hand", "arm-eye-to-hand", "pioneer-para"]


class _Node:
    """Records what a side of the ROS 2 link subscribes to and publishes."""

    def __init__(self) -> None:
        self.subscribed: list[tuple[str, str]] = []
        self.published: list[tuple[str, str]] = []

    def subscription(self, topic, ros_type, depth=1):
        self.subscribed.append((topic, ros_type))
        return object()

    def publisher(self, topic, ros_type, depth=1):
        self.published.append((topic, ros_type))
        return object()


def test_a_restored_pioneer_plant_is_the_one_its_drivers_move():
    sc = load_scenario("pioneer-para")
    entry = robot_for(sc)
    plant = entry.plant(sc)
    sim, ros2 = entry.simulated_driver(plant), entry.ros2_driver(plant, Ros2Params())
    start = plant.x0.copy()
    snap = {**plant.snapshot(), "state": [3.0, 0.7, 0.2]}
    plant.restore(snap)
    assert sim.robot is plant.robot and ros2.robot is plant.robot
    np.testing.assert_array_equal(ros2.start, start)  # odometry stays relative to where the run started
    step = sim.apply_velocity(np.array([0.1, 0.0]), 1.0)
    np.testing.assert_allclose(plant.state, [3.0 + 0.1 * np.cos(0.2), 0.7 + 0.1 * np.sin(0.2), 0.2], atol=1e-12)
    np.testing.assert_allclose(step.applied, [0.1, 0.0])


@pytest.mark.parametrize("scenario", SCENARIOS)
@pytest.mark.parametrize("ros2", [Ros2Params(), Ros2Params(command_type="TwistStamped", command_topic="base/cmd"),
                                  Ros2Params(command_type="Twist", joint_velocity_topic=None)])
def test_the_ros2_driver_and_the_simulated_ros2_robot_speak_the_same_topics(scenario, ros2):
    sc = load_scenario(scenario)
    entry = robot_for(sc)
    driver_topics = entry.ros2_driver.ros_topics(ros2)
    node = _Node()
    entry.ros2_robot(entry.plant(sc), ros2, "twist").open(node)  # the arm moved by the twist the driver sends
    assert node.subscribed[0] in driver_topics  # what the robot takes, the driver publishes
    assert node.published == [driver_topics[1]]  # what the robot reports, the driver reads
    node = _Node()
    entry.ros2_robot(entry.plant(sc), ros2, "joint_velocities").open(node)
    if entry.name == "arm":
        assert node.subscribed == [(ros2.joint_velocity_topic or "forward_velocity_controller/commands",
                                    M.FLOAT64_MULTI_ARRAY)]
        assert (ros2.joint_velocity_topic is not None) == (node.subscribed[0] in driver_topics)
    else:  # the Pioneer has one kind of command
        assert node.subscribed[0] == driver_topics[0]


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_the_simulator_takes_only_its_robots_commands(scenario):
    sim = SimulatorService(SimulatorParams(scenario=scenario))
    other = {r.command_type for r in ROBOTS.values()} - {sim.robot_spec.command_type}
    (_, accepted), = sim.inputs
    assert sim.robot_spec.command_type in accepted and not other & set(accepted)
