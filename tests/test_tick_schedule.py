"""The service runner's fixed-rate tick schedule (deadlines do not drift by the tick's duration;
missed deadlines are skipped and counted as ``ticks_late``) and the ROS 2 robot moving for the
wall-clock time since its previous tick."""

from __future__ import annotations

from collections import Counter

import pytest

from catavs.runtime.service import _next_deadline
from services.ros2_robot import Ros2RobotParams, Ros2RobotService


def test_a_tick_on_time_schedules_the_next_one_period_after_its_deadline_not_after_its_end():
    c = Counter()
    assert _next_deadline(10.0, 0.04, 10.03, c) == pytest.approx(10.04)  # the tick took 30 ms of 40
    assert c["ticks_late"] == 0


def test_a_tick_that_overran_skips_the_deadlines_it_missed_and_counts_them():
    c = Counter()
    # deadline 0, period 1: the tick ended at 3.5, so the ticks due at 1, 2 and 3 were missed
    assert _next_deadline(0.0, 1.0, 3.5, c) == pytest.approx(4.0)
    assert c["ticks_late"] == 3
    assert _next_deadline(4.0, 1.0, 5.0, c) == pytest.approx(5.0)  # ended exactly at the next: on time
    assert _next_deadline(5.0, 1.0, 6.25, c) == pytest.approx(7.0)  # 6 missed
    assert c["ticks_late"] == 4


def test_the_ros2_robot_moves_for_the_time_since_its_previous_tick_capped_by_its_watchdog():
    robot = Ros2RobotService(Ros2RobotParams(scenario="arm-eye-in-hand", command_timeout_ms=500.0))
    assert robot._elapsed_s(100.0) == robot.dt  # the first tick: one period
    assert robot._elapsed_s(100.06) == pytest.approx(0.06)  # a late tick moves it further
    assert robot._elapsed_s(103.0) == pytest.approx(0.5)  # never past its own watchdog's timeout
