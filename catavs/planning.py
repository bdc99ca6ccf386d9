"""A planned reference in feature space from a pose path (beyond the paper).

After Mezouar & Chaumette, "Path planning for robust image-based control", IEEE T-RA 18(4), 2002:
instead of servoing on a constant s* from far away (where a model at the goal, or at the current
pose, says little about the path the camera will take), plan a path of camera poses from the
initial pose to the goal, project it into a reference s*(t) with the modelled 3-D lines, and servo
on ``e = s - s*(t)`` with a feedforward term, so that the error stays small along the whole run and
the interaction matrix is always used near where it was built. Here the path is the simplest one
(the paper's experiments plan in image space with potential fields; we do not):

* translation on the straight segment from the initial camera centre ``c0`` to the goal's (0),
  rotation on the geodesic from ``R0`` to I, both driven by one time law sigma(t) in [0, 1]:
  ``c(sigma) = (1 - sigma) c0``, ``R(sigma) = R0 exp(-sigma [theta u0]x)`` with
  ``theta u0 = log(R0)`` (:func:`pose_path`);
* the quintic (minimum-jerk) time law ``sigma = 10 tau^3 - 15 tau^4 + 6 tau^5``, ``tau = t / D``,
  whose peak rate is ``15 / (8 D)``; the duration D is chosen so that the planned twist stays
  below ``speed_fraction`` of the velocity limits (:func:`plan_duration_s`);
* each modelled line (direction u, moment m = h n in the goal frame, the Plücker pair of
  :func:`catavs.lines`) seen from the planned pose: ``m_c = R^T (m - c x u)``, ``u_c = R^T u``,
  ``n*(t) = m_c / |m_c|``, ``h*(t) = |m_c|`` (the moment transformation behind eq. (12)); its
  derivative is exactly eq. (12), ``dn*/dt = L_n(n*, u_c, h*) tau_d`` with ``tau_d`` the planned
  body twist (:func:`reference_normals`). The sign of n* is that of the moment, continuous along the
  path as long as it does not pass through the line (h* > 0: :func:`path_clearance_m`);
* the model's mismatch at the start (the modelled normals at the initial pose differ from the
  measured ones through the calibration and 3-D model errors) is blended out along the path, so
  that ``n_ref(0)`` is the first measurement and ``n_ref(D)`` the model's normal at the goal,
  built from the taught s* (so the reference ends exactly at s*). The sphere set: along the
  sphere's geodesic, ``n_ref = exp((1 - sigma) [r0]x) n*`` with r0 the shortest rotation taking
  n*(0) onto the measured normal as the run orients it (:func:`start_rotation`: any angle, the
  antipodal start included); the paper set (whose s does not see the normal's sign, so the
  measurement is oriented like the model's, within 90 degrees): the chord,
  ``n_ref = (n* + (1 - sigma) d) / |n* + (1 - sigma) d|``, ``d = n_measured(0) - n*(0)``
  (:func:`start_mismatch`). :func:`make_plan` and :func:`planned_reference` put it together for
  the study and for one run (:mod:`catavs.pipeline.planned`).

The control (:func:`catavs.study.simulate_runs`, ``interaction="planned"``; one run:
:class:`catavs.pipeline.planned.PlannedLaw`):
``tau = -lambda L^+ e + L^+ dn_ref/dt``, ``e = log_{n_ref}(n)`` (the sphere set's error,
:func:`catavs.feature_sets.sphere_error`), L the modelled lines' eq. (12) at the planned pose, so
that without mismatch ``L^+ dn*/dt`` is the planned twist itself; lambda is scaled by
:data:`FEEDBACK_GAIN_FACTOR` along the path (measured: a stiff feedback on a reference that the
true lines do not match pulls the camera off the path).

Frames: the goal (desired) camera frame is the world frame; poses ``T (.., 4, 4)`` are the camera
in it; twists are the camera's body twists (v m/s, w rad/s) in its own frame, as
:func:`catavs.geometry.se3_exp` integrates them.
"""

from __future__ import annotations

import numpy as np

from catavs.errors import ShapeError
from catavs.feature_sets import model_lines, model_lines_sphere, orient_normals, oriented_directions
from catavs.features import interaction_matrix_normal, stack_rows
from catavs.geometry import pose, so3_exp, so3_log
from catavs.lines import MIN_LINE_DISTANCE_M

#: Peak rate of the quintic time law, max d(sigma)/d(tau) = 15/8.
QUINTIC_PEAK_RATE = 15.0 / 8.0
#: Fraction of the velocity limits the planned twist may use at its peak (the rest is the feedback's).
#: Measured on the study's 300 default draws (seed 0, sphere set): 0.25 -> 85.7 % converged,
#: 0.5 -> 91.0 %, 0.8 -> 93.7 %, 1.0 -> 93.7 % (a slower path gives the model's drift more time).
DEFAULT_SPEED_FRACTION = 0.8
#: Below this displacement (m and rad together) the path has zero length: D = 0, the reference is s*.
ZERO_PATH_LENGTH = 1e-9
#: A planned path whose modelled line comes closer than this to the camera centre (m) is too close:
#: its reference normal turns as 1 / h* there (and is undefined at h* = 0).
MIN_PATH_CLEARANCE_M = 0.05
#: The study's feedback gain along a planned path (t < D), as a multiple of the scenario's; after
#: the path the scenario's gain. Measured on the 300 default draws (seed 0, sphere set, speed
#: fraction 0.8): 4 -> 88.7 % converged, 1 -> 93.7 %, 0.5 -> 95.7 %, 0.25 -> 96.0 %, 0 (the
#: feedforward alone: the planned twist open loop, exact in the study, which integrates the twist
#: without actuation error) -> 97.0 %. The reference is built from the modelled lines, which the
#: true normals do not match along the path (u, h and calibration errors), so a stiff feedback
#: pulls the camera off the path. 0 to 0.5 differ by 1-4 runs of 300 (the sampling noise); 0.5
#: keeps a servo on the features along the path (docs/features.md).
FEEDBACK_GAIN_FACTOR = 0.5
#: The study's detour: straight paths passing closer than this to a modelled line are bent around
#: it (:func:`detour_offsets`); 0 = no detour (the default: measured, a 0.3 m detour does not change
#: the converged fraction, docs/features.md).
DETOUR_MARGIN_M = 0.0


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def quintic_time_law(t_s: np.ndarray, duration_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The minimum-jerk time law: sigma (...,) in [0, 1] and d sigma / dt (...,) (1/s) at time t_s.

    ``tau = clip(t / D, 0, 1)``, ``sigma = 10 tau^3 - 15 tau^4 + 6 tau^5``,
    ``sigma' = 30 tau^2 (1 - tau)^2 / D``: zero rate and acceleration at both ends.
    Degenerate branch: ``D = 0`` (a zero-length path) gives sigma = 1 and a zero rate at every t.
    """
    t = np.asarray(t_s, dtype=float)
    D = np.asarray(duration_s, dtype=float)
    zero = D <= 0.0
    Ds = np.where(zero, 1.0, D)
    tau = np.clip(t / Ds, 0.0, 1.0)
    sigma = tau * tau * tau * (10.0 + tau * (-15.0 + 6.0 * tau))
    rate = 30.0 * tau * tau * (1.0 - tau) ** 2 / Ds
    return np.where(zero, 1.0, sigma), np.where(zero, 0.0, rate)


def plan_duration_s(T0: np.ndarray, max_linear_mps: float, max_angular_radps: float,
                    speed_fraction: float = DEFAULT_SPEED_FRACTION, offset_m: np.ndarray | None = None
                    ) -> np.ndarray:
    """Duration D (R,) s of the planned path from each initial camera pose T0 (R, 4, 4) (in the goal
    frame) to the goal: the smallest D whose quintic time law keeps the planned speed below
    ``speed_fraction`` of both limits, ``D = (15/8) max(|c0| / (f v_max), theta0 / (f w_max))``
    (the straight path's speed is ``sigma' |c0|``, its angular rate ``sigma' theta0``).
    With a detour ``offset_m`` w (R, 3) (:func:`pose_path`) the speed is at most
    ``sigma' (|c0| + 4 |w|)``, which replaces |c0|.
    Degenerate branch: a zero-length path (``|c0| + theta0 <= ZERO_PATH_LENGTH``) gets D = 0."""
    T0 = np.asarray(T0, dtype=float)
    if T0.ndim != 3 or T0.shape[1:] != (4, 4):
        raise ShapeError(f"T0 {T0.shape}: expected (R, 4, 4)")
    if not (max_linear_mps > 0 and max_angular_radps > 0 and 0 < speed_fraction <= 1):
        raise ValueError("the velocity limits must be > 0 and speed_fraction in (0, 1]")
    dist = np.linalg.norm(T0[:, :3, 3], axis=1)
    if offset_m is not None:
        dist = dist + 4.0 * np.linalg.norm(offset_m, axis=1)
    angle = np.linalg.norm(so3_log(T0[:, :3, :3]), axis=1)
    D = QUINTIC_PEAK_RATE * np.maximum(dist / (speed_fraction * max_linear_mps),
                                       angle / (speed_fraction * max_angular_radps))
    return np.where(dist + angle <= ZERO_PATH_LENGTH, 0.0, D)


def pose_path(T0: np.ndarray, sigma: np.ndarray, sigma_rate: np.ndarray, offset_m: np.ndarray | None = None
              ) -> tuple[np.ndarray, np.ndarray]:
    """Planned camera poses (R, 4, 4) in the goal frame at path parameters sigma (R,), and the
    planned body twists (R, 6) (v m/s, w rad/s, camera frame) for the rates sigma_rate (R,) 1/s.

    Straight translation and geodesic rotation: ``c = (1 - sigma) c0``,
    ``R = R0 exp(-sigma [r0]x)`` with ``r0 = log(R0)``. Body twist: ``v = R^T c' = -sigma' R^T c0``,
    ``w = (R^T R')^vee = -sigma' r0`` (r0 is the rotation's own axis, left unchanged by
    exp(-sigma [r0]x)). sigma = 0 gives T0, sigma >= 1 exactly the identity. With a detour
    ``offset_m`` w (R, 3) (goal frame, :func:`detour_offsets`) the centre bends around a line,
    ``c = (1 - sigma) c0 + 4 sigma (1 - sigma) w`` (w at mid-path, nothing at the ends), and
    ``v = sigma' R^T (4 (1 - 2 sigma) w - c0)``."""
    T0 = np.asarray(T0, dtype=float)
    sigma = np.asarray(sigma, dtype=float)
    sigma_rate = np.asarray(sigma_rate, dtype=float)
    if T0.ndim != 3 or T0.shape[1:] != (4, 4) or sigma.shape != T0.shape[:1] or sigma_rate.shape != sigma.shape:
        raise ShapeError(f"T0 {T0.shape}, sigma {sigma.shape}, sigma_rate {sigma_rate.shape}: expected "
                         "(R, 4, 4), (R,), (R,)")
    c0 = T0[:, :3, 3]
    r0 = so3_log(T0[:, :3, :3])
    Rs = T0[:, :3, :3] @ so3_exp(-sigma[:, None] * r0)
    end = sigma >= 1.0
    Rs = np.where(end[:, None, None], np.eye(3), Rs)  # exactly the goal at the end (no rounding)
    c = np.where(end[:, None], 0.0, (1.0 - sigma)[:, None] * c0)
    c_rate = -c0
    if offset_m is not None:
        c = c + (4.0 * sigma * (1.0 - sigma))[:, None] * offset_m
        c = np.where(end[:, None], 0.0, c)
        c_rate = c_rate + (4.0 * (1.0 - 2.0 * sigma))[:, None] * offset_m
    v = sigma_rate[:, None] * np.einsum("rji,rj->ri", Rs, c_rate)
    w = -sigma_rate[:, None] * r0
    return pose(Rs, c), np.concatenate([v, w], axis=1)


def lines_in_camera(T: np.ndarray, u_m: np.ndarray, m_m: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Modelled lines (directions u_m, moments m_m (R, k, 3), goal frame) seen from camera poses T
    (R, 4, 4): ``u_c = R^T u``, ``m_c = R^T (m - c x u)``; returns (n (R, k, 3) = m_c / |m_c|,
    u_c (R, k, 3), h (R, k) = |m_c| m). h = 0 (the centre on the line) gives n = 0."""
    Rm = T[:, :3, :3]
    c = T[:, None, :3, 3]
    u_c = np.einsum("rji,rkj->rki", Rm, u_m)
    m_c = np.einsum("rji,rkj->rki", Rm, m_m - np.cross(c, u_m))
    h = np.linalg.norm(m_c, axis=-1)
    return m_c / np.where(h > 0, h, 1.0)[..., None], u_c, h


def path_clearance_m(T0: np.ndarray, u_m: np.ndarray, m_m: np.ndarray) -> np.ndarray:
    """Smallest distance (R, k) m between each modelled line and the camera centre along the
    straight path ``c = (1 - sigma) c0``, sigma in [0, 1] (the rotation does not change it).

    ``|m - c x u| = |a + sigma b|`` with ``a = m - c0 x u``, ``b = c0 x u`` (affine in sigma), so the
    minimum is at ``sigma = clip(-a.b / |b|^2, 0, 1)``. Degenerate branch: a zero-length path
    (b = 0) gives the line's distance from the goal, |m|."""
    c0 = np.asarray(T0, dtype=float)[:, None, :3, 3]
    b = np.cross(c0, u_m)
    a = m_m - b
    bb = np.einsum("rki,rki->rk", b, b)
    s = np.where(bb > 0, np.clip(-np.einsum("rki,rki->rk", a, b) / np.where(bb > 0, bb, 1.0), 0.0, 1.0), 1.0)
    return np.linalg.norm(a + s[..., None] * b, axis=-1)


def reference_normals(T0: np.ndarray, u_m: np.ndarray, m_m: np.ndarray, t_s: float | np.ndarray,
                      duration_s: np.ndarray, mismatch: np.ndarray | None = None,
                      offset_m: np.ndarray | None = None, rotation: np.ndarray | None = None):
    """The planned reference at time t_s: normals n_ref (R, k, 3), their time derivatives (R, k, 3)
    (1/s), and the modelled lines at the planned pose (u_c (R, k, 3), h (R, k) m) with the planned
    body twist (R, 6).

    ``n*(t)`` are the modelled lines' normals seen from :func:`pose_path` at sigma(t)
    (:func:`quintic_time_law`), ``dn*/dt = L_n(n*, u_c, h) tau_d`` (eq. (12), exact for a rigid
    line). With ``mismatch`` d (R, k, 3) (the measured minus the modelled normal at t = 0), the
    reference is ``a / |a|``, ``a = n* + (1 - sigma) d``, and its derivative
    ``(I - n_ref n_ref^T) (dn*/dt - sigma' d) / |a|``. Degenerate branches: a line with
    ``n_measured(0) . n*(0) <= 0`` (the model's normal on the other side: no continuous blend
    between them) gets d = 0 (the caller passes it as such: :func:`start_mismatch`); h = 0 (the path
    through the line) gives n_ref = 0 and a zero derivative for that line (never divides by 0).

    With ``rotation`` r0 (R, k, 3) instead (the geodesic blend, :func:`start_rotation`: the rotation
    vector taking the model's normal at t = 0 onto the measured one), the reference is n* turned
    back by the remaining part of that rotation, ``n_ref = Q n*``, ``Q = exp((1 - sigma) [r0]x)``
    (unit by construction, defined for any start angle below and at 180 degrees), and
    ``dn_ref/dt = Q dn*/dt - sigma' r0 x n_ref`` (``dQ/dt = -sigma' [r0]x Q``). ``mismatch`` and
    ``rotation`` are exclusive."""
    T0 = np.asarray(T0, dtype=float)
    R = T0.shape[0]
    t = np.broadcast_to(np.asarray(t_s, dtype=float), (R,))
    sigma, rate = quintic_time_law(t, duration_s)
    T, twist = pose_path(T0, sigma, rate, offset_m)
    n, u_c, h = lines_in_camera(T, u_m, m_m)
    through = h <= 0
    L = interaction_matrix_normal(n, u_c, np.where(through, 1.0, h))  # (R, k, 3, 6)
    n_dot = np.einsum("rkij,rj->rki", L, twist)
    if mismatch is not None and rotation is not None:
        raise ValueError("reference_normals: pass the chord blend's mismatch or the geodesic blend's "
                         "rotation, not both")
    if rotation is not None:
        # (R, k, 3, 3); exactly I at sigma = 1
        Q = so3_exp((1.0 - sigma)[:, None, None] * np.asarray(rotation, dtype=float))
        n = np.einsum("rkij,rkj->rki", Q, n)
        n_dot = np.einsum("rkij,rkj->rki", Q, n_dot) - rate[:, None, None] * np.cross(rotation, n)
    if mismatch is not None:
        a = n + (1.0 - sigma)[:, None, None] * mismatch
        na = np.linalg.norm(a, axis=-1, keepdims=True)
        ok = (na > 1e-12) & (sigma < 1.0)[:, None, None]  # the end: the model's normal itself
        n_ref = np.where(ok, a / np.where(ok, na, 1.0), n)
        a_dot = n_dot - rate[:, None, None] * mismatch
        n_dot = np.where(ok, (a_dot - n_ref * np.sum(n_ref * a_dot, axis=-1, keepdims=True))
                         / np.where(ok, na, 1.0), n_dot)
        n = n_ref
    n = np.where(through[..., None], 0.0, n)
    n_dot = np.where(through[..., None], 0.0, n_dot)
    return n, n_dot, u_c, h, twist


def detour_offsets(T0: np.ndarray, u_m: np.ndarray, m_m: np.ndarray, margin_m: float) -> np.ndarray:
    """Detour offsets w (R, 3) m (goal frame, :func:`pose_path`) for the straight paths that pass
    closer than ``margin_m`` to a modelled line (:func:`path_clearance_m`), 0 for the others.

    For each such line, at the straight path's closest approach sigma* (point c*, distance
    ``cl < margin``): push the path away from the line, along ``p`` the unit vector from the line's
    nearest point to c*, by ``(margin - cl) / (4 sigma* (1 - sigma*))`` (the bump's height at sigma*),
    so that the bent path passes the line on the side it was already on, about ``margin`` away.
    Several near lines add their offsets. Degenerate branches: a path exactly through the line
    (cl = 0, p undefined) is pushed along ``u x c0`` (perpendicular to the line and to the path;
    along any perpendicular of u if c0 is parallel to u); a closest approach at an end of the path
    (``4 sigma* (1 - sigma*) < 0.1``: the camera starts or ends near the line, where a bump cannot
    move it) gets no offset for that line."""
    c0 = np.asarray(T0, dtype=float)[:, None, :3, 3]  # (R, 1, 3)
    b = np.cross(c0, u_m)
    a = m_m - b
    bb = np.einsum("rki,rki->rk", b, b)
    s = np.where(bb > 0, np.clip(-np.einsum("rki,rki->rk", a, b) / np.where(bb > 0, bb, 1.0), 0.0, 1.0), 1.0)
    c_star = (1.0 - s)[..., None] * c0  # (R, k, 3) the closest camera centre
    foot = np.cross(u_m, m_m) + np.einsum("rki,rki->rk", c_star, u_m)[..., None] * u_m  # nearest line point
    p = c_star - foot
    cl = np.linalg.norm(p, axis=-1)
    fallback = np.cross(u_m, np.broadcast_to(c0, u_m.shape))
    other = np.cross(u_m, np.where(np.abs(u_m[..., :1]) < 0.9, [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]))
    fallback = np.where(np.linalg.norm(fallback, axis=-1, keepdims=True) > 1e-12, fallback, other)
    p = np.where((cl > 1e-12)[..., None], p, fallback)
    p = p / np.linalg.norm(p, axis=-1, keepdims=True)
    bump = 4.0 * s * (1.0 - s)
    need = (cl < margin_m) & (bump >= 0.1)
    size = np.where(need, (margin_m - cl) / np.where(need, bump, 1.0), 0.0)
    return np.sum(size[..., None] * p, axis=1)


def start_mismatch(n_measured: np.ndarray, n_model: np.ndarray) -> np.ndarray:
    """The blend's start offsets d (R, k, 3) = n_measured - n_model (both oriented unit normals at
    the initial pose); 0 for a line whose two normals are 90 degrees or more apart (n . n* <= 0):
    the blend ``n* + (1 - sigma) d`` would pass through 0 there, so that line's reference starts at
    the model's normal and the feedback takes up the difference."""
    d = np.asarray(n_measured, dtype=float) - np.asarray(n_model, dtype=float)
    same_side = np.einsum("rki,rki->rk", n_measured, n_model) > 0
    return np.where(same_side[..., None], d, 0.0)


def make_plan(T0: np.ndarray, u_m: np.ndarray, m_m: np.ndarray, n_measured: np.ndarray, max_lin: float,
               max_ang: float, geodesic: bool = False) -> tuple:
    """The ``planned`` model's plan from the initial poses T0 (R, 4, 4) (the pose the ``current``
    and ``mean`` models take): the duration (:func:`plan_duration_s`) and the
    blend of the start mismatch between the measured normals (R, k, 3) and the modelled lines'
    (u_m, m_m, goal frame) at T0.

    ``geodesic`` (the ``sphere`` set): the measured normals are taken as the run orients them (the
    error is taken on them) and the reference starts exactly at them, turned onto the model's
    along the sphere's geodesic (:func:`start_rotation`), whatever the angle.
    Before (the chord blend for every set), the measurement was flipped towards the model's
    normal, so where that was more than 90 degrees from the true one (the camera between a true
    line and its modelled one: 44 of the 2000 default draws) the reference started antipodal to
    the measurement. Otherwise (``paper``, whose s = n_xy / n_z does not see the normal's sign):
    the measured normals oriented like the model's and the chord blend
    (:func:`start_mismatch`).
    Returns (T0, duration (R,) s, mismatch (R, k, 3) or None, clearance (R, k) m of the straight
    path, detour offsets (R, 3) m or None (:data:`DETOUR_MARGIN_M` = 0), start
    rotations (R, k, 3) rad or None)."""
    T0 = np.array(T0, dtype=float)
    n_model, u_model, _ = lines_in_camera(T0, u_m, m_m)
    w = None
    if DETOUR_MARGIN_M > 0:
        w = detour_offsets(T0, u_m, m_m, DETOUR_MARGIN_M)
    D = plan_duration_s(T0, max_lin, max_ang, DEFAULT_SPEED_FRACTION, w)
    if geodesic:
        return T0, D, None, path_clearance_m(T0, u_m, m_m), w, start_rotation(n_measured, n_model, u_model)
    n_measured = orient_normals(n_measured, n_model)
    return T0, D, start_mismatch(n_measured, n_model), path_clearance_m(T0, u_m, m_m), w, None


def planned_reference(plan: tuple, u_m: np.ndarray, m_m: np.ndarray, t_s: float, sphere: bool):
    """The ``planned`` model at time t_s: (s_ref (R, d k), ds_ref/dt (R, d k), L_hat (R, d k, 6),
    min |n_ref_z| over the lines (R,)) with
    L_hat the model lines' interaction matrix at the planned pose (eq. (12) for ``sphere``, eqs.
    (15)-(17) for ``paper``, d = 3 or 2). ``paper``: ``s = (n_x, n_y) / n_z`` of the reference
    normals, ``s' = (n_xy' n_z - n_xy n_z') / n_z^2``; a reference with |n_z| < 1e-9 (the path
    crosses the paper set's singularity) is held at that floor (finite); the caller loses the run
    (reason 7) as soon as the reference's |n_z| < :data:`catavs.study.LOST_NZ`."""
    T0, duration, mismatch, _, w, rotation = plan
    n, n_dot, u_c, h, _ = reference_normals(T0, u_m, m_m, t_s, duration, mismatch, w, rotation)
    R, k = n.shape[:2]
    hs = np.maximum(h, MIN_LINE_DISTANCE_M)
    if sphere:
        L = stack_rows(model_lines_sphere(n, u_c, hs, n, u_c))
        return n.reshape(R, 3 * k), n_dot.reshape(R, 3 * k), L, np.min(np.abs(n[..., 2]), axis=1)
    nz = n[..., 2:]
    nz = np.where(np.abs(nz) < 1e-9, np.where(nz < 0, -1e-9, 1e-9), nz)
    s_ref = n[..., :2] / nz
    s_dot = (n_dot[..., :2] * nz - n[..., :2] * n_dot[..., 2:]) / (nz * nz)
    u_or = oriented_directions(n, u_c, n, u_c)
    # u oriented like u_ref = +-u_or (the paper's consistent pair with the n_z > 0 normal of s_ref)
    L = stack_rows(model_lines(s_ref, u_or, hs, np.where(nz < 0, -u_or, u_or)))
    return s_ref.reshape(R, 2 * k), s_dot.reshape(R, 2 * k), L, np.min(np.abs(n[..., 2]), axis=1)


#: Below this |n* x n| the two start normals are parallel or antipodal (the geodesic's axis undefined).
PARALLEL_SINE = 1e-9


def start_rotation(n_measured: np.ndarray, n_model: np.ndarray, u_model: np.ndarray) -> np.ndarray:
    """The geodesic blend's start rotations r0 (R, k, 3) rad: per line the rotation vector of the
    shortest rotation taking the model's normal n*(0) onto the measured normal n(0) (both unit,
    (R, k, 3), the measured one oriented as the run's error takes it, NOT flipped towards the
    model), ``r0 = theta a``, ``a = n* x n / |n* x n|``, ``theta = atan2(|n* x n|, n* . n)`` in
    [0, pi]; :func:`reference_normals` turns n*(t) by ``(1 - sigma) r0``.

    Why not the chord blend ``n* + (1 - sigma) d`` (:func:`start_mismatch`): it needs the two
    normals within 90 degrees (else it passes through 0), so the measurement had to be flipped
    towards the model; where the camera starts between a true line and its modelled one (the
    model's normal more than 90 degrees from the true one) the reference then started antipodal
    to the measurement the error is taken on (issue #14's known flaw, 44 of the 2000 default
    draws). The geodesic exists for every angle.

    Degenerate branches: ``|n* x n| <= PARALLEL_SINE`` with ``n* . n > 0`` (the same normal):
    ``r0 = n* x n`` (the small-angle limit, 0 when equal); with ``n* . n < 0`` (antipodal: every
    half turn about an axis orthogonal to n* is a geodesic) the half turn about the model's line
    direction ``u_model`` (R, k, 3) at t = 0 made orthogonal to n* (so n_ref stays orthogonal to
    it), or about any axis orthogonal to n* if u is parallel to n*."""
    n = np.asarray(n_measured, dtype=float)
    ns = np.asarray(n_model, dtype=float)
    c = np.cross(ns, n)
    sin = np.linalg.norm(c, axis=-1)
    cos = np.einsum("rki,rki->rk", ns, n)
    theta = np.arctan2(sin, cos)
    parallel = sin <= PARALLEL_SINE
    r = c * (theta / np.where(parallel, 1.0, sin))[..., None]
    # antipodal: a half turn about u made orthogonal to n* (else about e_x or e_y made orthogonal)
    axis = np.asarray(u_model, dtype=float)
    axis = axis - np.einsum("rki,rki->rk", axis, ns)[..., None] * ns
    other = np.where(np.abs(ns[..., :1]) < 0.9, [1.0, 0.0, 0.0], [0.0, 1.0, 0.0])
    other = other - np.einsum("rki,rki->rk", other, ns)[..., None] * ns
    axis = np.where((np.linalg.norm(axis, axis=-1) > 1e-6)[..., None], axis, other)
    axis = axis / np.linalg.norm(axis, axis=-1, keepdims=True)
    r = np.where((parallel & (cos > 0))[..., None], c, r)
    return np.where((parallel & (cos <= 0))[..., None], np.pi * axis, r)


__all__ = ["DEFAULT_SPEED_FRACTION", "MIN_PATH_CLEARANCE_M", "PARALLEL_SINE", "QUINTIC_PEAK_RATE", "ZERO_PATH_LENGTH",
           "detour_offsets", "lines_in_camera", "make_plan", "path_clearance_m", "plan_duration_s",
           "planned_reference", "pose_path", "quintic_time_law", "reference_normals", "start_mismatch",
           "start_rotation"]
