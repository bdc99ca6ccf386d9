"""The 6-DOF positioning task (Section III) as stages: the task set-up, the plant (the simulated
arm or free flyer) and the IBVS controller. :func:`catavs.runner.arm.simulate_arm` chains them in
one process; the ``simulator`` and ``controller-arm`` services run them one per process.

Frames: ``world``; the camera ``c`` (eye-in-hand: the tool; eye-to-hand: fixed at the world
origin); the target ``o`` holding the lines (eye-in-hand: the world itself); the robot ``base``.

Choices the paper leaves open (written down in the README):
* eye-in-hand: the world frame is the desired camera frame; the initial camera pose is the
  displacement ``(t, theta-u)`` expressed in it.
* eye-to-hand: the object is displaced in the camera frame: ``p0 = p* + t``, ``R0 = R(theta-u) R*``.
* s* is measured at the desired pose through the same measurement model (teach by showing):
  calibration errors act identically on s and s*.
* L_hat at the current pose uses the estimated 3-D lines moved by the true current pose.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from catavs.camera import CentralCamera
from catavs.control.gains import gain_from_spec
from catavs.control.ibvs import IBVSCommand, IBVSConfig, InteractionModel, ibvs_step, prepare_model
from catavs.depth import StateDepthEstimator, executed_body_twist
from catavs.errors import DegenerateConfigurationError, GeometryError, ScenarioError
from catavs.feature_sets import (
    NORMAL_SETS,
    feature_set,
    hybrid_rows,
    model_lines,
    model_lines_sphere,
    orient_normals,
    oriented_directions,
    sphere_error,
)
from catavs.features import (
    eye_to_hand_interaction_matrix,
    normal_from_features,
    stack_rows,
)
from catavs.geometry import pose, pose_error, pose_inverse, skew, so3_exp, twist_transform
from catavs.lines import PluckerLine, stack_lines
from catavs.pipeline.invariant import InvariantLaw
from catavs.pipeline.planned import PlannedLaw
from catavs.pose_lines import LinePoseTracker, NoPoseError
from catavs.scenario import ArmScenario, cameras
from catavs.sim.arm import SimulatedArm, forward_kinematics, inverse_kinematics, ur10
from catavs.sim.freeflyer import FreeFlyer

__all__ = ["DEGENERATE_NZ_RUN", "WEAK_MODE_NEAR", "ArmController", "ArmPlant", "ArmStep", "ArmTask", "arm_task",
           "camera_from_base", "build_lines", "camera_scene_from_joints", "executed_twist_from_joints", "model_lines",
           "near_degenerate", "needs_joint_states", "perturb_directions"]

#: A run stops when a measured line's |n_z| falls below this (|s| ~ 1 / |n_z|): a discrete step
#: never lands exactly on n_z = 0, it jumps over it with |s| in the thousands.
DEGENERATE_NZ_RUN = 1e-3

#: ``control.weak_mode_gain`` acts once the previous step's |s - s*| is below this many times the
#: stop rule's tolerance (two decades): there the loop is linear, its modes those of L_hat^+ L, and
#: the weak directions, decaying G times faster, are gone by the stop (the residual then lies along
#: the best-seen direction). Farther, with h still wrong, the larger gains amplify the model's
#: error: from h +50 %, a perturbed start of arm-eye-to-hand-miscalibrated lost a line at G = 8
#: applied throughout (issue #14, docs/features.md).
WEAK_MODE_NEAR = 100.0


def near_degenerate(s_k: np.ndarray) -> np.ndarray:
    """(k,) True where the measured features put |n_z| = (1 + |s|^2)^(-1/2) below DEGENERATE_NZ_RUN."""
    return np.sum(s_k * s_k, axis=-1) > 1.0 / DEGENERATE_NZ_RUN**2 - 1.0


def build_lines(scenario: ArmScenario) -> PluckerLine:
    """The scenario's lines as a batch, in the frame they are given in (or through its marks)."""
    out = []
    marks = np.array(scenario.marks_m, dtype=float).reshape(-1, 3)
    for i, (a, b) in enumerate(scenario.line_marks):
        try:
            out.append(PluckerLine.from_point_direction(marks[a], marks[b] - marks[a]))
        except GeometryError as err:
            raise ScenarioError(f"line_marks.{i}: {err}") from None
    for i, spec in enumerate(scenario.lines):
        try:
            if spec.point_m is not None:
                out.append(PluckerLine.from_point_direction(np.array(spec.point_m), np.array(spec.u)))
            else:
                out.append(PluckerLine.from_normal_direction(np.array(spec.n), np.array(spec.u), spec.h_m))
        except GeometryError as err:
            raise ScenarioError(f"lines.{i}: {err}") from None
    return stack_lines(out)


def perturb_directions(u: np.ndarray, amplitude: float, rng: np.random.Generator) -> np.ndarray:
    """Directions (k, 3) with each component perturbed by U(-a, a), renormalised."""
    if amplitude <= 0:
        return u.copy()
    du = rng.uniform(-amplitude, amplitude, size=u.shape)
    up = u + du
    return up / np.linalg.norm(up, axis=-1, keepdims=True)


@dataclass(frozen=True, eq=False)
class ArmTask:
    """What every stage of a positioning run knows from the scenario alone.

    Poses (4, 4): ``T_w_c_star`` / ``T_w_o_star`` desired camera / target, ``T_w_c0`` /
    ``T_w_o0`` initial ones; ``lines_o`` the lines in the target frame."""

    scenario: ArmScenario
    camera_true: CentralCamera
    camera_est: CentralCamera
    lines_o: PluckerLine
    eye_in_hand: bool
    T_w_c_star: np.ndarray
    T_w_o_star: np.ndarray
    T_w_c0: np.ndarray
    T_w_o0: np.ndarray

    @property
    def T_c_o_star(self) -> np.ndarray:
        """The target in the camera at the desired pose (what teaching renders)."""
        return pose_inverse(self.T_w_c_star) @ self.T_w_o_star

    @property
    def T_w_moving_star(self) -> np.ndarray:
        """The desired pose of the frame the robot moves: the camera (eye-in-hand) or the target."""
        return self.T_w_c_star if self.eye_in_hand else self.T_w_o_star

    @property
    def twist_frame(self) -> str:
        """The frame of the controller's twist: the camera (eye-in-hand) or the base."""
        return "camera" if self.eye_in_hand else "base"


def arm_task(scenario: ArmScenario) -> ArmTask:
    """The task of ``scenario``: cameras (true, estimated), lines, desired and initial poses."""
    eye_in_hand = scenario.configuration == "eye-in-hand"
    disp = scenario.displacement
    if eye_in_hand:
        T_w_c_star, T_w_o = np.eye(4), np.eye(4)
        T_w_c0, T_w_o_star = disp.matrix(), T_w_o
    else:
        T_w_c_star = np.eye(4)
        T_c_o_star = scenario.target_in_camera.matrix()
        R0 = so3_exp(np.radians(disp.rotation_deg)) @ T_c_o_star[:3, :3]
        T_w_o_star, T_w_o = T_c_o_star, pose(R0, T_c_o_star[:3, 3] + np.array(disp.translation_m))
        T_w_c0 = T_w_c_star
    return ArmTask(scenario, *cameras(scenario), build_lines(scenario), eye_in_hand,
                   T_w_c_star, T_w_o_star, T_w_c0, T_w_o)


def camera_from_base(task: ArmTask) -> np.ndarray:
    """``T_c_b`` (4, 4): the robot base in the camera frame (the camera fixed, eye-to-hand)."""
    spec = task.scenario.robot
    T_world_base = spec.base_in_world.matrix() if spec.kind == "ur10" else np.eye(4)
    return pose_inverse(task.T_w_c_star) @ T_world_base


def camera_scene_from_joints(task: ArmTask, q_rad: np.ndarray) -> np.ndarray:
    """``T_c_o`` (4, 4): the target in the camera frame for the UR10's joint angles ``q_rad`` (6,)
    (forward kinematics of the scenario's arm: ``T_world_tool = T_world_base FK(q) T_flange_tool``);
    eye-in-hand the tool is the camera (``T_c_o = T_world_tool^-1 T_world_o``), eye-to-hand the
    target (``T_c_o = T_world_c^-1 T_world_tool``, the camera fixed). The same products as
    :meth:`ArmPlant.T_camera_target`. Raises ScenarioError for a robot without joints."""
    spec = task.scenario.robot
    if spec.kind != "ur10":
        raise ScenarioError(f"robot: a {spec.kind} has no joint states (forward kinematics needs the UR10)")
    q = np.asarray(q_rad, dtype=float)
    if q.shape != (6,) or not np.all(np.isfinite(q)):
        raise ScenarioError(f"joint states: expected 6 finite angles (rad), got shape {q.shape}")
    T_world_tool = spec.base_in_world.matrix() @ forward_kinematics(ur10(), q) @ spec.tool_in_flange.matrix()
    if task.eye_in_hand:
        return pose_inverse(T_world_tool) @ task.T_w_o_star
    return pose_inverse(task.T_w_c_star) @ T_world_tool


def executed_twist_from_joints(task: ArmTask, q_start_rad: np.ndarray, q_end_rad: np.ndarray,
                               dt_s: float) -> np.ndarray:
    """The camera's body twist (6,) (v m/s, w rad/s, camera frame at the step's start, relative to
    the target) that the robot executed over one step of ``dt_s`` s, from its joint states at the
    step's start and end (6,) rad: :func:`catavs.depth.executed_body_twist` of the target poses
    :func:`camera_scene_from_joints` gives (issue #14: what the depth filter needs with
    ``control.pose_source: lines``, where the poses of the lines are estimated and too noisy to
    difference). To first order it is the body Jacobian's ``J_b(q) q_dot`` of the tool (eye-in-hand)."""
    return executed_body_twist(camera_scene_from_joints(task, q_start_rad), camera_scene_from_joints(task, q_end_rad),
                               dt_s)


def needs_joint_states(scenario: ArmScenario) -> bool:
    """The controller's depth filter takes the robot's joint states (the executed motion by forward
    kinematics): ``interaction: estimated`` with ``pose_source: lines`` on a UR10 (a free flyer has
    no joints: its filter takes the commanded twist)."""
    ctrl = scenario.control
    return ctrl.interaction == "estimated" and ctrl.pose_source == "lines" and scenario.robot.kind == "ur10"


@dataclass(frozen=True)
class ArmApplied:
    """One plant step: the twist applied (after limits, in the controller's frame) and the limits
    that acted."""

    twist_vw: np.ndarray
    velocity_limited: bool
    position_limited: bool
    near_singular: bool


class ArmPlant:
    """The robot of ``task`` (UR10 or free flyer), at the initial pose; moved by the controller's
    twist (:meth:`apply`). Raises ScenarioError when the desired or initial pose is unreachable."""

    #: The run converges by the controller's test (the error below tolerance for a window).
    converges_by_controller = True

    def __init__(self, task: ArmTask) -> None:
        self.task = task
        tool_star = task.T_w_c_star if task.eye_in_hand else task.T_w_o_star
        tool0 = task.T_w_c0 if task.eye_in_hand else task.T_w_o0
        self._reachable(tool_star)
        self.robot = self._make_robot(tool0)
        self.limits = {"velocity": 0, "position": 0, "near_singular": 0, "damped": 0}

    def _make_robot(self, T_world_tool0: np.ndarray):
        spec = self.task.scenario.robot
        if spec.kind == "free-flyer":
            return FreeFlyer(T_world_tool0)
        T_world_base = spec.base_in_world.matrix()
        T_base_tool0 = pose_inverse(T_world_base) @ T_world_tool0
        try:
            q0 = inverse_kinematics(ur10(), T_base_tool0, np.radians(spec.q_seed_deg), spec.tool_in_flange.matrix())
        except GeometryError as err:
            raise ScenarioError(f"robot: the initial pose is not reachable by the UR10: {err}") from None
        return SimulatedArm(ur10(), q0, spec.tool_in_flange.matrix(), T_world_base)

    def _reachable(self, T_world_tool: np.ndarray) -> None:
        spec = self.task.scenario.robot
        if spec.kind != "ur10":
            return
        T_base_tool = pose_inverse(spec.base_in_world.matrix()) @ T_world_tool
        try:
            inverse_kinematics(ur10(), T_base_tool, np.radians(spec.q_seed_deg), spec.tool_in_flange.matrix())
        except GeometryError as err:
            raise ScenarioError(f"robot: the desired pose is not reachable by the UR10: {err}") from None

    @property
    def T_c_b(self) -> np.ndarray:
        """camera <- base (the eye-to-hand interaction matrix needs it)."""
        return camera_from_base(self.task)

    def T_world_camera(self) -> np.ndarray:
        return self.robot.tool_pose_world() if self.task.eye_in_hand else self.task.T_w_c_star

    def T_world_target(self) -> np.ndarray:
        return self.task.T_w_o_star if self.task.eye_in_hand else self.robot.tool_pose_world()

    def T_camera_target(self) -> np.ndarray:
        """What the camera sees now: the target in the camera frame."""
        return pose_inverse(self.T_world_camera()) @ self.T_world_target()

    def joint_state(self) -> np.ndarray | None:
        return self.robot.joint_state() if hasattr(self.robot, "joint_state") else None

    # --- what every plant offers the loop and the simulator (:class:`~.pioneer.PioneerPlant` too)
    def T_camera_scene(self) -> np.ndarray:
        """(4, 4) the scene (the target) in the camera frame now: :meth:`T_camera_target`."""
        return self.T_camera_target()

    @property
    def T_camera_scene_star(self) -> np.ndarray:
        """(4, 4) the scene in the camera frame at the desired pose (what teaching renders)."""
        return self.task.T_c_o_star

    def T_world_moving(self) -> np.ndarray:
        """(4, 4) the frame the robot moves, in the world: the camera (eye-in-hand) or the target."""
        return self.T_world_camera() if self.task.eye_in_hand else self.T_world_target()

    def end_of_run(self, step: int) -> None:
        """The arm's run ends on the controller's convergence test (or the step budget) only."""
        return None

    def converged_at_end(self, status: str) -> bool:
        """A run the plant ended is not converged (only the controller's test converges an arm)."""
        return False

    def limit_counts(self) -> dict[str, int]:
        """Steps where each limit acted: velocity, position, near_singular (wheel: 0)."""
        return {"velocity": self.limits["velocity"], "position": self.limits["position"],
                "near_singular": self.limits["near_singular"], "wheel": 0}

    def pose_error(self, T_world_moving: np.ndarray | None = None) -> tuple[float, float]:
        """(translation m, rotation deg) of the moving frame from its desired pose: now, or at
        ``T_world_moving`` (4, 4), a pose :meth:`T_world_moving` gave earlier."""
        T = self.T_world_moving() if T_world_moving is None else T_world_moving
        te, re = pose_error(T[None], self.task.T_w_moving_star[None])
        return float(te[0]), float(re[0])

    def snapshot(self) -> dict:
        """The robot's state as plain data (joint angles of the UR10, or the free flyer's pose)
        and the limit counters: what :meth:`restore` takes back (a driver restarted mid-run)."""
        snap = {"limits": dict(self.limits)}
        if hasattr(self.robot, "joint_state"):
            snap["q"] = self.robot.joint_state().tolist()
        else:
            snap["T_world_tool"] = self.robot.tool_pose_world().tolist()
        return snap

    def restore(self, snap: dict) -> None:
        """Put the robot back in the state of :meth:`snapshot` ``snap``."""
        spec = self.task.scenario.robot
        if "q" in snap:
            self.robot = SimulatedArm(ur10(), np.array(snap["q"], float), spec.tool_in_flange.matrix(),
                                      spec.base_in_world.matrix())
        else:
            self.robot = FreeFlyer(np.array(snap["T_world_tool"], float))
        self.limits = {k: int(snap["limits"].get(k, 0)) for k in self.limits}

    def apply(self, twist_vw: np.ndarray, dt_s: float) -> ArmApplied:
        """Move for ``dt_s`` under the controller's twist (6,): camera-frame twist of the tool
        (eye-in-hand) or spatial twist of the target in the base frame (eye-to-hand)."""
        twist = np.asarray(twist_vw, dtype=float)
        if self.task.eye_in_hand:
            rep = self.robot.apply_tool_twist(twist, dt_s, "tool")
            applied = rep.twist_applied
        else:  # spatial twist in the base frame -> tool-origin velocity in the base frame
            p_tool_b = (pose_inverse(self.robot.T_world_base) @ self.T_world_target())[:3, 3]
            tool_twist = np.concatenate([twist[:3] + skew(twist[3:]) @ p_tool_b, twist[3:]])
            rep = self.robot.apply_tool_twist(tool_twist, dt_s, "base")
            a = rep.twist_applied
            applied = np.concatenate([a[:3] - skew(a[3:]) @ p_tool_b, a[3:]])
        self.limits["velocity"] += int(rep.velocity_limited)
        self.limits["position"] += int(rep.position_limited)
        self.limits["near_singular"] += int(rep.near_singular)
        self.limits["damped"] += int(getattr(rep, "damped", False))  # the free flyer never damps
        return ArmApplied(applied, bool(rep.velocity_limited), bool(rep.position_limited),
                          bool(rep.near_singular))


@dataclass(frozen=True)
class ArmStep:
    """One controller step: the command (None when the run must stop), whether the run converged
    (the error stayed below tolerance for the window) and a status sentence."""

    command: IBVSCommand | None
    converged: bool
    status: str
    h_hat: np.ndarray | None = None  # (k,) m: the online depth estimates (interaction: estimated)
    h_sigma: np.ndarray | None = None  # (k,) m: their standard deviations


class ArmController:
    """IBVS (eqs. 18-20) of ``task`` with desired features ``s_star`` (2k,), the model built from
    s* and the estimated 3-D lines (directions perturbed from the ``rng`` model stream), feature
    mode ``mode`` choosing the convergence tolerance. ``T_c_b`` is the plant's (eye-to-hand)."""

    def __init__(self, task: ArmTask, s_star: np.ndarray, T_c_b: np.ndarray, rng: np.random.Generator,
                 mode: str = "image") -> None:
        sc = task.scenario
        self.task, self.T_c_b = task, T_c_b
        self.fset = feature_set(sc.control.features)
        self.sphere = self.fset.name in NORMAL_SETS  # sphere, invariant: measured as oriented unit normals
        self.s_star = np.asarray(s_star, dtype=float).reshape(-1)
        s_star_k = self.s_star.reshape(-1, self.fset.dim)
        lines_c_star = task.lines_o.transformed(task.T_c_o_star)
        canon_star = lines_c_star.canonical()
        self.u_est_o = perturb_directions(task.lines_o.u, sc.line_direction_error, rng)
        u_est_star = (task.T_c_o_star[:3, :3] @ self.u_est_o.T).T
        if self.sphere:  # n* oriented like the model's lines (u fixed in the target frame)
            s_star_k = orient_normals(s_star_k, lines_c_star.n)
            self.s_star = s_star_k.reshape(-1)
            L_star = stack_rows(model_lines_sphere(s_star_k, u_est_star, lines_c_star.h, lines_c_star.n,
                                                   lines_c_star.u))
        else:
            L_star = stack_rows(model_lines(s_star_k, u_est_star, canon_star.h, canon_star.u))
        if not task.eye_in_hand:
            L_star = eye_to_hand_interaction_matrix(L_star, T_c_b)
        #: the invariant set's law (its own translation model, rotation decoupled), else None
        self.invariant: InvariantLaw | None = None
        try:
            if self.fset.name == "invariant":
                self.invariant = InvariantLaw(s_star_k, u_est_star, lines_c_star.h, lines_c_star.n, lines_c_star.u,
                                              None if task.eye_in_hand else T_c_b)
                self.desired = self.invariant.desired
            else:
                self.desired = prepare_model(L_star)
        except DegenerateConfigurationError as err:
            raise ScenarioError(f"lines: {err}") from None
        self.L_star = L_star
        ctrl = sc.control
        self.config = IBVSConfig(gain_from_spec(ctrl.gain), InteractionModel(ctrl.interaction),
                                 ctrl.max_linear_mps, ctrl.max_angular_radps)
        #: near the goal (WEAK_MODE_NEAR), control.weak_mode_gain > 1: the law and desired model used
        #: there (else the same as far away)
        self.config_near, self.desired_near = self.config, self.desired
        if ctrl.weak_mode_gain > 1.0 and self.invariant is None:
            self.config_near = replace(self.config, weak_mode_gain=ctrl.weak_mode_gain)
            self.desired_near = prepare_model(L_star, weak_mode_gain=ctrl.weak_mode_gain)
        self._error_norm = float("inf")  # |s - s*| of the previous step
        #: interaction planned: the reference along a planned path (catavs.pipeline.planned), else None
        self.planned: PlannedLaw | None = None
        if self.config.model is InteractionModel.PLANNED:
            pair = lines_c_star if self.sphere else canon_star  # the model's consistent (n, u) at the goal
            self.planned = PlannedLaw(s_star_k, u_est_star, pair.h, pair.n, pair.u, self.sphere,
                                      None if task.eye_in_hand else T_c_b, ctrl.dt_s, ctrl.max_linear_mps,
                                      ctrl.max_angular_radps)
        conv = sc.convergence
        self.tolerance = {"exact": conv.feature_error, "sampled": conv.noisy_feature_error,
                          "image": conv.image_feature_error}[mode]
        # thresholds are in s = n_xy / n_z units: |dn| ~ n_z^2 |ds| (floor 0.05); the invariant set
        # compares the norm of its whole error (pair products and log_{n*}(n), InvariantLaw.error) to it
        if self.sphere:
            self.tolerance *= max(float(np.mean(self.s_star.reshape(-1, 3)[:, 2] ** 2)), 0.05)
        self.window = conv.window_steps
        self._below = 0
        self._n_prev: np.ndarray | None = None  # last oriented normals (k, 3)
        self._twist_prev: np.ndarray | None = None  # last commanded camera twist (6,)
        self.depth: StateDepthEstimator | None = None
        self._depth_noise = {"exact": 1e-6, "sampled": 1e-3, "image": 1e-3}[mode]
        # control.pose_source lines: the current pose estimated from the measured normals (first: from the desired pose)
        self.pose_tracker = LinePoseTracker(task.lines_o, task.T_c_o_star) if ctrl.pose_source == "lines" else None
        #: pose_source lines on a UR10: the depth filter takes the executed twist from the joint states
        self.uses_joint_states = needs_joint_states(sc)
        self.joint_gaps = 0  # steps whose joint states were missing (the depth filter held, not updated)

    def camera_twist(self, twist_vw: np.ndarray) -> np.ndarray:
        """The camera's body twist (6,) equivalent to a command (the camera's own twist
        eye-in-hand; ``-cVb tau`` for the target's twist in the base frame eye-to-hand, eq. (21))."""
        if self.task.eye_in_hand:
            return np.asarray(twist_vw, dtype=float)
        return -twist_transform(self.T_c_b) @ np.asarray(twist_vw, dtype=float)

    @property
    def needs_current_lines(self) -> bool:
        """The interaction model uses L_hat at the current pose (the current lines are needed)."""
        return self.config.model not in (InteractionModel.DESIRED, InteractionModel.PLANNED)

    @property
    def needs_first_pose(self) -> bool:
        """The pose of the lines is needed at the first step only (the sphere sets' first sign,
        the planned model's plan)."""
        return self._n_prev is None and (self.sphere or self.planned is not None)

    def step(self, step: int, s_k: np.ndarray, valid: np.ndarray, T_c_o: np.ndarray | None = None,
             joint_motion: tuple[np.ndarray, np.ndarray] | None = None) -> ArmStep:
        """The command for measured ``s_k`` (k, 2) at control step ``step``; ``T_c_o`` (the
        current target pose in the camera) only for the current/mean interaction models, and
        ignored with ``control.pose_source: lines`` (the pose estimated from ``s_k``).
        ``joint_motion`` (q at the start, q at the end of the step just executed, (6,) rad each):
        the robot's joint states, which the depth filter takes with ``pose_source: lines`` on a UR10
        (:func:`needs_joint_states`; ignored otherwise; None at the first step)."""
        s_k = np.asarray(s_k, dtype=float).reshape(-1, self.fset.dim)
        valid = np.asarray(valid, dtype=bool)
        if not valid.all():
            bad = ", ".join(str(i) for i in np.flatnonzero(~valid))
            return ArmStep(None, False, f"line {bad} lost at step {step} (out of view or degenerate)")
        estimated = self.config.model is InteractionModel.ESTIMATED
        if self.pose_tracker is not None and (self.needs_current_lines or self.needs_first_pose):
            try:  # control.pose_source lines: T_c_o from the measured planes, not the simulator's
                T_c_o = self.pose_tracker.estimate(s_k if self.sphere else normal_from_features(s_k)).T_c_o
            except NoPoseError as err:
                return ArmStep(None, False, f"step {step}: no pose from the lines: {err}")
        if self.needs_current_lines and T_c_o is None:
            raise ScenarioError(f"control.interaction {self.config.model.value!r} needs the current "
                                "pose of the lines; only 'desired' runs without it")
        first_sphere = self.needs_first_pose
        lines_c = (self.task.lines_o.transformed(T_c_o)
                   if T_c_o is not None and (self.needs_current_lines or first_sphere) else None)
        if self.planned is not None and not self.planned.started and T_c_o is None:
            raise ScenarioError("control.interaction 'planned' needs the pose of the lines at the first step "
                                "(its plan starts there)")
        if self.sphere:
            # the sign of n: continuous along the run; at the first step, the model's (or s*'s)
            ref = self._n_prev if self._n_prev is not None else (
                lines_c.n if lines_c is not None else self.s_star.reshape(-1, 3))
            s_k = orient_normals(s_k / np.linalg.norm(s_k, axis=1, keepdims=True), ref)
            n_k = s_k
        else:
            near = near_degenerate(s_k)
            if near.any():
                bad = ", ".join(str(i) for i in np.flatnonzero(near))
                return ArmStep(None, False, f"line {bad} degenerate at step {step}: its interpretation plane "
                               f"reached the mirror axis (|n_z| < {DEGENERATE_NZ_RUN:g}, "
                               f"|s| > {1 / DEGENERATE_NZ_RUN:g})")
            n_k = normal_from_features(s_k)
        L_cur = model_now = None
        if self.needs_current_lines:
            u_est_c = (T_c_o[:3, :3] @ self.u_est_o.T).T
            if estimated:
                h_model = self._estimate_depths(n_k, u_est_c, lines_c, T_c_o, joint_motion)
            else:
                h_model = lines_c.h
            if self.invariant is not None:  # its translation model at the current pose (InvariantLaw)
                model_now = (u_est_c, lines_c.n, h_model)
            elif self.sphere:
                L_cur = stack_rows(model_lines_sphere(n_k, u_est_c, h_model, lines_c.n, lines_c.u))
            else:
                L_cur = stack_rows(model_lines(s_k, u_est_c, h_model, lines_c.canonical().u))
            if L_cur is not None and not self.task.eye_in_hand:
                L_cur = eye_to_hand_interaction_matrix(L_cur, self.T_c_b)
        if self.planned is not None and not self.planned.started:
            self.planned.start(step, T_c_o, self.task.T_c_o_star, n_k)
        self._n_prev = n_k
        self.last_features = s_k.reshape(-1)
        h_hat = None if self.depth is None else self.depth.h_hat
        h_sig = None if self.depth is None else self.depth.h_sigma
        try:
            if self.invariant is not None:
                cmd = self.invariant.command(n_k, self.config, model_now)
            elif self.planned is not None:
                cmd = self.planned.command(step, s_k, self.config)
            else:
                e_task = self._sphere_task_error(s_k) if self.sphere else None
                if self.config.model is InteractionModel.HYBRID:  # sphere set: rows and error per line
                    L_h, e_h = hybrid_rows(n_k[None], self.s_star.reshape(1, -1, 3), L_cur[None],
                                           0.5 * (L_cur + self.L_star)[None])
                    L_cur, e_task = L_h[0], e_h[0]
                near = self._error_norm < WEAK_MODE_NEAR * self.tolerance
                config, desired = (self.config_near, self.desired_near) if near else (self.config, self.desired)
                cmd = ibvs_step(s_k.reshape(-1), self.s_star, config, desired, L_cur, self.L_star, e_task)
        except DegenerateConfigurationError as err:
            return ArmStep(None, False, f"step {step}: {err}", h_hat, h_sig)
        self._twist_prev = self.camera_twist(cmd.twist_vw)
        # planned: the error is to the reference, small all along the path: counted from its end on
        on_goal = self.planned is None or self.planned.past_end(step)
        self._error_norm = float(np.linalg.norm(cmd.error))
        self._below = self._below + 1 if on_goal and self._error_norm < self.tolerance else 0
        if self._below >= self.window:
            return ArmStep(cmd, True, f"converged: |s - s*| < {self.tolerance:g} for {self.window} steps",
                           h_hat, h_sig)
        return ArmStep(cmd, False, "running", h_hat, h_sig)

    def _sphere_task_error(self, n_k: np.ndarray) -> np.ndarray:
        """The sphere set's error (3k,), tangent where the model lives: ``log_{n*}(n)`` for L_hat
        at the desired pose, ``-log_n(n*)`` at the current one (current, estimated), the chord
        ``n - n*`` for the mean (:func:`catavs.feature_sets.sphere_error`)."""
        n_star = self.s_star.reshape(-1, 3)
        if self.config.model is InteractionModel.DESIRED:
            return sphere_error(n_k, n_star).reshape(-1)
        if self.config.model is InteractionModel.MEAN:
            return (n_k - n_star).reshape(-1)
        return -sphere_error(n_star, n_k).reshape(-1)

    def _estimate_depths(self, n_k: np.ndarray, u_est_c: np.ndarray, lines_c: PluckerLine,
                         T_c_o: np.ndarray, joint_motion: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
        """The online depth estimates (k,) m for this step: the filter started at the first step
        from ``control.h_guess_factor`` times the true h, then updated with the motion of the
        oriented normals over the step just executed (:class:`catavs.depth.StateDepthEstimator`).

        The step's twist is the executed one, from the target poses T_c_o (4, 4) at its start and
        end (:func:`catavs.depth.executed_body_twist`: the robot's odometry, which the controller
        already reads for u at the current pose), not the command held over the step: the UR10
        holds joint velocities, which moves the camera up to 25 % off the commanded twist (issue
        #14; with exact normals that bias made h 1-8 % wrong and the mean NIS ~1e6). u is the
        model's direction at the start of the step (the filter rotates it with w over the step).
        With ``control.pose_source: lines`` the poses are themselves estimated from the measured
        normals (mm-level noise in sampled mode: differenced over one step, metres per second of
        noise), so the filter takes the executed twist from the robot's joint states instead
        (``joint_motion``, :func:`executed_twist_from_joints`: forward kinematics of the UR10, the
        camera on the flange eye-in-hand, the target eye-to-hand), with q = 0 as with the view; a
        step without them holds the filter (counted in ``joint_gaps``). A robot without joints
        (the free flyer) gives the commanded twist of the step, with a random walk on rho."""
        if self.depth is None:
            # q = 0: rho is a constant of the rigid scene up to its modelled motion (a random walk
            # forgets the well-excited steps; with a wrong calibration the weakly excited late
            # steps are biased); the model's direction error enters while the camera translates
            # (pose_source lines: the filter has the command only, whose mismatch with the executed
            # motion the random walk of the commanded-twist filter absorbs: its q as before s20)
            q = (0.0 if self.pose_tracker is None or self.uses_joint_states
                 else 1e-6 * float(np.mean(1.0 / lines_c.h)) ** 2)
            self.depth = StateDepthEstimator(self.task.scenario.control.h_guess_factor * lines_c.h,
                                             sigma_n=self._depth_noise, q=q,
                                             sigma_u=self.task.scenario.line_direction_error / np.sqrt(3.0),
                                             sigma_flow=self.task.scenario.control.calibration_sigma)
        elif self._n_prev is not None and getattr(self, "_T_c_o_prev", None) is not None:
            dt = self.task.scenario.control.dt_s
            if self.pose_tracker is None:  # the simulator's poses (view)
                twist = executed_body_twist(self._T_c_o_prev, T_c_o, dt)
            elif self.uses_joint_states:  # the robot's joint states (lines)
                twist = None if joint_motion is None else executed_twist_from_joints(self.task, *joint_motion, dt)
                if twist is None:  # not given: the filter holds (its normals restart from the next step)
                    self.joint_gaps += 1
                    k = n_k.shape[0]
                    self.depth.step(self._n_prev, n_k, self._u_prev, np.zeros(6), dt, valid=np.zeros(k, bool))
            else:  # no joints (free flyer): the command held over the step
                twist = self._twist_prev
            if twist is not None:  # (no command was issued yet: nothing to learn from)
                self.depth.step(self._n_prev, n_k, self._u_prev, twist, dt)
        self._T_c_o_prev = np.array(T_c_o, dtype=float)
        self._u_prev = oriented_directions(n_k, u_est_c, lines_c.n, lines_c.u)
        return self.depth.h_hat
