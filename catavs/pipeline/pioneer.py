"""Line following by a Pioneer (Section IV) as stages: the target and controller settings, the
plant, and the end-of-run test, shared by :func:`catavs.runner.pioneer.simulate_pioneer` and the
``controller-pioneer`` and ``simulator`` services.

World: the line runs along world X at world Y = 0, ``line_height_m`` above the camera centre. The
robot (x, y, theta) carries the upward-looking camera on its rotation axis; the camera frame is the
robot frame (X forward, Z up).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from catavs.control.pioneer import (
    PioneerConfig,
    PioneerGains,
    PioneerTarget,
    predicted_steady_state_lateral_error,
)
from catavs.errors import ScenarioError
from catavs.geometry import pose, pose_inverse, so3_exp
from catavs.scenario import PioneerScenario
from catavs.sim.pioneer import PioneerLimits, SimulatedPioneer

__all__ = ["PioneerApplied", "PioneerPlant", "camera_pose_world", "desired_view", "pioneer_config",
           "pioneer_converged", "pioneer_plant", "pioneer_step_budget", "pioneer_target"]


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


@dataclass(frozen=True)
class PioneerApplied:
    """One plant step: the velocity applied (after the wheel limits), m/s and rad/s."""

    v: float
    omega: float
    wheel_limited: bool


class PioneerPlant:
    """The simulated Pioneer of ``scenario`` (the unicycle of :class:`SimulatedPioneer`, wheel
    limits as the scenario says) and what it owns: its track of states (x, y, theta) since the
    start, the distance travelled, the steps the wheel limits acted, and their snapshot."""

    #: The run converges by the plant's rule at its end (:meth:`outcome`), not the controller's.
    converges_by_controller = False

    def __init__(self, scenario: PioneerScenario, robot: SimulatedPioneer | None = None) -> None:
        self.scenario = scenario
        self.robot = pioneer_plant(scenario) if robot is None else robot
        self.x0 = self.robot.state[0].copy()
        self.states: list[np.ndarray] = [self.x0]
        self.distance = 0.0
        self.wheel_limited = 0

    @property
    def state(self) -> np.ndarray:
        """(3,) the current (x m, y m, theta rad)."""
        return self.robot.state[0]

    def T_world_camera(self) -> np.ndarray:
        """(4, 4) the camera (on the robot's rotation axis) in the world."""
        return camera_pose_world(self.robot.state[0])

    def T_camera_scene(self) -> np.ndarray:
        """(4, 4) what the camera sees now: the world (the line's frame) in the camera frame."""
        return pose_inverse(camera_pose_world(self.robot.state[0]))

    @property
    def T_camera_scene_star(self) -> np.ndarray:
        """(4, 4) the world in the camera frame at the desired pose (y*, theta = 0)."""
        return desired_view(self.scenario)

    def T_world_moving(self) -> np.ndarray:
        """(4, 4) the frame the robot moves (the camera on it), in the world."""
        return self.T_world_camera()

    def apply(self, v: float, omega: float, dt_s: float) -> PioneerApplied:
        """Drive (v m/s, omega rad/s) for ``dt_s``: the unicycle integrated exactly."""
        rep = self.robot.step(v, omega, dt_s)
        return self.account(float(rep.applied_v[0]), float(rep.applied_omega[0]), bool(rep.wheel_limited[0]), dt_s)

    def account(self, v: float, omega: float, wheel_limited: bool, dt_s: float) -> PioneerApplied:
        """Book a step the robot made (applied v, omega; whether the wheel limits acted): the
        distance travelled, the limit count, the state into the track. :meth:`apply` calls it; a
        driver that moved :attr:`robot` itself (:mod:`catavs.pipeline.driver`) too."""
        self.wheel_limited += int(wheel_limited)
        self.distance += abs(v) * dt_s
        self.states.append(self.robot.state[0])
        return PioneerApplied(v, omega, wheel_limited)

    def limit_counts(self) -> dict[str, int]:
        """Steps where each limit acted: wheel (the arm's velocity, position, near_singular: 0)."""
        return {"velocity": 0, "position": 0, "near_singular": 0, "wheel": self.wheel_limited}

    def converged_at_end(self, status: str) -> bool:
        """:meth:`outcome` with the scenario's h_hat (what the simulator knows)."""
        return self.outcome(status)[0]

    def end_of_run(self, step: int) -> str | None:
        """The Pioneer's end-of-run rule, after step ``step`` was applied: the robot crossed under
        the line (y <= 0: failed), or it covered ``distance_m`` along the line; else None."""
        x, y, _ = self.robot.state[0]
        if y <= 0:
            return f"step {step}: the robot crossed under the line (y <= 0)"
        if x - self.x0[0] >= self.scenario.distance_m:
            return f"covered {self.scenario.distance_m:g} m along the line"
        return None

    def outcome(self, status: str, h_hat_m: float | None = None) -> tuple[bool, float]:
        """(converged, the predicted steady-state lateral error m) of the run so far ended with
        ``status``, the law having used the height ``h_hat_m`` (default: the scenario's)."""
        sc = self.scenario
        h_hat = sc.control.h_hat_m if h_hat_m is None else h_hat_m
        pred = float(predicted_steady_state_lateral_error(sc.target.y_star_m, sc.line_height_m, h_hat,
                                                          sc.target.kind))
        return pioneer_converged(sc, np.array(self.states), status, pred), pred

    def snapshot(self) -> dict:
        """The plant's state as plain data (without the track, which grows: :meth:`restore`
        takes it back separately)."""
        return {"state": self.robot.state[0].tolist(), "x0": self.x0.tolist(), "distance": self.distance,
                "wheel_limited": self.wheel_limited}

    def restore(self, snap: dict, track: list[np.ndarray] = ()) -> None:
        """Put the plant back in the state of :meth:`snapshot` ``snap``, its track since x0 being
        ``track`` (states after x0)."""
        self.robot = SimulatedPioneer(np.array(snap["state"], float), self.robot.limits)
        self.x0, self.distance = np.array(snap["x0"], float), float(snap["distance"])
        self.wheel_limited = int(snap["wheel_limited"])
        self.states = [self.x0, *track]
