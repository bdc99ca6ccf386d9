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
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from catavs.errors import CatavsError, ScenarioError
from catavs.geometry import pose_error
from catavs.lines import PluckerLine
from catavs.measurement import FeatureMeasurer, FeatureMode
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
from catavs.pipeline.scene import image_measurer
from catavs.pipeline.streams import model_rng, render_rng
from catavs.scenario import ArmScenario

#: Frames of the desired image tracked and averaged to teach s* (image features).
TEACH_FRAMES = 5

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
            "scenario": self.scenario.name,
            "kind": "arm",
            "configuration": self.scenario.configuration,
            "features": self.feature_mode,
            "seed": self.seed,
            "converged": bool(self.converged),
            "status": self.status,
            "tracking_losses": self.tracking_losses,
            "iterations": int(self.t_s.size),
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
        }


def simulate_arm(
    scenario: ArmScenario,
    feature_mode: str | None = None,
    seed: int | None = None,
    progress: Callable[[int, int, float], None] | None = None,
) -> ArmRunResult:
    """Run the positioning task to convergence or ``control.max_steps``.

    ``progress(step, max_steps, error_norm)`` is called every step when given.
    """
    seed = scenario.seed if seed is None else seed
    mode = FeatureMode(feature_mode or scenario.features.mode)
    rng = render_rng(seed)
    task = arm_task(scenario)
    camera_true, camera_est, lines_o, eye_in_hand = task.camera_true, task.camera_est, task.lines_o, task.eye_in_hand
    plant = ArmPlant(task)

    # s* through the same measurement model as s, without noise (teach by showing); for images,
    # the desired image tracked the same way, over a few frames
    if mode is FeatureMode.IMAGE:
        teach = image_measurer(scenario, lines_o, camera_true, camera_est, rng, average_frames=TEACH_FRAMES)
    else:
        teach = FeatureMeasurer(camera_true, camera_est, mode, scenario.features.step_px, 0.0,
                                fit=scenario.features.fit)
    sphere = scenario.control.features == "sphere"
    teach_fn = teach.measure_normals if sphere else teach.measure
    s_star_k, valid_star, _ = teach_fn(lines_o.transformed(task.T_c_o_star), task.T_c_o_star)
    if not valid_star.all():
        bad = ", ".join(str(i) for i in np.flatnonzero(~valid_star))
        raise ScenarioError(f"lines {bad}: not visible (or degenerate) at the desired pose")
    controller = ArmController(task, s_star_k, plant.T_c_b, model_rng(seed), mode.value)
    s_star = controller.s_star

    ctrl = scenario.control
    if mode is FeatureMode.IMAGE:
        measurer = image_measurer(scenario, lines_o, camera_true, camera_est, rng)
    else:
        measurer = FeatureMeasurer(camera_true, camera_est, mode, scenario.features.step_px,
                                   scenario.features.amplitude_px(), rng, scenario.features.fit)

    measure = measurer.measure_normals if sphere else measurer.measure
    N = ctrl.max_steps
    k = len(lines_o)
    S = np.zeros((N, controller.fset.dim * k))
    H_hat, H_sig, H_true = np.zeros((N, k)), np.zeros((N, k)), np.zeros((N, k))
    TW_cmd, TW_app = np.zeros((N, 6)), np.zeros((N, 6))
    gains, sat = np.zeros(N), np.zeros(N, dtype=bool)
    ranks, conds = np.zeros(N, dtype=int), np.zeros(N)
    T_wc, T_wo = [plant.T_world_camera()], [plant.T_world_target()]
    joints = [plant.joint_state()] if plant.joint_state() is not None else None
    status, converged, n = "step limit reached", False, 0
    for step in range(N):
        T_c_o = plant.T_camera_target()
        s_k, valid, _ = measure(lines_o.transformed(T_c_o), T_c_o)
        out = controller.step(step, s_k, valid, T_c_o)
        if out.h_hat is not None:
            H_hat[step], H_sig[step] = out.h_hat, out.h_sigma
            H_true[step] = lines_o.transformed(T_c_o).h
        if out.command is None:
            status = out.status
            break
        cmd = out.command
        applied = plant.apply(cmd.twist_vw, ctrl.dt_s)
        S[step], TW_cmd[step], TW_app[step] = controller.last_features, cmd.twist_vw, applied.twist_vw
        gains[step], sat[step] = cmd.gain, cmd.saturated
        ranks[step], conds[step] = cmd.rank, cmd.condition_number
        T_wc.append(plant.T_world_camera())
        T_wo.append(plant.T_world_target())
        if joints is not None:
            joints.append(plant.joint_state())
        n = step + 1
        if progress is not None:
            progress(n, N, float(np.linalg.norm(cmd.error)))
        if out.converged:
            converged, status = True, out.status
            break
    T_wc_a, T_wo_a = np.array(T_wc[: n + 1]), np.array(T_wo[: n + 1])
    T_w_c_star, T_w_o_star = task.T_w_c_star, task.T_w_o_star
    if eye_in_hand:
        te, re = pose_error(T_wc_a, np.broadcast_to(T_w_c_star, T_wc_a.shape))
    else:
        te, re = pose_error(T_wo_a, np.broadcast_to(T_w_o_star, T_wo_a.shape))
    desired = controller.desired
    return ArmRunResult(
        scenario=scenario, feature_mode=mode.value, seed=seed, t_s=np.arange(1, n + 1) * ctrl.dt_s,
        s=S[:n], s_star=s_star, twist_commanded=TW_cmd[:n], twist_applied=TW_app[:n],
        gain=gains[:n], saturated=sat[:n], T_world_camera=T_wc_a, T_world_target=T_wo_a,
        translation_error_m=te, rotation_error_deg=re,
        joints_rad=np.array(joints[: n + 1]) if joints is not None else None,
        lines_target=lines_o, T_world_camera_desired=T_w_c_star, T_world_target_desired=T_w_o_star,
        rank=desired.rank, condition_number=desired.condition_number, rank_steps=ranks[:n],
        condition_steps=conds[:n], converged=converged,
        status=status, limits_hit=plant.limits,
        tracking_losses=measurer.lost_events if mode is FeatureMode.IMAGE else None,
        feature_set=controller.fset.name,
        h_hat=H_hat[:n] if controller.depth is not None else None,
        h_sigma=H_sig[:n] if controller.depth is not None else None,
        h_true=H_true[:n] if controller.depth is not None else None,
        h_information=controller.depth.information() if controller.depth is not None else None,
    )


__all__ = ["ArmRunResult", "simulate_arm", "build_lines", "model_lines", "perturb_directions",
           "near_degenerate", "DEGENERATE_NZ_RUN", "CatavsError"]
