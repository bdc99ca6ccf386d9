"""Closed-loop simulation of line following with a Pioneer (Section IV).

World: the line runs along world X at world Y = 0, ``line_height_m`` above the camera centre. The
robot (x, y, theta) carries the upward-looking camera on its rotation axis; the camera frame is the
robot frame (X forward, Z up). s is measured from the line's image through the scenario's camera
(true intrinsics draw, estimated ones read), then the controller of
:mod:`catavs.control.pioneer` turns it into (v, omega), and the unicycle integrates exactly.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np

from catavs.control.pioneer import (
    PioneerState,
    pioneer_control_step,
    predicted_steady_state_lateral_error,
)
from catavs.depth import StateDepthEstimator, horizontal_line_direction
from catavs.errors import GeometryError, ScenarioError
from catavs.features import normal_from_features
from catavs.geometry import pose_inverse
from catavs.measurement import FeatureMeasurer, FeatureMode
from catavs.pipeline.pioneer import (
    camera_pose_world,
    desired_view,
    pioneer_config,
    pioneer_converged,
    pioneer_plant,
    pioneer_step_budget,
    pioneer_target,
)
from catavs.pipeline.scene import image_measurer, pioneer_line
from catavs.pipeline.streams import render_rng
from catavs.scenario import PioneerScenario, cameras
from catavs.sim.pioneer import settling_distance

#: Per-component noise of a measured normal for the online h estimate, by feature mode.
_PIONEER_DEPTH_NOISE = {"exact": 1e-6, "sampled": 1e-3, "image": 1e-3}


@dataclass
class PioneerRunResult:
    """Time series of one run (N steps) and its outcome. ``state`` is (N + 1, 3)."""

    scenario: PioneerScenario
    feature_mode: str
    seed: int
    t_s: np.ndarray
    state: np.ndarray  # (N + 1, 3) true x, y, theta
    s: np.ndarray  # (N, 2)
    s_star: np.ndarray  # s at the desired pose (y*, theta = 0)
    y_hat: np.ndarray
    theta_hat: np.ndarray
    v_cmd: np.ndarray
    omega_cmd: np.ndarray
    v_applied: np.ndarray
    omega_applied: np.ndarray
    stage: np.ndarray
    wheel_limited: np.ndarray
    lateral_error_hat: np.ndarray  # what the law regulates: y_hat - y*_hat (N,)
    y_star: float
    predicted_steady_state_error_m: float
    converged: bool
    status: str
    tracking_losses: int | None = None  # image features: frames where a line (or mark) was lost
    h_hat: np.ndarray | None = None  # (N,) online estimate of the line height (control.h_estimation: online), m
    h_sigma: np.ndarray | None = None  # (N,) its standard deviation, m

    @property
    def distance_x_m(self) -> np.ndarray:
        """a1 = x - x0: the distance covered along the line (N + 1,)."""
        return self.state[:, 0] - self.state[0, 0]

    def _tail(self) -> np.ndarray:
        """Indices of the states in the last 10 % of the distance covered."""
        d = self.distance_x_m
        return np.flatnonzero(d >= 0.9 * d[-1])

    @property
    def lateral_error_m(self) -> np.ndarray:
        return self.state[:, 1] - self.y_star

    def summary(self) -> dict:
        y_e = self.lateral_error_m
        return {
            "scenario": self.scenario.name,
            "kind": "pioneer",
            "features": self.feature_mode,
            "seed": self.seed,
            "converged": bool(self.converged),
            "status": self.status,
            "tracking_losses": self.tracking_losses,
            "iterations": int(self.t_s.size),
            "final_feature_error": float(np.linalg.norm(self.s[-1] - self.s_star))
            if self.t_s.size else None,
            "final_lateral_error_m": float(y_e[-1]),
            "final_angular_error_rad": float(self.state[-1, 2]),
            "predicted_steady_state_lateral_error_m": self.predicted_steady_state_error_m,
            "settling_distance_m": _finite_or_none(settling_distance(
                self.distance_x_m, self.state[:, 1], self.y_star, self.scenario.settle_fraction)),
            "settling_distance_to_steady_state_m": _finite_or_none(settling_distance(
                self.distance_x_m, self.state[:, 1], self.y_star + self.predicted_steady_state_error_m,
                self.scenario.settle_fraction)),
            "mean_lateral_error_last_10pct_m": float(np.mean(y_e[self._tail()])),
            "distance_travelled_m": float(self.distance_x_m[-1]),
            "target": self.scenario.target.kind,
            "h_m": self.scenario.line_height_m,
            "h_hat_m": self.scenario.control.h_hat_m,
            "wheel_limited_steps": int(np.count_nonzero(self.wheel_limited)),
            **({"h_estimation": "online", "final_h_hat_m": float(self.h_hat[-1]),
                "final_h_sigma_m": float(self.h_sigma[-1]),
                "final_h_relative_error": float(self.h_hat[-1] / self.scenario.line_height_m - 1.0)}
               if self.h_hat is not None and self.h_hat.size else {}),
        }


def _finite_or_none(x: float) -> float | None:
    """JSON has no infinity: a run that never settles reports null."""
    return float(x) if np.isfinite(x) else None


def simulate_pioneer(
    scenario: PioneerScenario,
    feature_mode: str | None = None,
    seed: int | None = None,
    progress: Callable[[int, int, float], None] | None = None,
    velocity_mps: float | None = None,
    dt_s: float | None = None,
) -> PioneerRunResult:
    """Drive until ``distance_m`` is covered along the line (or the step budget runs out)."""
    seed = scenario.seed if seed is None else seed
    mode = FeatureMode(feature_mode or scenario.features.mode)
    rng = render_rng(seed)
    camera_true, camera_est = cameras(scenario)
    h = scenario.line_height_m
    line_w = pioneer_line(scenario)
    c = scenario.control
    v = c.v_mps if velocity_mps is None else velocity_mps
    dt = c.dt_s if dt_s is None else dt_s
    y_star = scenario.target.y_star_m
    config = pioneer_config(scenario, v)
    # s* through the same measurement model as s, without noise (teach by showing); for images,
    # the desired image tracked the same way, over a few frames
    if mode is FeatureMode.IMAGE:
        exact = image_measurer(scenario, line_w, camera_true, camera_est, rng, average_frames=5)
    else:
        exact = FeatureMeasurer(camera_true, camera_est, mode, scenario.features.step_px, 0.0,
                                fit=scenario.features.fit)
    # s at the desired pose (y*, theta = 0): the target itself for a features target, and the
    # reference of final_feature_error for both kinds.
    T_c_w = desired_view(scenario)
    s_k, ok, _ = exact.measure(line_w.transformed(T_c_w), T_c_w)
    if not ok.all():
        raise ScenarioError("target: the line is not visible at the desired pose")
    s_star = s_k[0]
    target = pioneer_target(scenario, s_star)
    if mode is FeatureMode.IMAGE:
        measurer = image_measurer(scenario, line_w, camera_true, camera_est, rng)
    else:
        measurer = FeatureMeasurer(camera_true, camera_est, mode, scenario.features.step_px,
                                   scenario.features.amplitude_px(), rng, scenario.features.fit)
    robot = pioneer_plant(scenario)
    x0 = robot.state[0].copy()
    n_max = pioneer_step_budget(scenario, v, dt)
    states = [x0]
    rows: list[tuple] = []
    status, ctrl_state = "step limit reached", PioneerState()
    depth = None
    # online: the line's distance d estimated from its normal's motion while driving (catavs.depth);
    # the height the law needs is h = d |(n_x, n_y)| (the line's closest point is straight above
    # the line's foot: n_z = y / d). Started from h_hat_m, i.e. d_0 = h_hat / |(n_x, n_y)| at step 0.
    n_prev = twist_prev = None
    h_rows: list[tuple[float, float]] = []
    for step in range(n_max):
        st = states[-1]
        if st[0] - x0[0] >= scenario.distance_m:
            status = f"covered {scenario.distance_m:g} m along the line"
            break
        T_c_w = pose_inverse(camera_pose_world(st))
        try:
            lines_c = line_w.transformed(T_c_w)
        except GeometryError:
            status = f"step {step}: the camera passed under the line (y = 0): degenerate, stopped"
            break
        s_k, ok, _ = measurer.measure(lines_c, T_c_w)
        if not ok.all():
            status = f"step {step}: the line is lost (out of view, or y <= 0)"
            break
        if c.h_estimation == "online":
            n_now = normal_from_features(s_k)
            lateral = float(np.hypot(n_now[0, 0], n_now[0, 1]))
            if depth is None:
                depth = StateDepthEstimator(np.array([c.h_hat_m / lateral]),
                                            sigma_n=_PIONEER_DEPTH_NOISE[mode.value], q=1e-8)
            elif n_prev is not None:
                depth.step(n_prev, n_now, horizontal_line_direction(n_now), twist_prev, dt)
            n_prev = n_now
            config = replace(config, h_hat=float(depth.h_hat[0]) * lateral)
            h_rows.append((float(depth.h_hat[0]) * lateral, float(depth.h_sigma[0]) * lateral))
        cmd, ctrl_state = pioneer_control_step(s_k[0], config, target, ctrl_state)
        twist_prev = np.array([cmd.v, 0.0, 0.0, 0.0, 0.0, cmd.omega])
        rep = robot.step(cmd.v, cmd.omega, dt)
        rows.append((s_k[0], cmd.y_hat, cmd.theta_hat, cmd.v, cmd.omega, float(rep.applied_v[0]),
                     float(rep.applied_omega[0]), cmd.stage, bool(rep.wheel_limited[0]), cmd.lateral_error))
        new = robot.state[0]
        if new[1] <= 0:
            status = f"step {step}: the robot crossed under the line (y <= 0)"
            states.append(new)
            break
        states.append(new)
        if progress is not None:
            progress(step + 1, n_max, abs(new[1] - y_star))
    N = len(rows)
    state = np.array(states)
    col = list(zip(*rows, strict=True)) if rows else [[]] * 10
    h_final = h_rows[-1][0] if h_rows else c.h_hat_m
    pred = float(predicted_steady_state_lateral_error(y_star, h, h_final, scenario.target.kind))
    converged = pioneer_converged(scenario, state, status, pred)
    return PioneerRunResult(
        scenario=scenario, feature_mode=mode.value, seed=seed, t_s=np.arange(1, N + 1) * dt,
        state=state, s=np.array(col[0]).reshape(N, 2), s_star=s_star,
        y_hat=np.array(col[1], dtype=float), theta_hat=np.array(col[2], dtype=float),
        v_cmd=np.array(col[3], dtype=float), omega_cmd=np.array(col[4], dtype=float),
        v_applied=np.array(col[5], dtype=float), omega_applied=np.array(col[6], dtype=float),
        stage=np.array(col[7], dtype=int), wheel_limited=np.array(col[8], dtype=bool),
        lateral_error_hat=np.array(col[9], dtype=float),
        y_star=y_star, predicted_steady_state_error_m=pred, converged=bool(converged), status=status,
        tracking_losses=measurer.lost_events if mode is FeatureMode.IMAGE else None,
        h_hat=np.array([r[0] for r in h_rows]) if depth is not None else None,
        h_sigma=np.array([r[1] for r in h_rows]) if depth is not None else None,
    )
