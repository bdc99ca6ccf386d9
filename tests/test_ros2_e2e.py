"""End to end through ROS 2 (slow): arm-eye-in-hand and pioneer-para through the distributed
pipeline with ``driver: ros2`` against the simulator presenting itself as a ROS 2 robot
(``ros2-robot``: joint velocities / cmd_vel in, JointState / Odometry out, rmw_zenoh's wire
format), in real time, converge with results equal to the in-process lock-step run's (image
features, same seed) within the real-time noise: frames the pipeline could not keep up with, the
watchdog's holds, the state arriving a tick late.

The time to converge is compared in the robot's time: the robot moves in wall-clock time, so
a loop that ran slower than its rate on a loaded machine (the driver's ticks late) converges
in fewer driver steps of more motion each; the driver's wall-clock run time is what equals the
lock-step run's steps x dt (seen: 433 steps at 22.4 Hz of 25 in 19.3 s, against 475 x 0.04 s = 19.0 s)."""

from __future__ import annotations

import pytest

from catavs.runner import simulate
from catavs.runtime.launch import default_launch
from catavs.runtime.realtime import realtime_summary
from catavs.runtime.run import run_launch
from catavs.scenario import load_scenario

pytestmark = pytest.mark.slow


def _ros2_run(tmp_path, scenario: str) -> dict:
    rec = tmp_path / "run.mcap"
    launch = default_launch(scenario, record=str(rec), camera_format="jpeg", driver="ros2")
    robot = "arm" if scenario.startswith("arm") else "pioneer"
    run = run_launch(launch, robot, log_dir=tmp_path / "logs", timeout_s=600)
    assert rec.is_file(), run
    assert run.end is not None
    return realtime_summary(rec)


def _lockstep_time_s(scenario: str, lock: dict) -> float:
    return lock["iterations"] * load_scenario(scenario).control.dt_s


def test_arm_eye_in_hand_through_ros2_matches_the_lockstep_run(tmp_path):
    lock = simulate(load_scenario("arm-eye-in-hand"), "image").summary()
    rt = _ros2_run(tmp_path, "arm-eye-in-hand")
    assert lock["converged"] and rt["converged"], rt
    t_lock = _lockstep_time_s("arm-eye-in-hand", lock)
    assert abs(rt["run_time_s"] - t_lock) <= 0.1 * t_lock, (rt, lock)
    assert abs(rt["final_translation_error_m"] - lock["final_translation_error_m"]) < 2e-3, (rt, lock)
    assert abs(rt["final_rotation_error_deg"] - lock["final_rotation_error_deg"]) < 0.1, (rt, lock)


def test_pioneer_para_through_ros2_matches_the_lockstep_run(tmp_path):
    lock = simulate(load_scenario("pioneer-para"), "image").summary()
    rt = _ros2_run(tmp_path, "pioneer-para")
    assert lock["converged"] and rt["converged"], rt
    assert abs(rt["final_lateral_error_m"] - lock["final_lateral_error_m"]) < 0.01, (rt, lock)
    assert abs(rt["final_angular_error_rad"] - lock["final_angular_error_rad"]) < 0.01, (rt, lock)
    assert rt["status"].startswith("covered 12 m"), rt  # the robot's odometry, not the driver's count
    t_lock = _lockstep_time_s("pioneer-para", lock)
    assert abs(rt["run_time_s"] - t_lock) <= 0.1 * t_lock, (rt, lock)
