"""Closed-loop simulation of line following with a Pioneer (Section IV).

World: the line runs along world X at world Y = 0, ``line_height_m`` above the camera centre. The
robot (x, y, theta) carries the upward-looking camera on its rotation axis; the camera frame is the
robot frame (X forward, Z up). s is measured from the line's image through the scenario's camera
(true intrinsics draw, estimated ones read), then the controller of
:mod:`catavs.control.pioneer` turns it into (v, omega), and the unicycle integrates exactly.
:class:`PioneerLoop` is the Pioneer's side of the one loop (:func:`catavs.pipeline.loop.run_loop`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np

from catavs.control.pioneer import (
    PioneerState,
    pioneer_control_step,
)
from catavs.depth import StateDepthEstimator, horizontal_line_direction
from catavs.errors import GeometryError, ScenarioError
from catavs.features import normal_from_features
from catavs.measurement import FeatureMode
from catavs.pipeline.loop import LoopStep, summary_head, teach
from catavs.pipeline.pioneer import (
    PioneerPlant,
    desired_view,
    pioneer_config,
    pioneer_step_budget,
    pioneer_target,
)
from catavs.pipeline.scene import pioneer_line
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
            **summary_head(self),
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


class PioneerLoop:
    """The Pioneer's side of :func:`catavs.pipeline.loop.run_loop`: the plant
    (:class:`~catavs.pipeline.pioneer.PioneerPlant`), the law of :mod:`catavs.control.pioneer`
    with the height known or estimated online, and the run's time series.
    ``velocity_mps`` / ``dt_s`` override the scenario's."""

    def __init__(self, scenario: PioneerScenario, mode: FeatureMode, seed: int,
                 velocity_mps: float | None = None, dt_s: float | None = None) -> None:
        self.scenario, self.mode, self.seed = scenario, mode, seed
        self.camera_true, self.camera_est = cameras(scenario)
        self.lines_scene = pioneer_line(scenario)
        c = scenario.control
        self.v = c.v_mps if velocity_mps is None else velocity_mps
        self.dt = c.dt_s if dt_s is None else dt_s
        self.config = pioneer_config(scenario, self.v)
        self.T_camera_scene_star = desired_view(scenario)
        self.normals = False
        self.plant: PioneerPlant | None = None
        self.budget = pioneer_step_budget(scenario, self.v, self.dt)
        self.rows: list[tuple] = []
        self.ctrl_state = PioneerState()
        # online: the line's distance d estimated from its normal's motion while driving
        # (catavs.depth); the height the law needs is h = d |(n_x, n_y)| (the line's closest point
        # is straight above the line's foot: n_z = y / d). Started from h_hat_m, i.e.
        # d_0 = h_hat / |(n_x, n_y)| at step 0.
        self.depth: StateDepthEstimator | None = None
        self.n_prev = self.twist_prev = None
        self.h_rows: list[tuple[float, float]] = []

    def start(self, teacher) -> None:
        """s* taught at the desired pose (y*, theta = 0): the target itself for a features target,
        and the reference of final_feature_error for both kinds; then the plant at its start."""
        s_k, ok = teach(teacher, self.lines_scene, self.T_camera_scene_star)
        if not ok.all():
            raise ScenarioError("target: the line is not visible at the desired pose")
        self.s_star = s_k[0]
        self.target = pioneer_target(self.scenario, self.s_star)
        self.plant = PioneerPlant(self.scenario)

    def view(self, step: int) -> tuple[np.ndarray, object] | str:
        T_c_w = self.plant.T_camera_scene()
        try:
            return T_c_w, self.lines_scene.transformed(T_c_w)
        except GeometryError:
            return f"step {step}: the camera passed under the line (y = 0): degenerate, stopped"

    def control(self, step: int, s_k: np.ndarray, ok: np.ndarray, T_camera_scene: np.ndarray) -> LoopStep:
        if not ok.all():
            return LoopStep(None, f"step {step}: the line is lost (out of view, or y <= 0)")
        c = self.scenario.control
        if c.h_estimation == "online":
            n_now = normal_from_features(s_k)
            lateral = float(np.hypot(n_now[0, 0], n_now[0, 1]))
            if self.depth is None:
                self.depth = StateDepthEstimator(np.array([c.h_hat_m / lateral]),
                                                 sigma_n=_PIONEER_DEPTH_NOISE[self.mode.value], q=1e-8)
            elif self.n_prev is not None:
                self.depth.step(self.n_prev, n_now, horizontal_line_direction(self.n_prev), self.twist_prev, self.dt)
            self.n_prev = n_now
            self.config = replace(self.config, h_hat=float(self.depth.h_hat[0]) * lateral)
            self.h_rows.append((float(self.depth.h_hat[0]) * lateral, float(self.depth.h_sigma[0]) * lateral))
        cmd, self.ctrl_state = pioneer_control_step(s_k[0], self.config, self.target, self.ctrl_state)
        self.twist_prev = np.array([cmd.v, 0.0, 0.0, 0.0, 0.0, cmd.omega])
        self._s = s_k[0]
        return LoopStep(cmd, "running")

    def apply(self, step: int, answer: LoopStep) -> None:
        cmd = answer.command
        a = self.plant.apply(cmd.v, cmd.omega, self.dt)
        self.rows.append((self._s, cmd.y_hat, cmd.theta_hat, cmd.v, cmd.omega, a.v, a.omega, cmd.stage,
                          a.wheel_limited, cmd.lateral_error))

    def progress_error(self, answer: LoopStep) -> float:
        return abs(self.plant.state[1] - self.scenario.target.y_star_m)

    def end_of_run(self, step: int) -> str | None:
        return self.plant.end_of_run(step)

    def result(self, status: str, converged: bool, n: int, measurer) -> PioneerRunResult:
        """The run's time series; converged by the Pioneer's own rule (the plant's outcome)."""
        sc, c = self.scenario, self.scenario.control
        N = len(self.rows)
        state = np.array(self.plant.states)
        col = list(zip(*self.rows, strict=True)) if self.rows else [[]] * 10
        converged, pred = self.plant.outcome(status, self.h_rows[-1][0] if self.h_rows else c.h_hat_m)
        online = self.depth is not None
        return PioneerRunResult(
            scenario=sc, feature_mode=self.mode.value, seed=self.seed, t_s=np.arange(1, N + 1) * self.dt,
            state=state, s=np.array(col[0]).reshape(N, 2), s_star=self.s_star,
            y_hat=np.array(col[1], dtype=float), theta_hat=np.array(col[2], dtype=float),
            v_cmd=np.array(col[3], dtype=float), omega_cmd=np.array(col[4], dtype=float),
            v_applied=np.array(col[5], dtype=float), omega_applied=np.array(col[6], dtype=float),
            stage=np.array(col[7], dtype=int), wheel_limited=np.array(col[8], dtype=bool),
            lateral_error_hat=np.array(col[9], dtype=float),
            y_star=sc.target.y_star_m, predicted_steady_state_error_m=pred, converged=bool(converged),
            status=status, tracking_losses=measurer.lost_events if self.mode is FeatureMode.IMAGE else None,
            h_hat=np.array([r[0] for r in self.h_rows]) if online else None,
            h_sigma=np.array([r[1] for r in self.h_rows]) if online else None,
        )


def simulate_pioneer(
    scenario: PioneerScenario,
    feature_mode: str | None = None,
    seed: int | None = None,
    progress: Callable[[int, int, float], None] | None = None,
    velocity_mps: float | None = None,
    dt_s: float | None = None,
) -> PioneerRunResult:
    """Drive until ``distance_m`` is covered along the line (or the step budget runs out)."""
    from catavs.runner.robots import simulate

    return simulate(scenario, feature_mode, seed, progress, velocity_mps=velocity_mps, dt_s=dt_s)
