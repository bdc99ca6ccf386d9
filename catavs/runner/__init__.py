"""Closed-loop simulations of the built-in and user scenarios (no I/O: results are arrays): the
robots' sides of the one loop (:mod:`catavs.pipeline.loop`) and their registry
(:mod:`catavs.runner.robots`)."""

from __future__ import annotations

from catavs.runner.arm import ArmRunResult, simulate_arm
from catavs.runner.pioneer import PioneerRunResult, simulate_pioneer
from catavs.runner.robots import ROBOTS, robot_for, robot_of, simulate

__all__ = ["ROBOTS", "ArmRunResult", "PioneerRunResult", "robot_for", "robot_of", "simulate", "simulate_arm",
           "simulate_pioneer"]
