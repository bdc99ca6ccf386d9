"""Line following by a Pioneer (Section IV) as stages: the target and controller settings, the
plant, and the end-of-run test, shared by :func:`catavs.runner.pioneer.simulate_pioneer` and the
``controller-pioneer`` and ``simulator`` services.

World: the line runs along world X at world Y = 0, ``line_height_m`` above the camera centre. The
robot (x, y, theta) carries the upward-looking camera on its rotation axis; the camera frame is the
robot frame (X forward, Z up).
"""

from __future__ import annotations

import numpy as np

from catavs.control.pioneer import PioneerConfig, PioneerGains, PioneerTarget
from catavs.errors import ScenarioError
from catavs.geometry import pose, pose_inverse, so3_exp
from catavs.scenario import PioneerScenario
from catavs.sim.pioneer import PioneerLimits, SimulatedPioneer

__all__ = ["camera_pose_world", "desired_view", "pioneer_config", "pioneer_converged", "pioneer_plant",
           "pioneer_step_budget", "pioneer_target"]


def camera_pose_world(state: np.ndarray) -> np.ndarray:
    """``T_world_camera`` (4, 4) of a robot state (x, y, theta)."""
    return pose(so3_exp(np.array([0.0, 0.0, state[2]])), np.array([state[0], state[1], 0.0]))


def desired_view(scenario: PioneerScenario) -> np.ndarray:
    """``T_camera_world`` at the desired pose (y*, theta = 0), where s* is taught."""
    return pose_inverse(camera_pose_world(np.array([0.0, scenario.target.y_star_m, 0.0])))


def pioneer_target(scenario: PioneerScenario, s_star: np.ndarray) -> PioneerTarget:
    """The regulated target: taught features ``s_star`` (2,), or the metric y*."""
    if scenario.target.kind == "features":
        return PioneerTarget.features(np.asarray(s_star, dtype=float).reshape(2))
    return PioneerTarget.metric(scenario.target.y_star_m)


def pioneer_config(scenario: PioneerScenario, v: float | None = None) -> PioneerConfig:
    c = scenario.control
    v = c.v_mps if v is None else v
    if v <= 0:
        raise ScenarioError("control.v_mps: must be > 0 to follow a line (the law needs v != 0)")
    return PioneerConfig(PioneerGains(c.Kp, c.Kd), c.h_hat_m, v, c.theta_switch_rad, c.theta_resume_rad)


def pioneer_plant(scenario: PioneerScenario) -> SimulatedPioneer:
    """The unicycle at the scenario's initial state, wheel-speed limits as the scenario says."""
    limits = PioneerLimits() if scenario.wheel_limits else PioneerLimits(max_wheel_speed_mps=np.inf)
    x0 = np.array([0.0, scenario.initial_y_m, np.radians(scenario.initial_theta_deg)])
    return SimulatedPioneer(x0, limits)


def pioneer_step_budget(scenario: PioneerScenario, v: float, dt: float) -> int:
    """Steps allowed: three times what covering the distance takes at speed v."""
    return int(np.ceil(3.0 * scenario.distance_m / (v * dt))) + 1


def pioneer_converged(scenario: PioneerScenario, state: np.ndarray, status: str, predicted_error_m: float) -> bool:
    """Over the last 10 % of the distance (states (N + 1, 3)), the mean lateral error is within
    tolerance of its predicted steady state and the mean heading within tolerance of 0 (means:
    noise); and the run covered its distance."""
    d = state[:, 0] - state[0, 0]
    tail = d >= 0.9 * d[-1]
    y_star = scenario.target.y_star_m
    return bool(
        status.startswith("covered")
        and abs(float(np.mean(state[tail, 1])) - y_star - predicted_error_m) < scenario.convergence_lateral_m
        and abs(float(np.mean(state[tail, 2]))) < scenario.convergence_angle_rad
    )
