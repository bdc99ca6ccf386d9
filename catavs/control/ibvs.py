"""Image-based control of a 6-DOF robot from k >= 3 lines (Section III-A, eqs. (18)-(20)).

``e = L_hat^+ (s - s*)`` (18), ``tau = -lambda e`` (20). The model ``L_hat`` of the stacked
(2k x 6) interaction matrix is taken at the desired pose (the paper), at the current pose, or as
their mean (``0.5 (L + L*)``). For eye-to-hand, pass the eye-to-hand matrices of eq. (21)
(:func:`catavs.features.eye_to_hand_interaction_matrix`) and tau is the object's twist.

Beyond the paper, opt-in (``control.weak_mode_gain`` G > 1, issue #14): with the SVD
``L_hat = U diag(sigma) V^T``, ``e = V diag(g_i / sigma_i) U^T (s - s*)``, ``g_i = min(sigma_1 /
sigma_i, G)``: the closed loop converges up to G times faster along the pose directions the
features see least. Near the goal (``s - s* ~ L delta``, ``L_hat ~ L``) the pose error's component
along the i-th direction decays at ``lambda g_i``, so the residual left when ``|s - s*|`` falls
below the stop rule's tolerance lies along the best-seen directions, and the pose error per unit
feature error is near ``1 / sigma_1`` (in the twist's units) instead of set by whichever mode of
``L_hat^+ L`` is slowest, which a few per cent of error in L_hat (an estimated h, a wrong
calibration) changes (docs/features.md, "Why the miscalibrated exact runs are 3-4x"). The arm's
controller uses it only near the goal (:data:`catavs.pipeline.arm.WEAK_MODE_NEAR`), where the loop
is linear; farther the larger gains would amplify the model's error.

The step is a pure function. Its cost with ``L_hat`` at the desired pose is one 6 x 2k product:
the pseudo-inverse is computed once, in :func:`prepare_model`.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum

import numpy as np

from catavs.control.gains import AdaptiveGain, ConstantGain
from catavs.errors import DegenerateConfigurationError, ShapeError


class InteractionModel(str, Enum):
    DESIRED = "desired"
    CURRENT = "current"
    MEAN = "mean"
    ESTIMATED = "estimated"  # at the current pose, with each line's h estimated online (catavs.depth)
    HYBRID = "hybrid"  # sphere set: per line mean within 90 deg of n*, current past (feature_sets.hybrid_rows)
    PLANNED = "planned"  # a reference s*(t) along a planned pose path, feedforward (catavs.pipeline.planned)


@dataclass(frozen=True)
class ModelInfo:
    """A pseudo-inverted interaction model with its rank and condition number."""

    L_pinv: np.ndarray  # (6, 2k): the pseudo-inverse (weighted by the weak-mode gains when G > 1)
    rank: int
    condition_number: float


def prepare_model(L_hat: np.ndarray, rank_tol: float = 1e-8, weak_mode_gain: float = 1.0) -> ModelInfo:
    """Pseudo-inverse (SVD) of a stacked model (2k, 6), with rank and condition number.

    ``weak_mode_gain`` G >= 1 (dimensionless; 1: the plain pseudo-inverse, eq. (18)): the i-th
    singular direction's inverse ``1 / sigma_i`` is multiplied by ``min(sigma_1 / sigma_i, G)``
    (the module docstring), so the weakest directions are inverted up to G times harder.

    Raises :class:`DegenerateConfigurationError` if the rank is below 6 (fewer than three
    independent interpretation planes, or a singular configuration): 6 DOF cannot be controlled.
    """
    L_hat = np.asarray(L_hat, dtype=float)
    if L_hat.ndim != 2 or L_hat.shape[1] != 6:
        raise ShapeError(f"L_hat: expected shape (2k, 6), got {L_hat.shape}")
    if not np.isfinite(L_hat).all():
        raise DegenerateConfigurationError("the interaction matrix is not finite (a degenerate line?)")
    U, sv, Vt = np.linalg.svd(L_hat, full_matrices=False)
    rank = int(np.sum(sv > rank_tol * max(sv[0], 1e-300)))
    cond = float(sv[0] / sv[-1]) if sv[-1] > 0 else float("inf")
    if rank < 6:
        raise DegenerateConfigurationError(
            f"the interaction matrix has rank {rank} < 6: the lines define fewer than three "
            "independent interpretation planes (or a singular configuration); 6 DOF cannot be controlled"
        )
    if not (np.isfinite(weak_mode_gain) and weak_mode_gain >= 1.0):
        raise ValueError(f"weak_mode_gain: expected a finite G >= 1, got {weak_mode_gain}")
    if weak_mode_gain > 1.0:
        L_pinv = (Vt.T * (np.minimum(sv[0] / sv, weak_mode_gain) / sv)) @ U.T
    else:
        L_pinv = (Vt.T / sv) @ U.T
    return ModelInfo(L_pinv, rank, cond)


@dataclass(frozen=True)
class IBVSConfig:
    """Gain, interaction model and velocity saturation of the 6-DOF task; ``weak_mode_gain`` G
    (>= 1, 1: eq. (18) as in the paper) the model's weak-direction gains (:func:`prepare_model`),
    for the models prepared each step (current, mean, estimated, hybrid; the desired model is
    prepared once by the caller, with the same G)."""

    gain: ConstantGain | AdaptiveGain = ConstantGain(0.5)
    model: InteractionModel = InteractionModel.DESIRED
    max_linear_mps: float = np.inf
    max_angular_radps: float = np.inf
    weak_mode_gain: float = 1.0


@dataclass(frozen=True)
class IBVSCommand:
    """One control step's output: the twist (v, w) and what produced it."""

    twist_vw: np.ndarray  # (6,)
    error: np.ndarray  # s - s*, (2k,)
    task_error: np.ndarray  # e of eq. (18), (6,)
    gain: float
    saturated: bool
    rank: int
    condition_number: float


def saturate_twist(twist_vw: np.ndarray, max_linear: float, max_angular: float) -> tuple[np.ndarray, bool]:
    """Scale the whole twist so |v| <= max_linear and |w| <= max_angular (direction kept)."""
    nv = float(np.linalg.norm(twist_vw[:3]))
    nw = float(np.linalg.norm(twist_vw[3:]))
    scale = 1.0
    if nv > max_linear:
        scale = min(scale, max_linear / nv)
    if nw > max_angular:
        scale = min(scale, max_angular / nw)
    return (twist_vw * scale, True) if scale < 1.0 else (twist_vw, False)


def ibvs_step(
    s: np.ndarray,
    s_star: np.ndarray,
    config: IBVSConfig,
    desired: ModelInfo | None = None,
    L_current: np.ndarray | None = None,
    L_desired: np.ndarray | None = None,
    error: np.ndarray | None = None,
) -> IBVSCommand:
    """One step of eq. (20): ``tau = -lambda L_hat^+ (s - s*)`` with saturation.

    Parameters: s, s_star (2k,); for ``model=desired`` the prepared ``desired`` model; for
    ``current`` (and ``estimated``, whose L_current uses estimated depths; ``hybrid``, whose
    L_current holds the rows :func:`catavs.feature_sets.hybrid_rows` chose) the current stacked
    matrix ``L_current`` (m, 6); for ``mean`` both ``L_current``
    and ``L_desired``. ``error`` (m,) replaces ``s - s*`` when given (the sphere feature set's
    error on the sphere, :func:`catavs.feature_sets.sphere_error`).
    """
    s = np.asarray(s, dtype=float)
    # the task error: s - s*, unless the feature set defines its own (the sphere set's geodesic one)
    error = s - np.asarray(s_star, dtype=float) if error is None else np.asarray(error, dtype=float)
    if config.model is InteractionModel.DESIRED:
        if desired is None:
            raise ValueError("model=desired needs the prepared desired model")
        info = desired
    elif config.model in (InteractionModel.CURRENT, InteractionModel.ESTIMATED, InteractionModel.HYBRID):
        info = prepare_model(L_current, weak_mode_gain=config.weak_mode_gain)  # hybrid: the per-line rows
    else:
        info = prepare_model(0.5 * (np.asarray(L_current) + np.asarray(L_desired)),
                             weak_mode_gain=config.weak_mode_gain)
    task = info.L_pinv @ error
    lam = config.gain(float(np.max(np.abs(task))))
    twist, saturated = saturate_twist(-lam * task, config.max_linear_mps, config.max_angular_radps)
    return IBVSCommand(twist, error, task, lam, saturated, info.rank, info.condition_number)
