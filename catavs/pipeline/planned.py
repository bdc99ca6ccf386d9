"""The ``planned`` interaction model for one run (``catavs sim`` and ``controller-arm``): the batched
study's planned reference (:func:`catavs.planning.make_plan`, :func:`catavs.planning.planned_reference`)
on one run, ``paper`` and ``sphere`` sets, eye-in-hand and eye-to-hand.

At the first control step the plan is made from the first measurement and the pose of the lines
then (the pose the ``current`` model takes at every step: ``sim/view``, or with
``control.pose_source: lines`` the pose estimated from the measured normals): the camera's pose
in the desired camera frame, ``T = T_c*_o T_c_o^-1`` (the relative pose: eye-to-hand too, where
the target moves), a straight-line / geodesic pose path to the goal with a quintic time law, and
the modelled lines (the taught s*'s normals, the estimated directions, the model's h) projected
along it into the reference s*(t). Every step (t = (step - first step) dt):

``tau = -lambda L^+ e + L^+ ds*/dt``, ``e = log_{n*(t)}(n)`` (sphere) or ``s - s*(t)`` (paper),
L the modelled lines' matrix at the planned pose (eq. (12) / eqs. (15)-(17); eye-to-hand turned
by eq. (21), ``L_e = -L cVb``, so that ``L_e^+ ds*/dt`` is the commanded target twist whose
relative motion is the planned one), lambda the scenario's gain times
:data:`catavs.planning.FEEDBACK_GAIN_FACTOR` while t < D; from t = D on, s*(t) = s* and L the
model at the goal, lambda the scenario's. The whole twist is saturated as every set's command.
The run converges only past the path's end (the error to the reference is small all along it).
"""

from __future__ import annotations

import numpy as np

from catavs import planning
from catavs.control.ibvs import IBVSCommand, IBVSConfig, prepare_model, saturate_twist
from catavs.errors import DegenerateConfigurationError
from catavs.feature_sets import oriented_directions, sphere_error
from catavs.features import eye_to_hand_interaction_matrix, normal_from_features
from catavs.geometry import pose_inverse

__all__ = ["REFERENCE_MIN_NZ", "PlannedLaw"]

#: The paper set's reference is undefined where its interpretation plane reaches the mirror axis:
#: below this |n_z| of a reference normal the run stops (the study's reason 7, its LOST_NZ).
REFERENCE_MIN_NZ = 1e-3


class PlannedLaw:
    """The planned reference and its law for one run, taught at the desired pose.

    Parameters: ``s_star`` (k, d) the desired features (sphere: unit normals oriented like the
    model's lines; paper: (B3, B4)); ``u_est_star`` (k, 3) the estimated directions and
    ``h_star`` (k,) m the model's distances at the desired pose (camera frame);
    ``(n_model_star, u_model_star)`` (k, 3) the model's consistent pair there (orients u);
    ``sphere``; ``T_c_b`` (4, 4) the base in the camera (eye-to-hand) or None (eye-in-hand);
    ``dt_s``; the velocity limits (the path's duration keeps the planned twist within
    :data:`catavs.planning.DEFAULT_SPEED_FRACTION` of them)."""

    def __init__(self, s_star: np.ndarray, u_est_star: np.ndarray, h_star: np.ndarray, n_model_star: np.ndarray,
                 u_model_star: np.ndarray, sphere: bool, T_c_b: np.ndarray | None, dt_s: float,
                 max_linear_mps: float, max_angular_radps: float) -> None:
        s_star = np.asarray(s_star, dtype=float)
        self.sphere = bool(sphere)
        self.s_star = s_star.reshape(-1)
        # the model's goal normals: the taught s* (the reference ends exactly there)
        n0 = s_star if self.sphere else normal_from_features(s_star)
        u_m = oriented_directions(n0, np.asarray(u_est_star, dtype=float), n_model_star, u_model_star)
        self.u_m = u_m[None]  # (1, k, 3) goal (desired camera) frame
        self.m_m = (np.asarray(h_star, dtype=float)[:, None] * n0)[None]
        self.T_c_b = None if T_c_b is None else np.asarray(T_c_b, dtype=float)
        self.dt_s = float(dt_s)
        self.limits = (float(max_linear_mps), float(max_angular_radps))
        self.plan: tuple | None = None
        self.first_step = 0

    @property
    def started(self) -> bool:
        return self.plan is not None

    @property
    def duration_s(self) -> float:
        """The planned path's duration D (s); NaN before the plan."""
        return float(self.plan[1][0]) if self.plan is not None else float("nan")

    def start(self, step: int, T_c_o: np.ndarray, T_c_o_star: np.ndarray, n_measured: np.ndarray) -> None:
        """Make the plan at control step ``step`` from the pose of the target in the camera
        ``T_c_o`` (4, 4) (and at the desired pose, ``T_c_o_star``) and the first measured normals
        (k, 3) (sphere: oriented as the run takes them; paper: the n_z > 0 normals of s)."""
        T0 = np.asarray(T_c_o_star, dtype=float) @ pose_inverse(np.asarray(T_c_o, dtype=float))
        self.plan = planning.make_plan(T0[None], self.u_m, self.m_m, np.asarray(n_measured, dtype=float)[None],
                                       *self.limits, geodesic=self.sphere)
        self.first_step = int(step)

    def time_s(self, step: int) -> float:
        return (int(step) - self.first_step) * self.dt_s

    def past_end(self, step: int) -> bool:
        """The path is over at ``step`` (the reference is s*)."""
        return self.started and self.time_s(step) >= self.duration_s

    def command(self, step: int, s_k: np.ndarray, config: IBVSConfig) -> IBVSCommand:
        """The command at control step ``step`` for the measured features ``s_k`` (k, d) (sphere:
        oriented unit normals). Raises DegenerateConfigurationError when the model at the planned
        pose has rank < 6 or (paper) the reference reaches the mirror axis."""
        if self.plan is None:
            raise RuntimeError("PlannedLaw.command before start")
        t = self.time_s(step)
        s_ref, s_dot, L, min_nz = planning.planned_reference(self.plan, self.u_m, self.m_m, t, self.sphere)
        past = t >= self.duration_s
        s_ref = self.s_star if past else s_ref[0]  # the end: s* exactly (the study's rule)
        if not self.sphere and min_nz[0] < REFERENCE_MIN_NZ:
            raise DegenerateConfigurationError(
                f"the planned reference's interpretation plane reaches the mirror axis (|n_z| < {REFERENCE_MIN_NZ:g})")
        L = L[0]
        if self.T_c_b is not None:
            L = eye_to_hand_interaction_matrix(L, self.T_c_b)
        info = prepare_model(L)
        s = np.asarray(s_k, dtype=float)
        if self.sphere:
            error = sphere_error(s.reshape(-1, 3), s_ref.reshape(-1, 3)).reshape(-1)
        else:
            error = s.reshape(-1) - s_ref
        task = info.L_pinv @ error
        lam = config.gain(float(np.max(np.abs(task)))) * (1.0 if past else planning.FEEDBACK_GAIN_FACTOR)
        twist = -lam * task + info.L_pinv @ s_dot[0]
        twist, saturated = saturate_twist(twist, config.max_linear_mps, config.max_angular_radps)
        return IBVSCommand(twist, error, task, lam, saturated, info.rank, info.condition_number)
