"""Closed-loop simulation of a 6-DOF positioning task (Section III), eye-in-hand or eye-to-hand.

Frames: ``world``; the camera ``c`` (eye-in-hand: the tool; eye-to-hand: fixed at the world
origin); the target ``o`` holding the lines (eye-in-hand: the world itself); the robot ``base``.

Choices the paper leaves open (written down in the README):
* eye-in-hand: the world frame is the desired camera frame; the initial camera pose is the
  displacement ``(t, theta-u)`` expressed in it.
* eye-to-hand: the object is displaced in the camera frame: ``p0 = p* + t``, ``R0 = R(theta-u) R*``.
* s* is measured at the desired pose through the same measurement model without noise (teach
  by showing): calibration errors act identically on s and s*.
* L_hat at the current pose uses the estimated 3-D lines moved by the true current pose.

:class:`ArmLoop` is the arm's side of the one loop (:func:`catavs.pipeline.loop.run_loop`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from catavs.errors import CatavsError, ScenarioError
from catavs.feature_sets import NORMAL_SETS
from catavs.geometry import pose_error
from catavs.lines import PluckerLine
from catavs.measurement import FeatureMode
from catavs.pipeline.arm import (
    DEGENERATE_NZ_RUN,
    ArmController,
    ArmPlant,
    arm_task,
    build_lines,
    model_lines,
    near_degenerate,
    perturb_directions,
)
from catavs.pipeline.loop import TEACH_FRAMES, LoopStep, summary_head, teach
from catavs.pipeline.streams import model_rng
from catavs.scenario import ArmScenario

#: A step whose applied twist differs from the commanded one by more than this fraction of the
#: command's norm is marked (the damped inverse kinematics near a singularity, a limit).
TWIST_TOLERANCE = 0.05

@dataclass
class ArmRunResult:
    """Time series of one run (N steps) and its outcome."""

    scenario: ArmScenario
    feature_mode: str
    seed: int
    t_s: np.ndarray  # (N,)
    s: np.ndarray  # (N, 2k)
    s_star: np.ndarray  # (2k,)
    twist_commanded: np.ndarray  # (N, 6)
    twist_applied: np.ndarray  # (N, 6)
    gain: np.ndarray  # (N,)
    saturated: np.ndarray  # (N,) bool
    T_world_camera: np.ndarray  # (N + 1, 4, 4)
    T_world_target: np.ndarray  # (N + 1, 4, 4)
    translation_error_m: np.ndarray  # (N + 1,)
    rotation_error_deg: np.ndarray  # (N + 1,)
    joints_rad: np.ndarray | None  # (N + 1, 6) for an arm
    lines_target: PluckerLine  # the lines in the target frame
    T_world_camera_desired: np.ndarray
    T_world_target_desired: np.ndarray
    rank: int  # of L_hat at the desired pose
    condition_number: float
    rank_steps: np.ndarray  # (N,) rank of the L_hat used at each step
    condition_steps: np.ndarray  # (N,) its condition number
    converged: bool
    status: str
    tracking_losses: int | None = None  # image features: frames where a line (or mark) was lost
    limits_hit: dict = field(default_factory=dict)
    feature_set: str = "paper"
    h_hat: np.ndarray | None = None  # (N, k) online depth estimates (m), interaction: estimated
    h_sigma: np.ndarray | None = None  # (N, k) their standard deviations (m)
    h_true: np.ndarray | None = None  # (N, k) the true distances at those steps (m)
    h_information: np.ndarray | None = None  # (k,) accumulated information of each estimate
    h_mean_nis: np.ndarray | None = None  # (k,) mean NIS of each line's filter (about 2 if consistent)

    @property
    def error_norm(self) -> np.ndarray:
        return np.linalg.norm(self.s - self.s_star, axis=1)

    @property
    def twist_deviation(self) -> np.ndarray:
        """(N,) |twist_applied - twist_commanded| / |twist_commanded| (0 where the command is 0):
        how far the robot did not do what it was told (damped inverse kinematics, limits)."""
        diff = np.linalg.norm(self.twist_applied - self.twist_commanded, axis=1)
        norm = np.linalg.norm(self.twist_commanded, axis=1)
        return np.divide(diff, norm, out=np.zeros_like(diff), where=norm > 0)

    @property
    def twist_mismatch(self) -> np.ndarray:
        """(N,) bool: the steps whose twist deviation exceeds :data:`TWIST_TOLERANCE`."""
        return self.twist_deviation > TWIST_TOLERANCE

    def summary(self) -> dict:
        """The JSON summary of ``catavs sim --json``."""
        return {
            **summary_head(self, configuration=self.scenario.configuration),
            "final_feature_error": float(self.error_norm[-1]) if self.t_s.size else float("nan"),
            "final_translation_error_m": float(self.translation_error_m[-1]),
            "final_rotation_error_deg": float(self.rotation_error_deg[-1]),
            "initial_translation_error_m": float(self.translation_error_m[0]),
            "initial_rotation_error_deg": float(self.rotation_error_deg[0]),
            "interaction_rank": self.rank,
            "interaction_condition_number": self.condition_number,
            "max_condition_number_used": float(self.condition_steps.max()) if self.t_s.size else None,
            "saturated_steps": int(np.count_nonzero(self.saturated)),
            "limits_hit": self.limits_hit,
            **({"feature_set": self.feature_set} if self.feature_set != "paper" else {}),
            **(self._depth_summary() if self.h_hat is not None and self.t_s.size else {}),
            "twist_mismatch_steps": int(np.count_nonzero(self.twist_mismatch)),
            "max_twist_deviation": float(self.twist_deviation.max()) if self.t_s.size else None,
        }

    def _depth_summary(self) -> dict:
        """The online depth estimates at the end of the run, per line."""
        hh, ht, hs = self.h_hat[-1], self.h_true[-1], self.h_sigma[-1]
        return {
            "h_hat_initial_m": [float(v) for v in self.h_hat[0]],
            "h_true_initial_m": [float(v) for v in self.h_true[0]],
            "final_h_hat_m": [float(v) for v in hh],
            "final_h_sigma_m": [float(v) for v in hs],
            "final_h_true_m": [float(v) for v in ht],
            "final_h_relative_error": [float(v) for v in (hh - ht) / ht],
            "h_information": [float(v) for v in self.h_information],
            **({"h_mean_nis": [float(v) for v in self.h_mean_nis]} if self.h_mean_nis is not None else {}),
        }


class ArmLoop:
    """The arm's side of :func:`catavs.pipeline.loop.run_loop`: the task and plant
    (:mod:`catavs.pipeline.arm`), the IBVS controller taught at the desired pose, and the run's
    time series."""

    def __init__(self, scenario: ArmScenario, mode: FeatureMode, seed: int) -> None:
        self.scenario, self.mode, self.seed = scenario, mode, seed
        self.task = arm_task(scenario)
        self.camera_true, self.camera_est = self.task.camera_true, self.task.camera_est
        self.lines_scene = self.task.lines_o
        self.plant = ArmPlant(self.task)
        self.T_camera_scene_star = self.task.T_c_o_star
        self.normals = scenario.control.features in NORMAL_SETS  # sphere, invariant: the unit normals
        ctrl = scenario.control
        self.budget, self.dt = ctrl.max_steps, ctrl.dt_s
        N, k = self.budget, len(self.lines_scene)
        self.H_hat, self.H_sig, self.H_true = np.zeros((N, k)), np.zeros((N, k)), np.zeros((N, k))
        self.TW_cmd, self.TW_app = np.zeros((N, 6)), np.zeros((N, 6))
        self.gains, self.sat = np.zeros(N), np.zeros(N, dtype=bool)
        self.ranks, self.conds = np.zeros(N, dtype=int), np.zeros(N)
        self.T_wc, self.T_wo = [self.plant.T_world_camera()], [self.plant.T_world_target()]
        self.joints = [self.plant.joint_state()] if self.plant.joint_state() is not None else None

    def start(self, teacher) -> None:
        """s* taught at the desired pose; the controller built from it (model errors drawn from
        the run's model stream)."""
        s_star_k, valid_star = teach(teacher, self.lines_scene, self.T_camera_scene_star, self.normals)
        if not valid_star.all():
            bad = ", ".join(str(i) for i in np.flatnonzero(~valid_star))
            raise ScenarioError(f"lines {bad}: not visible (or degenerate) at the desired pose")
        self.controller = ArmController(self.task, s_star_k, self.plant.T_c_b, model_rng(self.seed), self.mode.value)
        self.S = np.zeros((self.budget, self.controller.fset.dim * len(self.lines_scene)))

    def view(self, step: int) -> tuple[np.ndarray, PluckerLine]:
        T_c_o = self.plant.T_camera_target()
        return T_c_o, self.lines_scene.transformed(T_c_o)

    def control(self, step: int, s_k: np.ndarray, valid: np.ndarray, T_c_o: np.ndarray) -> LoopStep:
        joints = self.joints  # the joint states of the step just executed (pose_source lines: the depth filter)
        motion = (joints[step - 1], joints[step]) if joints is not None and step >= 1 else None
        out = self.controller.step(step, s_k, valid, T_c_o, motion)
        if out.h_hat is not None:
            self.H_hat[step], self.H_sig[step] = out.h_hat, out.h_sigma
            self.H_true[step] = self.lines_scene.transformed(T_c_o).h
        return LoopStep(out.command, out.status, out.converged)

    def apply(self, step: int, answer: LoopStep) -> None:
        cmd, plant = answer.command, self.plant
        applied = plant.apply(cmd.twist_vw, self.dt)
        self.S[step] = self.controller.last_features
        self.TW_cmd[step], self.TW_app[step] = cmd.twist_vw, applied.twist_vw
        self.gains[step], self.sat[step] = cmd.gain, cmd.saturated
        self.ranks[step], self.conds[step] = cmd.rank, cmd.condition_number
        self.T_wc.append(plant.T_world_camera())
        self.T_wo.append(plant.T_world_target())
        if self.joints is not None:
            self.joints.append(plant.joint_state())

    def progress_error(self, answer: LoopStep) -> float:
        return float(np.linalg.norm(answer.command.error))

    def end_of_run(self, step: int) -> None:
        return None  # the arm's run ends on the controller's convergence (or the budget)

    def result(self, status: str, converged: bool, n: int, measurer) -> ArmRunResult:
        task, controller, mode = self.task, self.controller, self.mode
        T_wc_a, T_wo_a = np.array(self.T_wc[: n + 1]), np.array(self.T_wo[: n + 1])
        T_w_c_star, T_w_o_star = task.T_w_c_star, task.T_w_o_star
        if task.eye_in_hand:
            te, re = pose_error(T_wc_a, np.broadcast_to(T_w_c_star, T_wc_a.shape))
        else:
            te, re = pose_error(T_wo_a, np.broadcast_to(T_w_o_star, T_wo_a.shape))
        desired, depth = controller.desired, controller.depth
        return ArmRunResult(
            scenario=self.scenario, feature_mode=mode.value, seed=self.seed, t_s=np.arange(1, n + 1) * self.dt,
            s=self.S[:n], s_star=controller.s_star, twist_commanded=self.TW_cmd[:n], twist_applied=self.TW_app[:n],
            gain=self.gains[:n], saturated=self.sat[:n], T_world_camera=T_wc_a, T_world_target=T_wo_a,
            translation_error_m=te, rotation_error_deg=re,
            joints_rad=np.array(self.joints[: n + 1]) if self.joints is not None else None,
            lines_target=self.lines_scene, T_world_camera_desired=T_w_c_star, T_world_target_desired=T_w_o_star,
            rank=desired.rank, condition_number=desired.condition_number, rank_steps=self.ranks[:n],
            condition_steps=self.conds[:n], converged=converged,
            status=status, limits_hit=self.plant.limits,
            tracking_losses=measurer.lost_events if mode is FeatureMode.IMAGE else None,
            feature_set=controller.fset.name,
            h_hat=self.H_hat[:n] if depth is not None else None,
            h_sigma=self.H_sig[:n] if depth is not None else None,
            h_true=self.H_true[:n] if depth is not None else None,
            h_information=depth.information() if depth is not None else None,
            h_mean_nis=depth.mean_nis() if depth is not None and hasattr(depth, "mean_nis") else None,
        )


def simulate_arm(
    scenario: ArmScenario,
    feature_mode: str | None = None,
    seed: int | None = None,
    progress: Callable[[int, int, float], None] | None = None,
) -> ArmRunResult:
    """Run the positioning task to convergence or ``control.max_steps``.

    ``progress(step, max_steps, error_norm)`` is called every step when given.
    """
    from catavs.runner.robots import simulate

    return simulate(scenario, feature_mode, seed, progress)


__all__ = ["TEACH_FRAMES", "ArmLoop", "ArmRunResult", "simulate_arm", "build_lines", "model_lines",
           "perturb_directions", "near_degenerate", "DEGENERATE_NZ_RUN", "CatavsError"]
