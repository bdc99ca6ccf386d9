"""The camera pose from the interpretation planes of k >= 3 known 3-D lines (pose from lines, PnL).

The current pose of the lines ``T_c_o`` (target in camera, (4, 4)) for the interaction models at
the current pose when no simulator gives it (a real robot): the measured unit normals ``n_c``
(k, 3) of the interpretation planes (camera frame, either sign), and the model lines in the
target frame as (u_o, m_o) -- unit direction and moment ``m_o = P_o x u_o`` (m), any point P_o.

Model (the Plücker transform, as :meth:`catavs.lines.PluckerLine.transformed`)::

    d_c = R u_o,     m_c = R m_o + t x d_c,     n_hat = m_c / |m_c|            (P1)

Residual (per line, 3 components, rank 2): ``r_i = n_i x n_hat_i``, ``|r_i| = sin`` of the angle
between the measured and the predicted interpretation planes (P2). Why this one rather than the
algebraic pair ``n . (R u) = 0``, ``n . (R P + t) = 0``: it is dimensionless and does not depend on
which point P of the line is used (the algebraic distance ``n . (R P + t)`` grows with |P| along
the line and mixes metres with radians), its minimum is the maximum-likelihood pose for isotropic
angular noise on n (the great-circle fit's noise is nearly isotropic), so a pose error of the order
of sigma_n (rad) times the scene's size follows; and it is blind to the sign of n (r flips with n,
|r|^2 does not), the sign the paper's features lose (n_z > 0) and the sphere set fixes only later.

Jacobian (left perturbation ``T <- se3_exp(xi) T``: xi = (v, w) a motion of the target expressed
in the camera frame; eq. (12)'s camera twist moves the lines by the opposite one)::

    d d_c = w x d_c,    d m_c = w x m_c + v x d_c                               (P3)
    d r_i = [n_i]x (I - n_hat n_hat^T) / |m_c| d m_c

Solver: Levenberg-Marquardt on SE(3) (Marquardt's diagonal scaling) from a start pose (the
previous estimate, or the desired pose); :func:`pose_from_normals_search` restarts from a fixed set
of rotations (translation by linear least squares on ``n . (R P + t) = 0``) when that fails.
There is no linear initialisation for k < 6 lines (the DLT of lines needs 2k >= 11 equations for
the 12 entries of [R | t]); the scenarios have 4. OpenCV has no PnL (only PnP: ``solvePnP*``), so
nothing to compare with there.

Degenerate configurations, each its own branch (:class:`NoPoseError`, a reason):
* fewer than 3 lines (2 constraints each, 6 unknowns);
* a measured normal that is zero or not finite (no interpretation plane measured);
* all model lines parallel (the rotation about and the translation along their direction free);
* a model line through the camera centre at an iterate (m_c = 0: no interpretation plane);
* rank < 6 at the solution (concurrent lines, lines meeting one line, ...: a pose direction free);
* no convergence within the iteration budget (:class:`PoseNotConverged`).

Ambiguity: a planar target (the square of eye-to-hand) and its point reflection through the camera
centre, the pose ``(R Rz(pi), -t)`` with z the target plane's normal, give the same planes for
every line (tested): the search keeps, among the starts that fit, the pose nearest its guess; a
tracker then follows the one it started on.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from catavs.errors import DegenerateConfigurationError
from catavs.geometry import cross3, pose, so3_exp
from catavs.lines import PluckerLine

__all__ = ["LinePose", "LinePoseTracker", "NoPoseError", "PoseNotConverged", "plane_residuals",
           "planar_twin", "pose_from_normals", "pose_from_normals_search", "search_rotations",
           "target_plane"]

#: |m_c| below this (m) at an iterate: the model line passes through the camera centre.
MIN_MOMENT_M = 1e-9
#: Relative singular value of the scaled Jacobian below which a pose direction is free.
RANK_TOL = 1e-7
#: A measured normal's norm below this: no interpretation plane was measured.
MIN_NORMAL_NORM = 1e-9
#: Two unit directions count as parallel when |u_i x u_j| is below this.
PARALLEL_TOL = 1e-9


class NoPoseError(DegenerateConfigurationError):
    """The lines do not give a pose (the message says why)."""


class PoseNotConverged(NoPoseError):
    """The solver did not converge within its iteration budget."""


@dataclass(frozen=True)
class LinePose:
    """A pose from lines: ``T_c_o`` (4, 4), the solver's iterations, the rms of sin(angle) between
    measured and predicted planes (rad, small angles), the smallest relative singular value of the
    scaled Jacobian at the solution (observability: 1 best, below RANK_TOL: no pose)."""

    T_c_o: np.ndarray
    iterations: int
    rms_rad: float
    sigma_rel: float


def _as_lines(n_c, u_o, m_o) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    n_c, u_o, m_o = (np.asarray(a, dtype=float) for a in (n_c, u_o, m_o))
    if n_c.ndim != 2 or n_c.shape[1] != 3 or u_o.shape != n_c.shape or m_o.shape != n_c.shape:
        raise ValueError(f"pose from lines: n_c {n_c.shape}, u_o {u_o.shape}, m_o {m_o.shape} must all be (k, 3)")
    k = n_c.shape[0]
    if k < 3:
        raise NoPoseError(f"{k} line(s): a pose from lines needs at least 3 (2 constraints each, 6 unknowns)")
    norm = np.linalg.norm(n_c, axis=1)
    bad = np.flatnonzero(~np.isfinite(norm) | (norm < MIN_NORMAL_NORM))
    if bad.size:
        raise NoPoseError(f"line {', '.join(map(str, bad))}: no measured interpretation plane (normal zero "
                          "or not finite)")
    u_o = u_o / np.linalg.norm(u_o, axis=1, keepdims=True)
    if np.max(np.linalg.norm(cross3(u_o[:, None, :], u_o[None, :, :]), axis=-1)) < PARALLEL_TOL:
        raise NoPoseError("all lines are parallel: the rotation about and the translation along their "
                          "direction are not fixed by their planes (rank 4 < 6)")
    return n_c / norm[:, None], u_o, m_o


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a x b for (k, 3) arrays (the hot path: a few microseconds, where np.cross costs tens)."""
    a0, a1, a2, b0, b1, b2 = a[:, 0], a[:, 1], a[:, 2], b[:, 0], b[:, 1], b[:, 2]
    return np.stack((a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0), axis=1)


def _skew(v: np.ndarray) -> np.ndarray:
    """[v]x (k, 3, 3) for v (k, 3)."""
    S = np.zeros((v.shape[0], 3, 3))
    S[:, 0, 1], S[:, 0, 2], S[:, 1, 2] = -v[:, 2], v[:, 1], -v[:, 0]
    S[:, 1, 0], S[:, 2, 0], S[:, 2, 1] = v[:, 2], -v[:, 1], v[:, 0]
    return S


def _residuals(n_c: np.ndarray, u_o: np.ndarray, m_o: np.ndarray, R: np.ndarray, t: np.ndarray,
               ) -> tuple[np.ndarray, np.ndarray, float]:
    """(r (k, 3), J (k, 3, 6), the lines' mean distance |m_c| m) at (R, t): :func:`plane_residuals`."""
    d = u_o @ R.T
    m = m_o @ R.T + _cross(np.broadcast_to(t, d.shape), d)
    mnorm = np.sqrt(np.sum(m * m, axis=1))
    if np.any(mnorm < MIN_MOMENT_M):
        through = np.flatnonzero(mnorm < MIN_MOMENT_M)
        raise NoPoseError(f"line {', '.join(map(str, through))} passes through the camera centre at the "
                          "estimate (m_c = 0): its interpretation plane is undefined")
    nh = m / mnorm[:, None]
    r = _cross(n_c, nh)
    P = (np.eye(3) - nh[:, :, None] * nh[:, None, :]) / mnorm[:, None, None]  # d n_hat / d m_c
    NP = _skew(n_c) @ P
    J = np.concatenate((NP @ _skew(-d), NP @ _skew(-m)), axis=2)  # d m_c / d (v, w) = (-[d]x, -[m]x)
    return r, J, float(np.mean(mnorm))


def plane_residuals(n_c: np.ndarray, u_o: np.ndarray, m_o: np.ndarray, T_c_o: np.ndarray,
                    ) -> tuple[np.ndarray, np.ndarray]:
    """Residuals and Jacobian of the pose from lines at ``T_c_o`` (eqs. P1-P3 of the module doc).

    Parameters: n_c (k, 3) unit measured normals (camera frame, either sign); u_o (k, 3) unit
    model directions and m_o (k, 3) moments (m) in the target frame; T_c_o (4, 4).
    Returns: r (k, 3) = n_i x n_hat_i (dimensionless), J (k, 3, 6) = d r / d xi for the left
    perturbation ``se3_exp(xi) @ T_c_o``, xi = (v m, w rad).
    Raises NoPoseError when a model line passes through the camera centre at ``T_c_o``.
    """
    T_c_o = np.asarray(T_c_o, dtype=float)
    r, J, _ = _residuals(np.asarray(n_c, float), np.asarray(u_o, float), np.asarray(m_o, float),
                         T_c_o[:3, :3], T_c_o[:3, 3])
    return r, J


def _rotation(w: np.ndarray) -> np.ndarray:
    """Rodrigues' exp([w]x) (3, 3) for one rotation vector (3,) (the solver's update)."""
    theta = float(np.sqrt(w @ w))
    W = np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])
    if theta < 1e-8:
        return np.eye(3) + W + 0.5 * (W @ W)
    return np.eye(3) + (np.sin(theta) / theta) * W + ((1.0 - np.cos(theta)) / theta**2) * (W @ W)


def pose_from_normals(n_c: np.ndarray, u_o: np.ndarray, m_o: np.ndarray, T_start: np.ndarray,
                      max_iterations: int = 100, xtol: float = 1e-8) -> LinePose:
    """The pose ``T_c_o`` minimising sum |n_i x n_hat_i|^2 (eq. P2), Levenberg-Marquardt on SE(3)
    from ``T_start`` (4, 4) (module doc: shapes, frames, degenerate branches).

    Step: x = -(A + lambda diag A)^-1 g on the scaled twist (v / L, w), L the lines' mean distance
    (so metres and radians weigh alike), applied as ``R <- exp(w) R``, ``t <- exp(w) t + v`` (a
    retraction of the left perturbation, exact to first order). Converged when a step's |x| is
    below ``xtol``; then the rank is checked. Raises NoPoseError (degenerate) or PoseNotConverged.
    Basin (exact normals, tests/test_pose_lines.py): starts within 30 deg and 30 % of the lines'
    distance reach the pose to 1e-9.
    """
    n_c, u_o, m_o = _as_lines(n_c, u_o, m_o)
    T_start = np.asarray(T_start, dtype=float)
    R, t = T_start[:3, :3].copy(), T_start[:3, 3].copy()
    r, J, L = _residuals(n_c, u_o, m_o, R, t)
    cost = float(np.sum(r * r))
    lam = 1e-6  # nearly Gauss-Newton: a tracked start is close; far ones raise it
    for it in range(1, max_iterations + 1):
        S = np.array([L, L, L, 1.0, 1.0, 1.0])  # xi = S * x, x dimensionless
        Js = J.reshape(-1, 6) * S
        A, g = Js.T @ Js, Js.T @ r.reshape(-1)
        D = np.diag(np.maximum(np.diag(A), 1e-12 * max(float(np.trace(A)), 1e-300)))
        for _ in range(40):
            try:
                x = -np.linalg.solve(A + lam * D, g)
            except np.linalg.LinAlgError:
                lam *= 10.0
                continue
            xi = S * x
            dR = _rotation(xi[3:])
            R_new, t_new = dR @ R, dR @ t + xi[:3]
            try:
                r_new, J_new, L_new = _residuals(n_c, u_o, m_o, R_new, t_new)
            except NoPoseError:
                if lam > 1e12:
                    raise
                lam *= 10.0  # the step crossed a line through the centre: shorter
                continue
            cost_new = float(np.sum(r_new * r_new))
            small = float(np.sqrt(x @ x)) < xtol
            if cost_new <= cost or small:
                break
            lam *= 10.0
        else:
            raise PoseNotConverged(f"pose from lines: no step lowers the residual (rms "
                                   f"{np.sqrt(cost / len(n_c)):.3g} rad after {it} iterations)")
        R, t, r, J, L, cost = R_new, t_new, r_new, J_new, L_new, cost_new
        lam = max(lam / 10.0, 1e-12)
        if small or cost == 0.0:
            return _solution(pose(R, t), r, J, L, it)
    raise PoseNotConverged(f"pose from lines: not converged in {max_iterations} iterations (rms "
                           f"{np.sqrt(cost / len(n_c)):.3g} rad)")


def _solution(T: np.ndarray, r: np.ndarray, J: np.ndarray, L: float, it: int) -> LinePose:
    """The converged pose, after the rank test (scaled Jacobian's relative smallest singular value)."""
    sv = np.linalg.svd(J.reshape(-1, 6) * np.array([L, L, L, 1.0, 1.0, 1.0]), compute_uv=False)
    rel = float(sv[-1] / sv[0]) if sv[0] > 0 else 0.0
    if rel < RANK_TOL:
        rank = int(np.sum(sv > RANK_TOL * sv[0]))
        raise NoPoseError(f"the lines' planes fix only {rank} of the pose's 6 degrees of freedom (concurrent, "
                          "parallel or otherwise special lines): no pose")
    return LinePose(T, it, float(np.sqrt(np.sum(r * r) / r.shape[0])), rel)


def search_rotations(count: int = 64) -> np.ndarray:
    """(count, 3, 3) fixed rotations spread over SO(3) (identity first; then a seeded uniform draw):
    the restarts of :func:`pose_from_normals_search`, the same on every run and every process."""
    q = np.random.default_rng(20080).normal(size=(count - 1, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    w, v = q[:, :1], q[:, 1:]
    angle = 2.0 * np.arccos(np.clip(np.abs(w[:, 0]), 0.0, 1.0))
    axis = v * np.sign(np.where(w == 0, 1.0, w)) / np.maximum(np.linalg.norm(v, axis=1, keepdims=True), 1e-300)
    return np.concatenate([np.eye(3)[None], so3_exp(axis * angle[:, None])])


def _translation_for(n_c: np.ndarray, u_o: np.ndarray, m_o: np.ndarray, R: np.ndarray) -> np.ndarray:
    """t (3,) by linear least squares on ``n_i . (R P_i + t) = 0`` (P_i = u_i x m_i, the point of
    line i nearest the target origin) for a given rotation R."""
    P = cross3(u_o, m_o)
    t, *_ = np.linalg.lstsq(n_c, -np.sum(n_c * (P @ R.T), axis=1), rcond=None)
    return t


def target_plane(u_o: np.ndarray, m_o: np.ndarray, tol_m: float = 1e-9) -> tuple[np.ndarray, float] | None:
    """The plane holding every model line, ``(z (3,), c_m)`` with ``z . p = c_m`` on it, or None when
    the lines are not coplanar (u_o (k, 3) unit, m_o (k, 3) m, target frame)."""
    P = cross3(u_o, m_o)  # the points nearest the target origin
    z = None
    for i in range(1, len(u_o)):
        c = cross3(u_o[0], u_o[i])
        if np.linalg.norm(c) < PARALLEL_TOL:
            c = cross3(u_o[0], P[i] - P[0])
        if np.linalg.norm(c) > 1e-9:
            z = c / np.linalg.norm(c)
            break
    if z is None:
        return None
    c_m = float(z @ P[0])
    if np.max(np.abs(u_o @ z)) > 1e-9 or np.max(np.abs(P @ z - c_m)) > tol_m:
        return None
    return z, c_m


def planar_twin(T_c_o: np.ndarray, z: np.ndarray, c_m: float) -> np.ndarray:
    """The pose giving the same interpretation planes as ``T_c_o`` (4, 4) for lines in the target
    plane ``z . p = c_m``: the point reflection through the camera centre composed with the
    reflection across that plane, ``R' = R (2 z z^T - I)``, ``t' = -t - 2 c_m R z``."""
    R, t = T_c_o[:3, :3], T_c_o[:3, 3]
    return pose(R @ (2.0 * np.outer(z, z) - np.eye(3)), -t - 2.0 * c_m * (R @ z))


def _distance(T_a: np.ndarray, T_b: np.ndarray) -> float:
    """|t_a - t_b| (m) + the rotation angle between them (rad): how far a solution is from a guess."""
    dR = T_a[:3, :3] @ T_b[:3, :3].T
    return float(np.linalg.norm(T_a[:3, 3] - T_b[:3, 3])) + float(
        np.arccos(np.clip((np.trace(dR) - 1.0) / 2.0, -1.0, 1.0)))


def pose_from_normals_search(n_c: np.ndarray, u_o: np.ndarray, m_o: np.ndarray, T_guess: np.ndarray,
                             accept_rms_rad: float = 0.02, count: int = 64) -> LinePose:
    """The pose from lines when the start is unknown or far: :func:`pose_from_normals` from
    ``T_guess``, then from :func:`search_rotations` (``R_k R_guess``, t by linear least squares on
    ``n . (R P + t) = 0``), tried in the order of their direction residual sum (n_i . R u_i)^2;
    the first solution with rms below ``accept_rms_rad`` is kept -- or, lines in one plane, the one
    of it and its :func:`planar_twin` nearer ``T_guess`` (translation m + rotation rad). Raises
    NoPoseError when none fits (the degenerate branches of :func:`pose_from_normals` at once)."""
    n_c, u_o, m_o = _as_lines(n_c, u_o, m_o)
    T_guess = np.asarray(T_guess, dtype=float)
    rotations = search_rotations(count)[1:] @ T_guess[:3, :3]
    direction_residual = np.sum(np.einsum("ki,rij,kj->rk", n_c, rotations, u_o) ** 2, axis=1)
    starts = [T_guess] + [pose(R, _translation_for(n_c, u_o, m_o, R))
                          for R in rotations[np.argsort(direction_residual, kind="stable")]]
    best, other_error = None, None
    for T0 in starts:
        try:
            p = pose_from_normals(n_c, u_o, m_o, T0, max_iterations=50)
        except PoseNotConverged:
            continue
        except NoPoseError as err:  # a line through the centre on the way, or rank: try the others
            other_error = err
            continue
        if best is None or p.rms_rad < best.rms_rad:
            best = p
        if p.rms_rad < accept_rms_rad:
            break
    else:
        if best is None and other_error is not None:
            raise other_error
        rms = "none converged" if best is None else f"best rms {best.rms_rad:.3g} rad >= {accept_rms_rad:g}"
        raise PoseNotConverged(f"pose from lines: no start of {len(starts)} fits the planes ({rms})")
    plane = target_plane(u_o, m_o)
    if plane is not None:
        twin = pose_from_normals(n_c, u_o, m_o, planar_twin(p.T_c_o, *plane))
        if _distance(twin.T_c_o, T_guess) < _distance(p.T_c_o, T_guess):
            return twin
    return p


class LinePoseTracker:
    """The pose of the lines along a run (``control.pose_source: lines``): each estimate starts
    from the previous one and is kept when it converges with an rms below ``track_rms_rad`` (the
    continuous branch; a calibration error leaves a systematic misfit of a few 0.01 rad, which
    must not stop a run); the first, and any that fails, comes from the search around ``T_guess``
    (4, 4: the desired pose the scenario gives, then the last estimate), whose fits must be below
    ``accept_rms_rad`` (a start that lands elsewhere misfits by tenths of a radian).
    ``lines_o``: the model lines in the target frame."""

    def __init__(self, lines_o: PluckerLine, T_guess: np.ndarray, accept_rms_rad: float = 0.02,
                 track_rms_rad: float = 0.1) -> None:
        self.u_o, self.m_o = lines_o.u, lines_o.moment
        self.T_guess = np.asarray(T_guess, dtype=float)
        self.accept_rms_rad, self.track_rms_rad = accept_rms_rad, track_rms_rad
        self.last: LinePose | None = None
        self.searches = 0  # how many estimates needed the search (the first one included)

    def estimate(self, n_c: np.ndarray) -> LinePose:
        """The pose for measured normals ``n_c`` (k, 3) (either sign). Raises NoPoseError."""
        if self.last is not None:
            try:
                p = pose_from_normals(n_c, self.u_o, self.m_o, self.last.T_c_o)
                if p.rms_rad < self.track_rms_rad:
                    self.last = p
                    return p
            except PoseNotConverged:
                pass
        self.searches += 1
        self.last = pose_from_normals_search(n_c, self.u_o, self.m_o,
                                             self.T_guess if self.last is None else self.last.T_c_o,
                                             self.accept_rms_rad)
        return self.last
