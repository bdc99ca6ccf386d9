"""The ``invariant`` feature set's control law for one run (``catavs sim`` and ``controller-arm``),
eye-in-hand and eye-to-hand: :func:`catavs.feature_sets.invariant_task` (the batched study's law)
on one run, then the gain and the saturation as :func:`catavs.control.ibvs.ibvs_step`.

The set (:mod:`catavs.feature_sets`): translation from the k (k - 1) / 2 rotation invariants
``s_ij = n_i . n_j`` of the oriented unit normals, their interaction matrix ``L_I`` (P x 3, from
eq. (12) for each normal, no rotation part); rotation decoupled, ``R_hat = argmin sum |n*_i - R n_i|^2``
(Wahba) and ``w = theta u(R_hat)``. The task ``e_c = (v, theta u)`` is a **camera** twist: the
camera's motion relative to the target.

Eye-to-hand. The camera is fixed and the robot moves the target with the spatial twist tau in the
base frame; moving the target by tau is the same relative motion as moving the camera by
``-cVb tau`` (eq. (21)'s form, :func:`catavs.features.eye_to_hand_interaction_matrix`). The camera
task is therefore turned into the commanded one as for the other sets: ``e_b = -bVc e_c``
(``bVc = cVb^-1``), which is exactly what ``L_e^+ e`` gives for them (``L_e = -L cVb`` with cVb
invertible: ``L_e^+ = -cVb^-1 L^+``). Then ``tau = -lambda e_b`` with the gain evaluated on
``max |e_b|`` and the whole twist saturated, as every set's command.
"""

from __future__ import annotations

import numpy as np

from catavs.control.ibvs import IBVSCommand, IBVSConfig, InteractionModel, ModelInfo, saturate_twist
from catavs.errors import DegenerateConfigurationError
from catavs.feature_sets import (
    interaction_matrix_invariant,
    invariant_features,
    invariant_task,
    oriented_directions,
    pinv_batch,
    sphere_error,
)
from catavs.geometry import pose_inverse, twist_transform

__all__ = ["INVARIANT_MODELS", "InvariantLaw"]

#: The study's name of the translation model for each scenario ``control.interaction``
#: (``estimated``: the current model with the online depths). ``hybrid`` is the sphere set's.
INVARIANT_MODELS = {InteractionModel.DESIRED: "desired", InteractionModel.CURRENT: "current",
                    InteractionModel.MEAN: "mean", InteractionModel.ESTIMATED: "current"}


class InvariantLaw:
    """The invariant set's law for one run, taught at the desired pose.

    Parameters: ``n_star`` (k, 3) the desired unit normals, oriented like the model's lines;
    ``u_est_star`` (k, 3) the estimated directions and ``h_star`` (k,) (m) the distances at the
    desired pose (camera frame); ``(n_model_star, u_model_star)`` (k, 3) the model's consistent
    pair there (orients u, :func:`catavs.feature_sets.oriented_directions`); ``T_c_b`` (4, 4) the
    base in the camera (eye-to-hand) or None (eye-in-hand: the task is the command).
    Raises DegenerateConfigurationError when the desired translation rows have rank < 3."""

    def __init__(self, n_star: np.ndarray, u_est_star: np.ndarray, h_star: np.ndarray, n_model_star: np.ndarray,
                 u_model_star: np.ndarray, T_c_b: np.ndarray | None) -> None:
        self.n_star = np.asarray(n_star, dtype=float)
        self.s_star = invariant_features(self.n_star)  # (P,)
        u = oriented_directions(self.n_star, u_est_star, n_model_star, u_model_star)
        self.LI_star = interaction_matrix_invariant(self.n_star, u, np.asarray(h_star, dtype=float))[..., :3]
        pinv, ok, cond = pinv_batch(self.LI_star[None], rank=3)
        if not ok[0]:
            raise DegenerateConfigurationError(
                "the invariant set's translation rows (n_i . n_j) have rank < 3 at the desired pose: the "
                "interpretation planes share an axis (or two lines lie in one plane)")
        self.LI_star_pinv = pinv[0]  # (3, P)
        #: The desired model as the other sets report it: rank 3 (translation) + 3 (rotation).
        self.desired = ModelInfo(self.LI_star_pinv, 6, float(cond[0]))
        # eye-to-hand: e_b = -bVc e_c (module doc); eye-in-hand: the identity
        self.camera_to_command = (np.eye(6) if T_c_b is None
                                  else -twist_transform(pose_inverse(np.asarray(T_c_b, dtype=float))))

    def error(self, n: np.ndarray) -> np.ndarray:
        """The task error (P + 3k,): the invariants' ``s_I - s_I*`` then the normals'
        ``log_{n*}(n)`` (:func:`catavs.feature_sets.sphere_error`), the study's error: its norm
        is what the convergence test compares (at least the sphere set's error)."""
        n = np.asarray(n, dtype=float)
        return np.concatenate([invariant_features(n) - self.s_star, sphere_error(n, self.n_star).reshape(-1)])

    def command(self, n: np.ndarray, config: IBVSConfig, model: tuple | None = None) -> IBVSCommand:
        """The command for the oriented measured normals n (k, 3). ``model = (u_c, n_c, h_c)``
        (k, 3), (k, 3), (k,): the model lines at the current pose (directions, normals, distances;
        ``estimated``: the online h) for the current and mean models; None for ``desired``.
        Raises DegenerateConfigurationError when the model used has rank < 3."""
        n = np.asarray(n, dtype=float)
        name = INVARIANT_MODELS[config.model]
        error = self.error(n)
        P = self.s_star.size
        batched = None if model is None else tuple(np.asarray(m, dtype=float)[None] for m in model)
        task_c, ok, cond = invariant_task(n[None], self.n_star[None], error[None, :P], name, self.LI_star[None],
                                          self.LI_star_pinv[None], batched, return_condition=True)
        if not ok[0]:
            raise DegenerateConfigurationError(
                f"the invariant set's {name} translation model has rank < 3 (the interpretation planes share an axis)")
        task = self.camera_to_command @ task_c[0]
        lam = config.gain(float(np.max(np.abs(task))))
        twist, saturated = saturate_twist(-lam * task, config.max_linear_mps, config.max_angular_radps)
        return IBVSCommand(twist, error, task, lam, saturated, 6, float(cond[0]))
