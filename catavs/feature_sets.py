"""Feature sets for the 6-DOF task: the paper's s = (B3, B4), and the unit normal on the sphere.

Every feature set is a function of the interpretation-plane normals n (k, 3) that the measurement
stages already estimate (the exact image, the great-circle fit of sampled or tracked points, the
lifted dots), plus its interaction matrix:

* ``paper``: ``s = (n_x / n_z, n_y / n_z)`` (eq. (6)), 2 per line, ``L`` of eqs. (15)-(17)
  (:mod:`catavs.features`). Undefined where ``n_z = 0``: the interpretation plane contains the
  mirror axis (the image is a straight line through the principal point, or the conic of a
  parabolic mirror vanishes). This is the default, the paper's.
* ``sphere``: the unit normal itself, ``s = n`` (3 per line), with ``n_dot = L_n (v, w)``,
  ``L_n = ((1/h) (u x n) n^T, [n]x)`` (eq. (12)). Defined for every line not through the mirror
  centre, ``n_z = 0`` and images through the principal point included.
* ``invariant``: translation from the pair products ``n_i . n_j`` (invariant to the camera's
  rotation, :func:`invariant_features`, :func:`interaction_matrix_invariant`), rotation decoupled
  from the normals (:func:`rotation_from_normals`, :func:`invariant_task`); measured as the sphere
  set (the oriented normals). Its one-run law: :class:`catavs.pipeline.invariant.InvariantLaw`.

Rank of the sphere set. ``n^T L_n = 0`` (``n . (u x n) = 0`` and ``n^T [n]x = 0``): each 3 x 6
block has rank 2, its rows spanning the tangent plane of the sphere at n; the stacked 3k x 6
matrix has rank 6 for k >= 3 lines in general position (the same condition as the paper's 2k x 6).
The control's pseudo-inverse is the SVD one of :func:`catavs.control.ibvs.prepare_model`, on the
full 3k x 6 matrix: with full column rank it is ``(L^T L)^-1 L^T``, whose range ignores, line by
line, the component of the error ``e_i = n_i - n_i*`` along the normal the block was built at
(``L_i^T n_i = 0``). That radial component is second order: ``n_i* . e_i = -(1/2) |e_i|^2`` for
unit vectors, so the error ``n - n*`` (a chord, not the geodesic) drives the same first-order motion
as the tangent-plane error. A model at the desired pose discards the radial part along n*, one at
the current pose along n; both vanish together with e.

Sign of n. A plane has two unit normals; the sphere set needs one chosen consistently, in s and in
s* and along a run (the paper's set does not: s is invariant to it). The sign convention is that
of the 3-D line the controller models: n oriented with its direction u (``h n = P x u``, h > 0),
u fixed in the target frame. :func:`orient_normals` flips a measured n to agree with a reference
(the model's predicted normal at the first step, the previous measurement afterwards); the
interaction matrix then takes u oriented like the model's (:func:`model_lines_sphere`), so that
``h n = P x u`` holds with h > 0 and eq. (12) applies as written.

Eye-to-hand: eq. (21)'s form ``L_e = -L cVb`` holds for any m x 6 matrix of a camera-frame
feature (:func:`catavs.features.eye_to_hand_interaction_matrix`), L_n included.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from catavs.errors import CatavsError, ScenarioError, ShapeError
from catavs.features import features_from_normal, interaction_matrix, interaction_matrix_normal, normal_from_features
from catavs.geometry import so3_log

#: The feature sets a scenario's ``control.features`` may name.
FEATURE_SETS = ("paper", "sphere", "invariant")
#: Every feature set the batched study (:mod:`catavs.study`) knows: the same three.
STUDY_FEATURE_SETS = FEATURE_SETS
#: The sets measured as the lines' oriented unit normals n (k, 3) (the others: s = (B3, B4)).
NORMAL_SETS = ("sphere", "invariant")
#: Rank tolerance of a batched model (relative to its largest singular value), as prepare_model.
RANK_TOL = 1e-8


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def orient_normals(n: np.ndarray, n_ref: np.ndarray) -> np.ndarray:
    """Unit normals (..., 3) ``n`` flipped where they point away from ``n_ref`` (..., 3).

    ``n . n_ref < 0`` -> ``-n``. Exactly orthogonal (``n . n_ref = 0``) keeps n: that happens only
    if the reference is 90 degrees off, which continuity from one control step to the next (or a
    model of the lines to within tens of degrees) excludes.
    """
    n = np.asarray(n, dtype=float)
    n_ref = np.asarray(n_ref, dtype=float)
    if n.shape[-1:] != (3,) or n_ref.shape[-1:] != (3,):
        raise ShapeError(f"n {n.shape} and n_ref {n_ref.shape}: expected (..., 3)")
    return np.where(np.sum(n * n_ref, axis=-1, keepdims=True) < 0, -n, n)


def oriented_directions(n: np.ndarray, u_est: np.ndarray, n_model: np.ndarray, u_model: np.ndarray) -> np.ndarray:
    """Estimated directions (..., 3) made orthogonal to the measured normals n and oriented so
    that (n, u) is a consistent Plücker pair (``h n = P x u`` with h > 0).

    ``(n_model, u_model)`` is a consistent pair of the same line (the model's): u is oriented like
    ``u_model`` where n agrees with ``n_model``, and against it where n was measured with the other
    sign (flipping n and u together keeps the pair consistent, ERRATA 3).
    """
    u = u_est - np.sum(u_est * n, axis=-1, keepdims=True) * n
    u = _unit(u)
    u = np.where(np.sum(u * u_model, axis=-1, keepdims=True) < 0, -u, u)
    return np.where(np.sum(n * n_model, axis=-1, keepdims=True) < 0, -u, u)


def sphere_error(n: np.ndarray, n_star: np.ndarray) -> np.ndarray:
    """The sphere set's task error (..., 3): the logarithm of n at n* on the unit sphere,
    ``log_{n*}(n) = theta / sin(theta) (n - cos(theta) n*)``, ``theta = angle(n, n*)``.

    Tangent at n*, so entirely seen by a model taken at the desired pose (whose rows span that
    tangent plane, ``L_n*^T n* = 0``), with length the geodesic distance; to first order it is the
    chord n - n*. The chord itself would be blind to its radial part, ``-(1/2)|n - n*|^2 n*``,
    which dominates past 90 degrees (n = -n* gives a chord the desired model does not see at all).
    Degenerate branches: theta = 0 gives 0; theta = pi (n = -n*, the direction of the geodesic
    undefined) gives the chord ``n - n* = -2 n*`` (no motion from a desired-pose model: the run
    is then caught by the convergence test, never as a NaN).
    """
    n = np.asarray(n, dtype=float)
    n_star = np.asarray(n_star, dtype=float)
    c = np.clip(np.sum(n * n_star, axis=-1, keepdims=True), -1.0, 1.0)
    t = n - c * n_star
    sin = np.linalg.norm(t, axis=-1, keepdims=True)
    theta = np.arctan2(sin, c)
    small = sin < 1e-12
    scale = np.where(small, 1.0, theta / np.where(small, 1.0, sin))
    return np.where(small & (c < 0), n - n_star, scale * t)


def interaction_matrix_sphere(n: np.ndarray, u: np.ndarray, h: np.ndarray) -> np.ndarray:
    """``L_n`` (..., 3, 6) of eq. (12): ``n_dot = L_n (v, w)`` for the unit normal n (..., 3) of a
    line with direction u (..., 3) and distance h (...,) (m), (n, u) consistent (``h n = P x u``).

    ``L_n = ((1/h) (u x n) n^T, [n]x)``: the translation part is ``(v . n / h) (u x n)``, the
    rotation part ``-w x n``. Rank 2 (``n^T L_n = 0``). Defined for every n, ``n_z = 0`` included;
    h must be > 0 (a line through the centre has no interpretation plane).
    """
    n = np.asarray(n, dtype=float)
    u = np.asarray(u, dtype=float)
    h = np.asarray(h, dtype=float)
    if n.shape[-1:] != (3,) or u.shape[-1:] != (3,):
        raise ShapeError(f"n {n.shape} and u {u.shape}: expected (..., 3)")
    return interaction_matrix_normal(n, u, h)


def model_lines_sphere(n: np.ndarray, u_est: np.ndarray, h_est: np.ndarray, n_model: np.ndarray,
                       u_model: np.ndarray) -> np.ndarray:
    """Per-line sphere interaction matrices (k, 3, 6) from measured, oriented normals n (k, 3)
    and the estimated (u, h): u made orthogonal to n and oriented by the model's consistent pair
    (:func:`oriented_directions`), then eq. (12)."""
    u = oriented_directions(n, u_est, n_model, u_model)
    return interaction_matrix_sphere(n, u, h_est)



def model_lines(s: np.ndarray, u_est: np.ndarray, h_est: np.ndarray, u_ref: np.ndarray) -> np.ndarray:
    """Per-line ``paper`` interaction matrices (..., k, 2, 6) from measured s (..., k, 2) and the
    estimated (u, h) (..., k, 3), (..., k): eqs. (15)-(17).

    u_est is projected orthogonally to the measured normal (n_z > 0, from s) and oriented like
    ``u_ref`` (the canonical direction, ERRATA 3), so the model is consistent with n_z > 0.
    """
    n_hat = normal_from_features(s)
    u = u_est - np.sum(u_est * n_hat, axis=-1, keepdims=True) * n_hat
    u = u / np.linalg.norm(u, axis=-1, keepdims=True)
    u = np.where(np.sum(u * u_ref, axis=-1, keepdims=True) < 0, -u, u)
    return interaction_matrix(s, u, h_est)

# ------------------------------------------------------------------ rotation-invariant set
def line_pairs(k: int) -> tuple[np.ndarray, np.ndarray]:
    """Index arrays (i, j) of the k (k - 1) / 2 pairs i < j, in row-major order."""
    i, j = np.triu_indices(int(k), 1)
    return i, j


def invariant_features(n: np.ndarray) -> np.ndarray:
    """The ``invariant`` set's translation features (..., P): ``s_ij = n_i . n_j`` for every
    pair i < j of the k oriented unit normals n (..., k, 3), P = k (k - 1) / 2.

    Invariant to any rotation of the camera (``n -> R^T n`` for every line), so they depend on
    its position only: the idea of Tahri, Mezouar, Chaumette & Corke (T-RO 2010, rotation
    invariants on the sphere of the unified model, there from points) applied to the lines'
    interpretation planes. Defined wherever the normals are (n_z = 0 included)."""
    n = np.asarray(n, dtype=float)
    if n.ndim < 2 or n.shape[-1] != 3:
        raise ShapeError(f"n {n.shape}: expected (..., k, 3)")
    i, j = line_pairs(n.shape[-2])
    return np.einsum("...pi,...pi->...p", n[..., i, :], n[..., j, :])


def interaction_matrix_invariant(n: np.ndarray, u: np.ndarray, h: np.ndarray) -> np.ndarray:
    """``L_I`` (..., P, 6) of the pair products ``s_ij = n_i . n_j`` (:func:`invariant_features`)
    from eq. (12) for each normal: ``d/dt (n_i . n_j) = n_j . n_i' + n_i . n_j'`` with
    ``n' = (v . n / h)(u x n) - w x n``. The rotation terms cancel
    (``n_j . (w x n_i) + n_i . (w x n_j) = 0``), so

    ``L_I[ij] = ( ((u_i x n_i) . n_j / h_i) n_i^T + ((u_j x n_j) . n_i / h_j) n_j^T ,  0 )``.

    Parameters: n, u (..., k, 3) consistent pairs (``h n = P x u``), h (..., k) > 0 (m).
    Degenerate: a pair with parallel planes (n_i = +-n_j, e.g. parallel lines coplanar with the
    centre) has a zero row; three lines whose planes share an axis leave the rows rank-deficient
    (the controller's pseudo-inverse then requires rank 3 of the stacked rows)."""
    n = np.asarray(n, dtype=float)
    u = np.asarray(u, dtype=float)
    h = np.asarray(h, dtype=float)
    if n.shape[-1:] != (3,) or u.shape != n.shape or h.shape != n.shape[:-1]:
        raise ShapeError(f"n {n.shape}, u {u.shape}, h {h.shape}: expected (..., k, 3), (..., k, 3), (..., k)")
    i, j = line_pairs(n.shape[-2])
    p = np.cross(u, n) / h[..., None]  # (..., k, 3): (u x n) / h
    ni, nj = n[..., i, :], n[..., j, :]
    ci = np.einsum("...pi,...pi->...p", p[..., i, :], nj)
    cj = np.einsum("...pi,...pi->...p", p[..., j, :], ni)
    L = np.zeros(n.shape[:-2] + (i.size, 6))
    L[..., :3] = ci[..., None] * ni + cj[..., None] * nj
    return L


def rotation_from_normals(n: np.ndarray, n_star: np.ndarray) -> np.ndarray:
    """The rotation (..., 3, 3) that best maps the measured normals n (..., k, 3) onto the desired
    ones n* (Wahba's problem, ``argmin_R sum |n*_i - R n_i|^2``, SVD solution with the
    determinant fixed to +1). At the desired position ``n_i = R_c^T n*_i`` for a camera turned by
    R_c (its orientation in the desired frame), so this is R_c exactly there and an estimate of it
    elsewhere; the ``invariant`` set's rotation control is ``w = -lambda theta u`` of it.
    Degenerate: fewer than two non-parallel normals leave R undetermined about their axis (the SVD
    still returns a rotation; the stacked translation rows need k >= 3 anyway)."""
    n = np.asarray(n, dtype=float)
    n_star = np.asarray(n_star, dtype=float)
    if n.shape != n_star.shape or n.shape[-1] != 3 or n.ndim < 2:
        raise ShapeError(f"n {n.shape} and n_star {n_star.shape}: expected the same (..., k, 3)")
    B = np.einsum("...ki,...kj->...ij", n_star, n)
    U, _, Vt = np.linalg.svd(B)
    d = np.sign(np.linalg.det(U @ Vt))
    d = np.where(d == 0, 1.0, d)
    D = np.ones(B.shape[:-1])
    D[..., 2] = d
    return (U * D[..., None, :]) @ Vt


def pinv_batch(L: np.ndarray, rank: int = 6):
    """Per-run pseudo-inverses (R, c, m) of stacked models L (R, m, c) (SVD; full column rank
    ``rank`` = c required), rank ok (R,), condition number (R,). A run whose L is not finite or
    has a lower rank (relative tolerance :data:`RANK_TOL`) gets a zero pseudo-inverse and ok False."""
    finite = np.isfinite(L).all(axis=(1, 2))
    L = np.where(finite[:, None, None], L, 0.0)
    U, sv, Vt = np.linalg.svd(L, full_matrices=False)
    top = np.maximum(sv[:, :1], 1e-300)
    ok = finite & (np.sum(sv > RANK_TOL * top, axis=1) == rank)
    safe = np.where(ok[:, None], sv, 1.0)
    L_pinv = (np.swapaxes(Vt, -1, -2) / safe[:, None, :]) @ np.swapaxes(U, -1, -2)
    L_pinv = np.where(ok[:, None, None], L_pinv, 0.0)
    with np.errstate(divide="ignore", invalid="ignore"):
        cond = np.where(sv[:, -1] > 0, sv[:, 0] / sv[:, -1], np.inf)
    return L_pinv, ok, cond


def invariant_task(n_hat: np.ndarray, n_star: np.ndarray, e_inv: np.ndarray, interaction: str,
                   LI_star: np.ndarray, LI_star_pinv: np.ndarray, model: tuple | None,
                   return_condition: bool = False):
    """The ``invariant`` set's task (R, 6) before the gain, and rank ok (R,) (and, with
    ``return_condition``, the condition number (R,) of the translation model used).

    Rotation (decoupled): ``R_hat`` = :func:`rotation_from_normals` (n -> n*), the camera's
    orientation in the desired frame estimated from the normals alone, and ``w = theta u(R_hat)``
    (so ``-lambda`` of it turns the camera back along the geodesic).
    Translation from the rotation invariants ``e_inv = s_I - s_I*`` (R, P), with L_I (P x 3,
    :func:`interaction_matrix_invariant`): ``desired``: ``R_hat^T L_I*^+ e``
    (L_I* gives the velocity in the desired frame's axes; R_hat^T brings it to the camera's),
    ``current``: ``L_I^+ e`` at the measured normals with the model lines ``model = (u_c, n_c,
    h_c)`` moved to the current pose, ``mean``: ``(0.5 (L_I + L_I* R_hat))^+ e``.
    The task is the camera's (eye-in-hand: the command; eye-to-hand the controller turns it into
    the target's twist, :class:`catavs.pipeline.invariant.InvariantLaw`)."""
    R_hat = rotation_from_normals(n_hat, n_star)
    ok = np.ones(n_hat.shape[0], bool)
    if interaction == "desired":
        v = np.einsum("rji,rj->ri", R_hat, np.einsum("rij,rj->ri", LI_star_pinv, e_inv))
        cond = np.linalg.cond(LI_star_pinv) if return_condition else None
    else:
        u_c, n_c, h_c = model
        u_or = oriented_directions(n_hat, u_c, n_c, u_c)
        L_cur = interaction_matrix_invariant(n_hat, u_or, h_c)[..., :3]
        L_use = L_cur if interaction == "current" else 0.5 * (L_cur + LI_star @ R_hat)
        pinv, ok, cond = pinv_batch(L_use, rank=3)
        v = np.einsum("rij,rj->ri", pinv, e_inv)
    task = np.concatenate([v, so3_log(R_hat)], axis=1)
    return (task, ok, cond) if return_condition else (task, ok)


def hybrid_rows(n: np.ndarray, n_star: np.ndarray, L_cur: np.ndarray, L_mean: np.ndarray
                ) -> tuple[np.ndarray, np.ndarray]:
    """The ``hybrid`` model of the sphere set: per line, the mean model while the line's normal is
    within 90 degrees of the goal's, the current one past it.

    Why: a block of L_n built at n* sees only the error's component tangent at n*; past 90 degrees
    the chord ``n - n*`` is mostly radial there (at ``n = -n*`` all of it), so the mean model half
    blind to it pushes the camera along n*, which in the current geometry is towards or away from
    the line (the runs that start behind a line, docs/features.md). Past 90 degrees the line's rows
    are therefore L_n at the current normal with the error tangent there, ``-log_n(n*)``
    (:func:`sphere_error`); within, ``0.5 (L_n + L_n*)`` with the chord. The
    switch is at ``n . n* = 0`` (measured on 300 draws: thresholds at 60 and 120 degrees do worse).
    Eye-to-hand: the rows of eq. (21)'s ``-L cVb`` are those of L times cVb, so the selection is
    the same on the eye-to-hand matrices.

    Parameters: n, n_star (R, k, 3) the oriented measured and desired normals; L_cur, L_mean
    (R, 3k, 6) the current and mean models. Returns (L (R, 3k, 6), error (R, 3k)). Degenerate
    branches: ``n . n* = 0`` exactly counts as within; ``n = -n*``: ``-log_n(n*)`` is the chord
    ``n - n* = -2 n*`` (:func:`sphere_error`'s theta = pi branch).
    """
    R, k = n.shape[:2]
    past = np.repeat(np.einsum("rki,rki->rk", n, n_star) < 0.0, 3, axis=1)  # (R, 3k)
    e_mean = (n - n_star).reshape(R, 3 * k)
    e_cur = -sphere_error(n_star, n).reshape(R, 3 * k)
    return np.where(past[..., None], L_cur, L_mean), np.where(past, e_cur, e_mean)


@dataclass(frozen=True)
class FeatureSet:
    """A feature set: ``name``, ``dim`` features per line."""

    name: str
    dim: int

    def features(self, n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Features (k, dim) of oriented unit normals n (k, 3), and validity (k,).

        ``paper``: eq. (6), not valid (NaN) where ``n_z = 0``. ``sphere`` and ``invariant``: n
        itself, valid where finite (the invariant set's pair products are built from it by the
        controller, :func:`invariant_features`)."""
        n = np.asarray(n, dtype=float)
        if self.name == "paper":
            return features_from_normal(np.where(np.isfinite(n), n, [0.0, 0.0, 0.0]))
        valid = np.isfinite(n).all(axis=-1)
        return np.where(valid[..., None], n, np.nan), valid

    def interaction(self, f: np.ndarray, u: np.ndarray, h: np.ndarray) -> np.ndarray:
        """Per-line interaction matrices (k, dim, 6) at features f (k, dim) for (u, h) consistent
        with the features' normal (``paper``: the n_z > 0 one; ``sphere``: f itself)."""
        if self.name == "paper":
            return interaction_matrix(f, u, h)
        if self.name == "invariant":
            raise CatavsError("the invariant set has no per-line interaction matrix: its rows are per pair "
                              "(interaction_matrix_invariant) and its rotation is decoupled (invariant_task)")
        return interaction_matrix_sphere(f, u, h)


def feature_set(name: str) -> FeatureSet:
    """The :class:`FeatureSet` called ``name`` (one of :data:`FEATURE_SETS`)."""
    if name == "paper":
        return FeatureSet("paper", 2)
    if name in NORMAL_SETS:
        return FeatureSet(name, 3)
    raise ScenarioError(f"control.features: unknown feature set {name!r} (use one of {', '.join(FEATURE_SETS)})")


__all__ = ["FEATURE_SETS", "NORMAL_SETS", "RANK_TOL", "STUDY_FEATURE_SETS", "hybrid_rows", "invariant_task",
           "pinv_batch", "interaction_matrix_invariant", "invariant_features",
           "line_pairs", "rotation_from_normals", "FeatureSet", "feature_set", "interaction_matrix_sphere",
           "model_lines", "model_lines_sphere",
           "sphere_error",
           "orient_normals", "oriented_directions"]
