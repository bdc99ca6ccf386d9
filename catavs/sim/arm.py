"""Kinematic 6-axis arm (standard Denavit-Hartenberg) for the simulator.

Frames: ``base`` (DH frame 0), ``flange`` (DH frame 6), ``tool`` (camera for eye-in-hand, target
for eye-to-hand; rigidly attached to the flange by ``T_flange_tool``) and ``world``. Twists are
ordered (v, w) as in :mod:`catavs.geometry`. Three Jacobians, all shape (..., 6, 6), map qdot
(rad/s) to a twist:

* :func:`spatial_jacobian`: v = velocity of the tool origin, w = angular velocity, both in base
  coordinates (the "geometric Jacobian" of Siciliano et al.).
* :func:`body_jacobian`: the tool's body twist, v and w both expressed in the tool frame.
* :func:`space_jacobian`: v = velocity of the (moving-body) point instantaneously at the base
  origin, w = angular velocity, base coordinates (Lynch & Park's ``J_s``).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from catavs.errors import GeometryError, ShapeError
from catavs.geometry import so3_log

_IDENTITY = np.eye(4)


def _as_q(q: np.ndarray) -> np.ndarray:
    q = np.asarray(q, dtype=float)
    if q.ndim < 1 or q.shape[-1] != 6:
        raise ShapeError(f"q: expected shape (..., 6), got {q.shape}")
    return q


def _readonly(a, shape: tuple[int, ...], name: str) -> np.ndarray:
    a = np.array(a, dtype=float)
    if a.shape != shape:
        raise ShapeError(f"DHArm.{name}: expected shape {shape}, got {a.shape}")
    a.setflags(write=False)
    return a


@dataclass(frozen=True, eq=False)
class DHArm:
    """A 6-axis revolute arm in standard (distal) DH convention.

    Link i: ``A_i = Rz(q_i + offset_i) Tz(d_i) Tx(a_i) Rx(alpha_i)``. d, a in m; alpha, offset in
    rad, all shape (6,). ``q_limits`` (6, 2) rad as [min, max]; ``qdot_limits`` (6,) rad/s (> 0).
    """

    name: str
    d: np.ndarray
    a: np.ndarray
    alpha: np.ndarray
    offset: np.ndarray = field(default_factory=lambda: np.zeros(6))
    q_limits: np.ndarray = field(default_factory=lambda: np.tile([-2 * np.pi, 2 * np.pi], (6, 1)))
    qdot_limits: np.ndarray = field(default_factory=lambda: np.full(6, np.pi))

    def __post_init__(self) -> None:
        for name, shape in [("d", (6,)), ("a", (6,)), ("alpha", (6,)), ("offset", (6,)),
                            ("q_limits", (6, 2)), ("qdot_limits", (6,))]:
            object.__setattr__(self, name, _readonly(getattr(self, name), shape, name))
        if np.any(self.q_limits[:, 0] >= self.q_limits[:, 1]) or np.any(self.qdot_limits <= 0):
            raise GeometryError(f"DHArm {self.name}: need q_min < q_max and qdot_limits > 0")


def ur10() -> DHArm:
    """The Universal Robots UR10 (CB-series), standard DH.

    Source: Universal Robots, "DH parameters for calculations of kinematics and dynamics"
    (universal-robots.com support article). d1=0.1273, a2=-0.612, a3=-0.5723, d4=0.163941,
    d5=0.1157, d6=0.0922 m; alpha=[pi/2, 0, 0, pi/2, -pi/2, 0]. Position limits +-2 pi;
    velocity limits 120 deg/s (joints 1-2) and 180 deg/s (joints 3-6).
    """
    return DHArm(
        name="UR10",
        d=[0.1273, 0.0, 0.0, 0.163941, 0.1157, 0.0922],
        a=[0.0, -0.612, -0.5723, 0.0, 0.0, 0.0],
        alpha=[np.pi / 2, 0.0, 0.0, np.pi / 2, -np.pi / 2, 0.0],
        qdot_limits=np.radians([120.0, 120.0, 180.0, 180.0, 180.0, 180.0]),
    )


def joint_frames(arm: DHArm, q: np.ndarray) -> np.ndarray:
    """All DH frames ``T_base_i`` for i = 0..6 (frame 0 = base, identity; frame 6 = flange).

    q: (..., 6) rad. Returns (..., 7, 4, 4). Joint i+1 rotates about the z axis of frame i.
    One configuration (q of shape (6,), the simulator's every step) takes :func:`_joint_frames_one`:
    the same numbers, bit for bit, without the batched path's per-row ``np.stack``.
    """
    theta = _as_q(q) + arm.offset
    ct, st = np.cos(theta), np.sin(theta)
    ca, sa = np.cos(arm.alpha), np.sin(arm.alpha)
    if theta.shape == (6,):
        return _joint_frames_one(arm, ct, st, ca, sa)
    out = np.zeros(theta.shape[:-1] + (7, 4, 4))
    out[..., 0, :, :] = _IDENTITY
    for i in range(6):
        A = np.zeros(theta.shape[:-1] + (4, 4))
        c, s = ct[..., i], st[..., i]
        A[..., 0, :] = np.stack([c, -s * ca[i], s * sa[i], arm.a[i] * c], axis=-1)
        A[..., 1, :] = np.stack([s, c * ca[i], -c * sa[i], arm.a[i] * s], axis=-1)
        A[..., 2, 1:] = [sa[i], ca[i], arm.d[i]]
        A[..., 3, 3] = 1.0
        out[..., i + 1, :, :] = out[..., i, :, :] @ A
    return out


def _joint_frames_one(arm: DHArm, ct: np.ndarray, st: np.ndarray, ca: np.ndarray, sa: np.ndarray) -> np.ndarray:
    """:func:`joint_frames` of one configuration: (7, 4, 4) from cos/sin of theta (6,) and alpha
    (6,). Each link matrix A_i holds the same products as the batched path's rows, and the chain
    the same (4, 4) @ (4, 4) products, so the result is identical (tests/test_hop.py)."""
    out = np.empty((7, 4, 4))
    out[0] = _IDENTITY
    a, d = arm.a, arm.d
    for i in range(6):
        c, s = ct[i], st[i]
        A = np.array([[c, -s * ca[i], s * sa[i], a[i] * c],
                      [s, c * ca[i], -c * sa[i], a[i] * s],
                      [0.0, sa[i], ca[i], d[i]],
                      [0.0, 0.0, 0.0, 1.0]])
        out[i + 1] = out[i] @ A
    return out


def forward_kinematics(arm: DHArm, q: np.ndarray) -> np.ndarray:
    """Flange pose ``T_base_flange``, shape (..., 4, 4), for joint angles q (..., 6) rad."""
    return joint_frames(arm, q)[..., 6, :, :]


def _tool(T_flange_tool: np.ndarray | None) -> np.ndarray:
    return _IDENTITY if T_flange_tool is None else np.asarray(T_flange_tool, dtype=float)


def spatial_jacobian(arm: DHArm, q: np.ndarray, T_flange_tool: np.ndarray | None = None):
    """Jacobian to the tool twist in BASE coordinates, linear part at the TOOL ORIGIN.

    ``J @ qdot = (v, w)``: v (m/s) = velocity of the tool-frame origin, w (rad/s) = angular
    velocity of the tool, both in base coordinates. Column i = (z_i x (p_tool - o_i), z_i) with
    z_i, o_i the axis and origin of DH frame i (i = 0..5). q (..., 6) rad; T_flange_tool (..., 4, 4)
    or None (tool = flange). Returns (..., 6, 6).
    """
    return _spatial_jacobian_of_frames(joint_frames(arm, q), T_flange_tool)


def _spatial_jacobian_of_frames(F: np.ndarray, T_flange_tool: np.ndarray | None) -> np.ndarray:
    """:func:`spatial_jacobian` from the DH frames ``F`` (..., 7, 4, 4) of :func:`joint_frames`."""
    p = (F[..., 6, :, :] @ _tool(T_flange_tool))[..., :3, 3]
    z, o = F[..., :6, :3, 2], F[..., :6, :3, 3]
    cols = np.concatenate([np.cross(z, p[..., None, :] - o), z], axis=-1)  # (..., 6 joints, 6)
    return np.swapaxes(cols, -1, -2)


def body_jacobian(arm: DHArm, q: np.ndarray, T_flange_tool: np.ndarray | None = None):
    """Jacobian to the tool's BODY twist: v (tool-origin velocity) and w, both in TOOL coordinates.

    ``J_body = blockdiag(R_tool_base, R_tool_base) @ spatial_jacobian``, i.e.
    ``twist_transform(pose(R_tool_base, 0)) @ J``: the two differ by a pure rotation of coordinates
    (same point, same singular values). Shapes as :func:`spatial_jacobian`.
    """
    return _body_jacobian_of_frames(joint_frames(arm, q), T_flange_tool)


def _body_jacobian_of_frames(F: np.ndarray, T_flange_tool: np.ndarray | None) -> np.ndarray:
    """:func:`body_jacobian` from the DH frames ``F`` (..., 7, 4, 4) of :func:`joint_frames` (one
    chain of frames for the tool pose and the spatial Jacobian: the same numbers)."""
    T_base_tool = F[..., 6, :, :] @ _tool(T_flange_tool)
    Rt = np.swapaxes(T_base_tool[..., :3, :3], -1, -2)
    J = _spatial_jacobian_of_frames(F, T_flange_tool)
    return np.concatenate([Rt @ J[..., :3, :], Rt @ J[..., 3:, :]], axis=-2)


def space_jacobian(arm: DHArm, q: np.ndarray) -> np.ndarray:
    """Space Jacobian ``J_s``: v = velocity of the body point at the BASE ORIGIN, w, base coords.

    ``(v_s, w)`` with ``[w]x, v_s`` read off ``dT/dt @ T^-1``; column i = (o_i x z_i, z_i).
    Independent of the tool. ``J_s = [[I, [p_tool]x], [0, I]] @ spatial_jacobian``. (..., 6, 6).
    """
    F = joint_frames(arm, q)
    z, o = F[..., :6, :3, 2], F[..., :6, :3, 3]
    return np.swapaxes(np.concatenate([np.cross(o, z), z], axis=-1), -1, -2)


def singularity_measures(J: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(manipulability sqrt(det(J J^T)) = |det J|, condition number s_max / s_min) of J (..., 6, 6).

    The condition number is inf at an exact singularity. It mixes m and rad, so it depends on the
    length unit; it is the same for :func:`spatial_jacobian` and :func:`body_jacobian`.
    """
    return _measures_of_singular_values(np.linalg.svd(J, compute_uv=False))


def _measures_of_singular_values(s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:func:`singularity_measures` from the singular values ``s`` (..., 6), largest first."""
    with np.errstate(divide="ignore"):
        cond = np.where(s[..., -1] > 0, s[..., 0] / np.where(s[..., -1] > 0, s[..., -1], 1), np.inf)
    return np.prod(s, axis=-1), cond


def _damped_pinv_solve(J: np.ndarray, x: np.ndarray, eps: float, lam_max: float) -> np.ndarray:
    """qdot = sum_k s_k / (s_k^2 + lam^2) (u_k . x) v_k, lam^2 = lam_max^2 (1 - (s_min/eps)^2)
    when s_min < eps, else 0 (exact inverse away from singularities)."""
    U, s, Vt = np.linalg.svd(J)
    lam2 = lam_max**2 * (1.0 - (s[-1] / eps) ** 2) if s[-1] < eps else 0.0
    return Vt.T @ (s / (s**2 + lam2) * (U.T @ x))


def inverse_kinematics(arm: DHArm, T_base_tool_target: np.ndarray, q_seed: np.ndarray,
                       T_flange_tool: np.ndarray | None = None, *, tol_m: float = 1e-10,
                       tol_rad: float = 1e-10, max_iter: int = 200, damping: float = 1e-2,
                       max_step_rad: float = 0.5) -> np.ndarray:
    """Joint angles q (6,) rad such that ``FK(q) @ T_flange_tool = T_base_tool_target`` (4, 4).

    Damped least squares (Levenberg-Marquardt style) from q_seed (6,), on the error (p_target - p,
    so3_log(R_target R^T)) in base coordinates with :func:`spatial_jacobian`; steps are capped at
    max_step_rad and every iterate is clipped to ``arm.q_limits``. Damping vanishes when the
    Jacobian is well conditioned, giving quadratic convergence. Raises GeometryError (with the
    residual in mm and deg) if tol_m / tol_rad are not reached within max_iter iterations.
    """
    Tt = np.asarray(T_base_tool_target, dtype=float)
    if Tt.shape != (4, 4):
        raise ShapeError(f"T_base_tool_target: expected shape (4, 4), got {Tt.shape}")
    q = np.clip(_as_q(q_seed).reshape(6).copy(), arm.q_limits[:, 0], arm.q_limits[:, 1])
    for _ in range(max_iter + 1):
        T = forward_kinematics(arm, q) @ _tool(T_flange_tool)
        e = np.concatenate([Tt[:3, 3] - T[:3, 3], so3_log(Tt[:3, :3] @ T[:3, :3].T)])
        if np.linalg.norm(e[:3]) <= tol_m and np.linalg.norm(e[3:]) <= tol_rad:
            return q
        dq = _damped_pinv_solve(spatial_jacobian(arm, q, T_flange_tool), e, 0.05, damping)
        norm = np.linalg.norm(dq)
        if norm > max_step_rad:
            dq *= max_step_rad / norm
        q = np.clip(q + dq, arm.q_limits[:, 0], arm.q_limits[:, 1])
    raise GeometryError(
        f"inverse_kinematics ({arm.name}) did not converge in {max_iter} iterations: residual "
        f"{1e3 * np.linalg.norm(e[:3]):.3f} mm, {np.degrees(np.linalg.norm(e[3:])):.3f} deg "
        "(target out of reach, beyond joint limits, or a poor seed)")


@dataclass(frozen=True, eq=False)
class ArmStepReport:
    """What one :meth:`SimulatedArm.apply_tool_twist` step did. Vectors are (6,).

    qdot_commanded: damped-pseudo-inverse joint velocities (rad/s) before any limit.
    qdot_applied: joint velocities actually integrated, (q_new - q_old) / dt.
    twist_applied: J @ qdot_applied, same frame as the command (m/s, rad/s).
    velocity_limited / position_limited: whether a velocity / position limit acted.
    manipulability, condition_number: of J at the start of the step (see singularity_measures).
    near_singular: condition_number above the arm's ``singular_condition`` threshold.
    damped: the damped pseudo-inverse damped this step (s_min below the arm's damping_threshold),
    so the twist applied is not the twist commanded even without any limit acting.
    smallest_singular_value: s_min of J at the start of the step (m or rad per rad).
    """

    frame: str
    qdot_commanded: np.ndarray
    qdot_applied: np.ndarray
    twist_applied: np.ndarray
    velocity_limited: bool
    position_limited: bool
    manipulability: float
    condition_number: float
    near_singular: bool
    damped: bool = False
    smallest_singular_value: float = float("nan")


class SimulatedArm:
    """The robot the simulator drives: a DH arm, its joint state, its tool and where its base is.

    arm: DHArm; q: (6,) rad initial joints; T_flange_tool (4, 4) (None = identity);
    T_world_base (4, 4) (None = identity). damping / damping_threshold: the damped pseudo-inverse
    uses lam^2 = damping^2 (1 - (s_min / damping_threshold)^2) when the smallest singular value
    s_min < damping_threshold, else none. singular_condition: condition number above which a step
    reports near_singular.
    """

    def __init__(self, arm: DHArm, q: np.ndarray, T_flange_tool: np.ndarray | None = None,
                 T_world_base: np.ndarray | None = None, *, damping: float = 0.05,
                 damping_threshold: float = 0.05, singular_condition: float = 1e3) -> None:
        self.arm = arm
        self._q = np.clip(_as_q(q).reshape(6).astype(float), arm.q_limits[:, 0], arm.q_limits[:, 1])
        self.T_flange_tool = _tool(T_flange_tool).copy()
        self.T_world_base = _tool(T_world_base).copy()
        self.damping, self.damping_threshold = damping, damping_threshold
        self.singular_condition = singular_condition
        self._frames_of: tuple[bytes, np.ndarray, np.ndarray] | None = None  # (q's bytes, frames, T_world_tool)

    def joint_state(self) -> np.ndarray:
        """Copy of the joint angles q, (6,) rad."""
        return self._q.copy()

    def _frames(self) -> tuple[np.ndarray, np.ndarray]:
        """(DH frames (7, 4, 4) of :func:`joint_frames`, ``T_world_tool`` (4, 4)) at the current q,
        computed once per configuration (a step asks the pose and the Jacobian at one q several
        times: the error before the step, the view and the pose after it). Keyed by q's bytes, so a
        q set or changed in place from outside is seen; callers get copies or fresh products."""
        key = self._q.tobytes()
        if self._frames_of is None or self._frames_of[0] != key:
            F = joint_frames(self.arm, self._q)
            self._frames_of = (key, F, self.T_world_base @ F[6] @ self.T_flange_tool)
        return self._frames_of[1], self._frames_of[2]

    def tool_pose_world(self) -> np.ndarray:
        """``T_world_tool`` (4, 4) = T_world_base @ FK(q) @ T_flange_tool (a fresh copy)."""
        return self._frames()[1].copy()

    def jacobian(self, frame: str = "tool") -> np.ndarray:
        """Current (6, 6) Jacobian: body_jacobian for frame "tool", spatial_jacobian for "base"."""
        if frame == "tool":
            return _body_jacobian_of_frames(self._frames()[0], self.T_flange_tool)
        if frame == "base":
            return _spatial_jacobian_of_frames(self._frames()[0], self.T_flange_tool)
        raise GeometryError(f"frame must be 'tool' or 'base', got {frame!r}")

    def apply_tool_twist(self, twist_vw: np.ndarray, dt: float, frame: str = "tool"):
        """Move the arm for dt s so that the tool follows ``twist_vw`` (6,) (v m/s, w rad/s).

        frame "tool": body twist of the tool, in tool coordinates; frame "base": tool-origin
        velocity and angular velocity in base coordinates. qdot = damped pinv(J) @ twist; if any
        |qdot_i| exceeds its limit the WHOLE vector is scaled by min_i(limit_i / |qdot_i|), so the
        direction of joint motion (hence, to first order, of the tool motion) is kept. Then
        q += dt * qdot is clipped to the position limits: a joint reaching its limit stops there
        (the others keep their velocity, so the direction is no longer kept). Returns ArmStepReport.
        """
        twist = np.asarray(twist_vw, dtype=float)
        if twist.shape != (6,):
            raise ShapeError(f"twist_vw: expected shape (6,), got {twist.shape}")
        if not dt > 0:
            raise GeometryError(f"dt must be > 0 s, got {dt}")
        J = self.jacobian(frame)
        qdot_cmd = _damped_pinv_solve(J, twist, self.damping_threshold, self.damping)
        ratio = np.max(np.abs(qdot_cmd) / self.arm.qdot_limits)
        qdot = qdot_cmd / ratio if ratio > 1.0 else qdot_cmd.copy()
        lo, hi = self.arm.q_limits[:, 0], self.arm.q_limits[:, 1]
        q_free = self._q + dt * qdot
        q_new = np.clip(q_free, lo, hi)
        qdot_applied = (q_new - self._q) / dt
        self._q = q_new
        sv = np.linalg.svd(J, compute_uv=False)  # one decomposition for both measures and s_min
        manip, cond = _measures_of_singular_values(sv)
        s_min = float(sv[-1])
        return ArmStepReport(
            frame=frame, qdot_commanded=qdot_cmd, qdot_applied=qdot_applied,
            twist_applied=J @ qdot_applied, velocity_limited=bool(ratio > 1.0),
            position_limited=bool(np.any(q_new != q_free)), manipulability=float(manip),
            condition_number=float(cond), near_singular=bool(cond > self.singular_condition),
            damped=bool(s_min < self.damping_threshold), smallest_singular_value=s_min)


__all__ = ["ArmStepReport", "DHArm", "SimulatedArm", "body_jacobian", "forward_kinematics",
           "inverse_kinematics", "joint_frames", "singularity_measures", "space_jacobian",
           "spatial_jacobian", "ur10"]
