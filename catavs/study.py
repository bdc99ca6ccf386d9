"""Beyond the paper: a batched convergence study of the 6-DOF task (eye-in-hand, free-flying camera).

Each run starts the camera at a random displacement from the desired pose and servoes with the
model ``L_hat`` taken at the desired pose (eqs. (18)-(20)), under random calibration and 3-D model
errors. All runs of a chunk are simulated together: every array has a leading run axis ``(R, ...)``
and the only Python loop is over time steps.

What is sampled, per run (uniformly, independently):

* the initial displacement: translation magnitude in ``[0, max_scale |t|]`` and rotation angle in
  ``[0, min(max_scale |theta u|, 180 deg)]`` with ``(t, theta u)`` the scenario's ``displacement``,
  directions and axes uniform on the sphere. As in :mod:`catavs.runner.arm`, the world frame is
  the desired camera frame and the initial camera pose is ``pose(so3_exp(theta u), t)``;
* a relative focal-length error ``df`` in ``[-focal_error, focal_error]`` applied to both
  generalised focal lengths, ``gamma_hat = gamma (1 + df)``;
* a principal-point error ``(du0, dv0)``, each in ``[-center_error_px, center_error_px]``;
* line-direction errors: every component of every u perturbed by ``U(-e_u, e_u)`` and
  renormalised (as :func:`catavs.runner.arm.perturb_directions`);
* a relative error on each line's distance, ``h_hat = h (1 + dh)``, ``dh`` in ``[-h_error, h_error]``
  (one per line).

Features are EXACT (no image noise) but read through the estimated calibration: the line's exact
pixel conic ``Omega_px = K^-T Omega(n) K^-1`` (true K and xi, :func:`catavs.lines.conic_pixels`) is
mapped back with ``K_hat`` and normalised as in eq. (5): ``B3 = A3 / A5``, ``B4 = A4 / A5`` of
``K_hat^T Omega_px K_hat`` (:func:`catavs.conics.features_from_pixel_conic`, batched here by
:func:`features_from_pixel_conics_batch`). s* is measured the same way at the desired pose (teach
by showing), and ``L_hat`` is built per run from s*, the perturbed u and h
(:func:`catavs.runner.arm.model_lines`). The scenario's own ``camera_estimate`` and
``line_direction_error`` are ignored: the study's errors replace them, measured from the truth.

Control: ``tau = -lambda L_hat^+ (s - s*)`` with the scenario's gain (constant, or the adaptive law
evaluated per run) and its velocity saturation (the whole twist scaled, as
:func:`catavs.control.ibvs.saturate_twist`); the camera is integrated exactly,
``T <- T se3_exp(dt tau)``. The scenario's robot (UR10 or free flyer) and ``control.interaction``
are ignored: the camera flies freely; the model is the one :func:`run_convergence_study`'s
``interaction`` names (``desired`` by default, ``current``, ``mean`` or, for the ``sphere`` set,
``hybrid``: :func:`hybrid_rows`; ``planned``, for ``paper`` and ``sphere``: a reference s*(t)
along a planned pose path with a feedforward term, :mod:`catavs.planning`), and the features those of
its ``feature_set`` (``paper`` by default, ``sphere``, or ``invariant``: :mod:`catavs.feature_sets`;
``invariant`` is the study's third set: translation from the rotation-invariant pair products
``n_i . n_j``, rotation decoupled, ``w = -lambda theta u(R_hat)`` with R_hat fitted to the normals,
:func:`_invariant_task`).

Only **eye-in-hand** scenarios are supported; an eye-to-hand scenario raises :class:`CatavsError`.

Outcome of a run after ``steps`` steps:

* ``converged``: final ``|s - s*| < 1e-4`` and final pose error < 1 cm and < 1 deg;
* ``lost``: a line became degenerate (``|n_z| < 1e-3``, or the line through the mirror centre),
  went behind the camera (no direction of the line inside the true camera's field of view
  ``cos(angle to +Z) > cam.cos_view_limit``; image bounds are not checked), its measured conic is
  degenerate through ``K_hat``: ``|A5| < 1e-3 |(A3, A4, A5)|`` (the same test as ``|n_z| < 1e-3``
  when ``K_hat = K``; with a principal-point error A5 also vanishes when the estimated principal
  point lies on the line's image), or the run's ``L_hat`` has rank < 6 (or its s* is degenerate),
  or (``paper``) a line's n_z changed sign between two steps — a step that jumps straight over
  n_z = 0 without landing within 1e-3 of it —, or the run diverged (|s - s*| above 100 x its
  initial value + 1, or the camera more than 10 m from the goal). ``sphere`` runs are not lost at
  n_z = 0 (the set is defined there). ``starts_across``: some line's n_z starts with the sign
  opposite to the goal's (a ``paper`` run must then cross the singularity to converge).
  A lost run is frozen (no more motion) at the pose where that was detected; its final feature
  error is the last valid one (NaN if lost at step 0);
* ``starts_behind_line`` (reported, not an outcome): the camera starts beyond some line as seen
  from the goal (:func:`starts_behind_line`), what bounds the ``sphere`` and ``invariant`` sets;
* ``local_minimum``: not lost, ``|s - s*|`` stalled (its relative change over the last 10 % of the
  steps is below 1e-3) and the camera sits (it moved less than 1 cm and 1 deg over those steps)
  while it is still more than 1 cm / 1 deg away from the desired pose (``s - s*`` in
  ker(L_hat^+), or ``s = s*`` at another pose);
* otherwise the run is still moving (``unfinished``; this includes runs whose feature error is
  flat while the camera keeps moving, e.g. under saturation).
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from catavs import planning
from catavs.camera import lift_normalized
from catavs.conics import features_from_pixel_conics
from catavs.control.gains import gain_from_spec
from catavs.errors import CatavsError, ScenarioError
from catavs.feature_sets import (
    RANK_TOL,  # noqa: F401 (re-exported: the study defined it before the move)
    STUDY_FEATURE_SETS,
    hybrid_rows,
    interaction_matrix_invariant,
    invariant_features,
    invariant_task,
    model_lines_sphere,
    oriented_directions,
    pinv_batch,
    sphere_error,
)
from catavs.features import stack_rows
from catavs.geometry import pose, pose_error, se3_exp, so3_exp
from catavs.lines import MIN_LINE_DISTANCE_M, conic_pixels
from catavs.planning import MIN_PATH_CLEARANCE_M
from catavs.runner.arm import build_lines, model_lines
from catavs.runner.robots import robot_of
from catavs.scenario import ArmScenario

#: Final feature error, translation (m) and rotation (deg) below which a run has converged.
CONVERGED_FEATURE_ERROR = 1e-4
CONVERGED_TRANSLATION_M = 0.01
CONVERGED_ROTATION_DEG = 1.0
#: A line with |n_z| below this is degenerate (lost run).
LOST_NZ = 1e-3
#: Fraction of the steps over which the stall of |s - s*| is measured, and the stall threshold.
STALL_WINDOW_FRACTION = 0.1
STALL_RELATIVE_CHANGE = 1e-3
#: Default number of runs simulated together.
DEFAULT_CHUNK = 2048

#: Why a run was lost (``StudyResult.lost_reason``; 0 = not lost).
LOST_REASONS = {
    1: "degenerate line (|n_z| < 1e-3 or through the mirror centre)",
    2: "line behind the camera (out of the field of view)",
    3: "degenerate measured conic (|A5| < 1e-3 |(A3, A4, A5)| through K_hat)",
    4: "L_hat has rank < 6 (at the desired pose, or the current/mean model at some step)",
    5: "a line's interpretation plane crossed the mirror axis between two steps (n_z changed sign)",
    6: "diverged (|s - s*| above 100 x its initial value + 1, or the camera more than 10 m away)",
    7: "planned (paper): the reference's interpretation plane reaches the mirror axis (|n_z| < 1e-3 along the path)",
}
#: The issue's categories of LOST_REASONS (``lost_fraction`` by reason in the summary). The study's
#: camera flies freely: no joint limits (always 0, reported for completeness).
LOST_CATEGORIES = {"degenerate": (1, 3, 4, 5, 7), "out_of_view": (2,), "joint_limit": (), "diverged": (6,)}
#: Points per line sampled on its half great circle for the ``sphere`` set's measured normal.
SPHERE_POINTS = 9
#: Diverged: the feature error above this multiple of its initial value (+1), or the camera this far (m).
DIVERGED_FACTOR = 100.0
DIVERGED_DISTANCE_M = 10.0

#: The factors the convergence fraction is binned against: attribute -> axis label.
FACTORS = {
    "initial_translation_m": "initial translation (m)",
    "initial_rotation_deg": "initial rotation (deg)",
    "focal_error": "relative focal error",
    "center_error_px": "principal-point error |dc| (px)",
    "direction_error_deg": "max line-direction error (deg)",
    "h_error": "max relative |h| error",
}

ProgressFn = Callable[[int, int, float], None]


# ---------------------------------------------------------------------------------- features
def features_from_pixel_conics_batch(
    Omega_px: np.ndarray, K_hat: np.ndarray, tol: float = 1e-12
) -> tuple[np.ndarray, np.ndarray]:
    """Batched :func:`catavs.conics.features_from_pixel_conic` (now
    :func:`catavs.conics.features_from_pixel_conics`; kept under this name).

    Parameters: Omega_px (R, k, 3, 3) pixel conics (any scale); K_hat (R, 3, 3) estimated
    intrinsics. ``On = K_hat^T Omega_px K_hat`` and ``s = (A3 / A5, A4 / A5)``.
    Returns: (s (R, k, 2), valid (R, k)); not valid (s NaN) where ``|A5| <= tol |On|``.
    """
    return features_from_pixel_conics(Omega_px, K_hat, tol)


def _features_through_mapping(n: np.ndarray, xi: float, M: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Column 2 of ``M^T Omega(n) M`` with ``M = K^-1 K_hat``: (A3, A4, A5) (R, k, 3).

    The same numbers as ``K_hat^T (K^-T Omega K^-1) K_hat`` (eq. (3) conic of
    :func:`catavs.lines.conic_normalized`) without the pixel round trip: with ``c = M e3``,
    ``Omega c = alpha q (q.c) - xi^2 n_z^2 (c_x, c_y, 0) + n_z (c_z q + (q.c) e3) + n_z^2 c_z e3``,
    ``q = (n_x, n_y, 0)``; then ``A = M^T (Omega c)``. Returns (A (R, k, 3), |A| (R, k)).
    """
    alpha = 1.0 - xi * xi
    c = M[:, None, :, 2]  # (R, 1, 3)
    nx, ny, nz = n[..., 0], n[..., 1], n[..., 2]
    qc = nx * c[..., 0] + ny * c[..., 1]
    nz2 = nz * nz
    a = alpha * qc + nz * c[..., 2]
    b = xi * xi * nz2
    w = np.empty(n.shape)
    w[..., 0] = a * nx - b * c[..., 0]
    w[..., 1] = a * ny - b * c[..., 1]
    w[..., 2] = nz * qc + nz2 * c[..., 2]
    A = w @ M  # (w M)_i = sum_j w_j M_ji = (M^T w)_i
    return A, np.sqrt(np.einsum("rki,rki->rk", A, A))


# ---------------------------------------------------------------------------------- result
@dataclass
class StudyResult:
    """Per-run arrays (leading axis R = samples) and the study's settings."""

    scenario: str
    settings: dict
    # sampled factors
    initial_translation_m: np.ndarray  # (R,)
    initial_rotation_deg: np.ndarray  # (R,)
    focal_error: np.ndarray  # (R,) relative, signed
    center_error_px_uv: np.ndarray  # (R, 2)
    direction_error_deg: np.ndarray  # (R,) largest angle between a true and an estimated u
    h_error_per_line: np.ndarray  # (R, k) relative, signed
    # what the runs used
    T_initial: np.ndarray  # (R, 4, 4) camera in the desired camera frame
    K_hat: np.ndarray  # (R, 3, 3)
    u_hat: np.ndarray  # (R, k, 3) estimated directions in the desired camera frame
    h_hat: np.ndarray  # (R, k) estimated distances (m)
    s_star: np.ndarray  # (R, 2k)
    condition_number: np.ndarray  # (R,) of L_hat
    # outcome
    T_final: np.ndarray  # (R, 4, 4)
    initial_feature_error: np.ndarray  # (R,)
    final_feature_error: np.ndarray  # (R,)
    final_task_error: np.ndarray  # (R,) |L_hat^+ (s - s*)|
    final_translation_error_m: np.ndarray  # (R,)
    final_rotation_error_deg: np.ndarray  # (R,)
    stall_relative_change: np.ndarray  # (R,) |change of |s - s*|| / |s - s*| over the stall window
    window_translation_m: np.ndarray  # (R,) camera motion over the stall window (m)
    window_rotation_deg: np.ndarray  # (R,) and (deg)
    converged: np.ndarray  # (R,) bool
    local_minimum: np.ndarray  # (R,) bool
    lost: np.ndarray  # (R,) bool
    lost_step: np.ndarray  # (R,) int, -1 if not lost
    lost_reason: np.ndarray  # (R,) int, key of LOST_REASONS, 0 if not lost
    starts_across: np.ndarray | None = None  # (R,) bool: some line's n_z starts with the sign opposite to n_z*
    starts_behind_line: np.ndarray | None = None  # (R,) bool: the camera starts beyond some line seen from the goal
    path_clearance_m: np.ndarray | None = None  # (R,) planned: smallest modelled line-path distance (m)
    feature_set: str = "paper"
    n_bins: int = 5
    extra: dict = field(default_factory=dict)

    @property
    def samples(self) -> int:
        return int(self.converged.size)

    @property
    def center_error_px(self) -> np.ndarray:
        """|(du0, dv0)| (R,) px."""
        return np.linalg.norm(self.center_error_px_uv, axis=1)

    @property
    def h_error(self) -> np.ndarray:
        """Largest |dh| over the lines (R,)."""
        return np.max(np.abs(self.h_error_per_line), axis=1)

    @property
    def unfinished(self) -> np.ndarray:
        return ~(self.converged | self.local_minimum | self.lost)

    def factor(self, name: str) -> np.ndarray:
        if name not in FACTORS:
            raise CatavsError(f"unknown factor {name!r} (use one of {', '.join(FACTORS)})")
        return np.asarray(getattr(self, name), dtype=float)

    def bins(self, name: str, n_bins: int | None = None) -> dict:
        """Outcome fractions of the runs binned by one factor (equal-width bins over its range).

        Returns {"edges" (B + 1,), "runs", "converged", "local_minimum", "lost" (B,) fractions,
        NaN for empty bins}. A factor that does not vary gives a single bin.
        """
        x = self.factor(name)
        nb = self.n_bins if n_bins is None else n_bins
        lo, hi = float(np.min(x)), float(np.max(x))
        if not hi > lo:
            edges = np.array([lo, hi])
        else:
            edges = np.linspace(lo, hi, nb + 1)
        idx = np.clip(np.searchsorted(edges, x, side="right") - 1, 0, edges.size - 2)
        B = edges.size - 1
        runs = np.bincount(idx, minlength=B)

        def frac(mask: np.ndarray) -> np.ndarray:
            c = np.bincount(idx, weights=mask.astype(float), minlength=B)
            with np.errstate(invalid="ignore", divide="ignore"):
                return np.where(runs > 0, c / np.maximum(runs, 1), np.nan)

        return {"edges": edges, "runs": runs, "converged": frac(self.converged),
                "local_minimum": frac(self.local_minimum), "lost": frac(self.lost)}

    def local_minima(self) -> list[dict]:
        """Every local minimum found: its run, final pose (in the desired frame) and errors."""
        from catavs.geometry import so3_log

        out = []
        for i in np.flatnonzero(self.local_minimum):
            T = self.T_final[i]
            out.append({
                "run": int(i),
                "translation_m": [float(v) for v in T[:3, 3]],
                "rotation_deg": [float(v) for v in np.degrees(so3_log(T[:3, :3]))],
                "translation_error_m": float(self.final_translation_error_m[i]),
                "rotation_error_deg": float(self.final_rotation_error_deg[i]),
                "feature_error": float(self.final_feature_error[i]),
                "task_error": float(self.final_task_error[i]),
            })
        return out

    def summary(self, max_local_minima: int = 10) -> dict:
        """A JSON-able summary: counts, fractions, the first local minima."""
        R = self.samples
        reasons = {LOST_REASONS[c]: int(np.count_nonzero(self.lost_reason == c)) for c in LOST_REASONS}
        ok = self.converged
        minima = self.local_minima()
        lost_fraction = {cat: float(np.count_nonzero(np.isin(self.lost_reason, codes)) / R) if codes else 0.0
                         for cat, codes in LOST_CATEGORIES.items()}
        across = self.starts_across if self.starts_across is not None else np.zeros(R, bool)
        behind = self.starts_behind_line if self.starts_behind_line is not None else np.zeros(R, bool)

        def among(mask: np.ndarray, outcome: np.ndarray) -> float:
            return float(np.count_nonzero(mask & outcome) / max(np.count_nonzero(mask), 1))
        return {
            "scenario": self.scenario,
            **self.settings,
            "feature_set": self.feature_set,
            "lost_fraction": lost_fraction,
            "local_minimum_fraction": float(np.count_nonzero(self.local_minimum) / R),
            "unfinished_fraction": float(np.count_nonzero(self.unfinished) / R),
            "starts_across_fraction": float(np.count_nonzero(across) / R),
            "converged_starting_across_fraction": float(np.count_nonzero(across & ok)
                                                        / max(np.count_nonzero(across), 1)),
            "starts_behind_line_fraction": float(np.count_nonzero(behind) / R),
            "converged_starting_behind_line_fraction": among(behind, ok),
            "converged_elsewhere_fraction": among(~behind, ok),
            **({} if self.path_clearance_m is None else {
                "planned_path_near_line_fraction": float(np.count_nonzero(near := self.path_clearance_m
                                                                          < MIN_PATH_CLEARANCE_M) / R),
                "converged_planned_path_near_line_fraction": among(near, ok),
                "median_planned_path_clearance_m": float(np.median(self.path_clearance_m))}),
            "converged": int(np.count_nonzero(ok)),
            "local_minima": int(np.count_nonzero(self.local_minimum)),
            "lost": int(np.count_nonzero(self.lost)),
            "unfinished": int(np.count_nonzero(self.unfinished)),
            "converged_fraction": float(np.count_nonzero(ok) / R),
            "lost_reasons": {k: v for k, v in reasons.items() if v},
            "median_final_feature_error": float(np.nanmedian(self.final_feature_error))
            if np.isfinite(self.final_feature_error).any() else float("nan"),
            "first_local_minima": minima[:max_local_minima],
        }


# ---------------------------------------------------------------------------------- simulation
def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _check(scenario) -> ArmScenario:
    if robot_of(scenario) != "arm":
        raise CatavsError(
            f"the convergence study needs an arm scenario (kind: arm), got {type(scenario).__name__}"
        )
    if scenario.configuration != "eye-in-hand":
        raise CatavsError(
            f"{scenario.name}: the convergence study supports eye-in-hand scenarios only "
            f"(got {scenario.configuration}); eye-to-hand is not implemented"
        )
    return scenario


def _gain_fn(spec) -> Callable[[np.ndarray], np.ndarray]:
    """The scenario's gain (:func:`catavs.control.gains.gain_from_spec`) evaluated per run on the
    max |task| (R,) -> (R,) (:meth:`~catavs.control.gains.AdaptiveGain.values`)."""
    return gain_from_spec(spec).values


def _models(s_star_k: np.ndarray, u_hat: np.ndarray, h_hat: np.ndarray, u_ref: np.ndarray):
    """Per-run L_hat^+ (R, 6, 2k), rank ok (R,), condition number (R,)."""
    return _pinv(stack_rows(model_lines(s_star_k, u_hat, h_hat, u_ref)))  # (R, 2k, 6)


_pinv = pinv_batch  # moved to catavs.feature_sets (shared with catavs.pipeline.invariant)
_invariant_task = invariant_task  # moved likewise


#: The interaction models of the batched study (``hybrid``: the sphere set's, :func:`hybrid_rows`).
STUDY_INTERACTIONS = ("desired", "current", "mean", "hybrid", "planned")


def _paper_normals(s: np.ndarray, R: int, k: int) -> np.ndarray:
    """The unit normals (R, k, 3) behind measured paper features s (R, 2k): (B3, B4, 1) normalised
    (the n_z > 0 one; the planner orients them)."""
    return _unit(np.concatenate([s.reshape(R, k, 2), np.ones((R, k, 1))], axis=-1))


#: The plan and the reference at time t (moved to :mod:`catavs.planning`, shared with
#: :mod:`catavs.pipeline.planned`; kept under these names).
_make_plan = planning.make_plan
_planned_reference = planning.planned_reference


def simulate_runs(
    scenario: ArmScenario,
    T_initial: np.ndarray,
    K_hat: np.ndarray,
    u_hat: np.ndarray,
    h_hat: np.ndarray,
    steps: int,
    progress: Callable[[int, float], None] | None = None,
    feature_set: str = "paper",
    interaction: str = "desired",
) -> dict:
    """Simulate R runs together (eye-in-hand, exact features through K_hat, L_hat at the desired pose).

    ``feature_set``: ``paper`` (s = (B3, B4) from the pixel conic read through K_hat) or ``sphere``
    (the unit normal fitted to :data:`SPHERE_POINTS` points of each line's half great circle seen
    by the true camera, lifted through K_hat, :func:`sphere_normals_batch`; L_n of eq. (12)).
    ``interaction``: ``desired`` (L_hat at the desired pose, pseudo-inverted once), ``current``
    (at the current measured features, with the model lines (u_hat, h_hat, in the desired frame)
    moved by the true current pose, as :class:`catavs.pipeline.arm.ArmController` does) or
    ``mean`` (``0.5 (L + L*)``); the current and mean models are pseudo-inverted every step.
    Sphere error: ``log_{n*}(n)`` with the desired model, ``-log_n(n*)`` with the current one
    (each tangent where its model lives, :func:`catavs.feature_sets.sphere_error`), the chord
    ``n - n*`` with the mean. ``hybrid`` (sphere only): per line, the mean model and the chord
    while the line's normal is within 90 degrees of the goal's, the current model and
    ``-log_n(n*)`` past it (:func:`hybrid_rows`). ``planned`` (paper and sphere): at step 0 a pose
    path from the initial pose (the pose the ``current`` and ``mean`` models take, at that step
    only) to the goal is planned and projected into reference normals n*(t) by the modelled lines
    (u_hat, h_hat, the goal normals the taught s*), the start mismatch with the first measurement
    blended out (sphere: along the geodesic from the measured normal, paper: the chord;
    :mod:`catavs.planning`, :func:`_make_plan`); every step
    ``tau = -lambda L^+ e + L^+ ds*/dt`` with ``e = log_{s*(t)}(n)`` (sphere) or ``s - s*(t)``
    (paper), L the model lines' matrix at the planned pose (:func:`_planned_reference`) and
    lambda the scenario's gain times :data:`catavs.planning.FEEDBACK_GAIN_FACTOR` while t < D;
    past the path's end s*(t) = s*, L the desired model and lambda the scenario's. Optional
    detour around near lines: :data:`catavs.planning.DETOUR_MARGIN_M` (0, off, by default).

    Parameters: T_initial (R, 4, 4) initial camera poses in the desired camera frame; K_hat (R, 3, 3);
    u_hat (R, k, 3) estimated line directions and h_hat (R, k) estimated distances (m), both in the
    desired camera frame; steps. ``progress(step, value)`` is called every step (value: median
    |s - s*| of the active runs, refreshed every 10 steps).
    Returns a dict of per-run arrays (see :class:`StudyResult` for their meaning): T_final,
    T_window (the pose at the start of the stall window), s_star,
    condition_number, initial/final feature error, final task error, stall_relative_change,
    lost_step, lost_reason.
    """
    scenario = _check(scenario)
    cam = scenario.camera.build()
    xi, K = cam.xi, cam.K
    cos_limit = cam.cos_view_limit
    check_behind = cos_limit > -1.0 + 1e-12
    lines_o = build_lines(scenario)
    k = len(lines_o)
    T = np.array(T_initial, dtype=float)
    K_hat = np.asarray(K_hat, dtype=float)
    R = T.shape[0]
    if T.shape != (R, 4, 4) or K_hat.shape != (R, 3, 3) or np.shape(u_hat) != (R, k, 3) \
            or np.shape(h_hat) != (R, k):
        raise CatavsError(f"simulate_runs: T {T.shape}, K_hat {K_hat.shape}, u_hat {np.shape(u_hat)}, "
                          f"h_hat {np.shape(h_hat)} do not agree with {R} runs of {k} lines")

    # --- desired pose (camera = world): s*, the per-run model
    canon = lines_o.canonical()
    Omega_px_star = np.broadcast_to(conic_pixels(canon.n, xi, K), (R, k, 3, 3))
    s_star_k, valid_star = features_from_pixel_conics_batch(Omega_px_star, K_hat, tol=LOST_NZ)
    if not np.all(np.abs(canon.n[:, 2]) > LOST_NZ):
        raise ScenarioError(f"{scenario.name}: a line is degenerate (|n_z| < {LOST_NZ}) at the desired pose")
    M = np.linalg.inv(K) @ K_hat  # (R, 3, 3): normalised(true) <- normalised(estimated)
    invariant = feature_set == "invariant"
    sphere = feature_set in ("sphere", "invariant")  # both measure the unit normals
    if sphere:
        M_inv = np.linalg.inv(M)
        n_ref0 = np.broadcast_to(canon.n, (R, k, 3))
        n_star_hat, valid_star = sphere_normals_batch(n_ref0, np.broadcast_to(canon.u, (R, k, 3)), M_inv, xi,
                                                      cos_limit, n_ref0)
        n_star_hat = np.where(valid_star[..., None], n_star_hat, n_ref0)
        L_pinv, model_ok, cond = _pinv(stack_rows(model_lines_sphere(
            n_star_hat, u_hat, h_hat, canon.n, canon.u)))
        s_star = n_star_hat.reshape(R, 3 * k)
        if invariant:
            LI_star = interaction_matrix_invariant(
                n_star_hat, oriented_directions(n_star_hat, u_hat, canon.n, canon.u), h_hat)[..., :3]
            LI_star_pinv, model_ok, cond = _pinv(LI_star, rank=3)
            sI_star = invariant_features(n_star_hat)
    elif feature_set == "paper":
        L_pinv, model_ok, cond = _models(np.where(valid_star[..., None], s_star_k, 0.0), u_hat, h_hat,
                                         canon.u)
        s_star = np.where(valid_star[..., None], s_star_k, 0.0).reshape(R, 2 * k)
    else:
        raise CatavsError(f"unknown feature set {feature_set!r} (use one of {', '.join(STUDY_FEATURE_SETS)})")
    dim = 3 if sphere else 2
    P = k * (k - 1) // 2 if invariant else 0
    if interaction not in STUDY_INTERACTIONS:
        raise CatavsError(f"interaction {interaction!r}: the batched study implements {', '.join(STUDY_INTERACTIONS)}")
    if interaction == "hybrid" and feature_set != "sphere":
        raise CatavsError(f"interaction 'hybrid' is the sphere set's (got feature set {feature_set!r})")
    planned = interaction == "planned"
    if planned and invariant:
        raise CatavsError("interaction 'planned' is implemented for the paper and sphere sets (got 'invariant')")
    L_star_full = None
    if interaction != "desired":
        # the model lines in the desired frame: moment h_hat n*, direction u_hat made orthogonal
        n0 = n_star_hat if sphere else np.broadcast_to(canon.n, (R, k, 3))
        u_m = oriented_directions(n0, u_hat, np.broadcast_to(canon.n, (R, k, 3)), np.broadcast_to(canon.u, (R, k, 3)))
        if planned and not sphere:  # the reference must end at the taught s*: the model's goal normal from it
            n0 = _unit(np.concatenate([s_star.reshape(R, k, 2), np.ones((R, k, 1))], axis=-1))
            u_m = oriented_directions(n0, u_hat, np.broadcast_to(canon.n, (R, k, 3)),
                                      np.broadcast_to(canon.u, (R, k, 3)))
        m_m = h_hat[..., None] * n0
        if sphere:
            L_star_full = stack_rows(model_lines_sphere(n_star_hat, u_hat, h_hat, canon.n, canon.u))
        else:
            L_star_full = stack_rows(model_lines(np.where(valid_star[..., None], s_star_k, 0.0), u_hat, h_hat,
                                                 canon.u))

    # --- precomputation
    W = np.concatenate([canon.h[:, None] * canon.n, canon.u], axis=0)  # (2k, 3): moments, directions
    gain = _gain_fn(scenario.control.gain)
    max_lin = float(scenario.control.max_linear_mps)
    max_ang = float(scenario.control.max_angular_radps)
    dt = float(scenario.control.dt_s)
    lost_step = np.full(R, -1, dtype=int)
    lost_reason = np.zeros(R, dtype=np.int8)
    lost_reason[~(model_ok & valid_star.all(axis=1))] = 4
    lost_reason[~valid_star.all(axis=1)] = 3
    lost_step[lost_reason > 0] = 0
    active = lost_reason == 0
    err_hist = np.full((R, steps + 1), np.nan)
    e = np.zeros((R, P + dim * k))
    nz_prev = None
    n_hat_prev = None
    starts_across = np.zeros(R, bool)
    value = float("nan")
    i90 = max(steps - max(1, int(round(STALL_WINDOW_FRACTION * steps))), 0)
    T_window = T.copy()
    plan = None  # planned: :func:`_make_plan`'s (T0, duration, mismatch, clearance, detour), made at step 0

    for step in range(steps + 1):
        if step == i90:
            T_window = T.copy()
        # lines in the camera frame: m_c = R^T (m - t x u), u_c = R^T u
        Rm = T[:, :3, :3]
        X = W @ Rm  # (R, 2k, 3), row j: R^T W_j
        tc = T[:, None, :3, 3] @ Rm  # (R, 1, 3): R^T t
        mR, uc = X[:, :k], X[:, k:]
        tx, ty, tz = tc[..., 0], tc[..., 1], tc[..., 2]
        m_c = np.empty(mR.shape)
        m_c[..., 0] = mR[..., 0] - (ty * uc[..., 2] - tz * uc[..., 1])
        m_c[..., 1] = mR[..., 1] - (tz * uc[..., 0] - tx * uc[..., 2])
        m_c[..., 2] = mR[..., 2] - (tx * uc[..., 1] - ty * uc[..., 0])
        hh = np.einsum("rki,rki->rk", m_c, m_c)
        with np.errstate(invalid="ignore", divide="ignore"):
            h = np.sqrt(hh)
            n = m_c / np.where(hh > 0, h, 1.0)[..., None]
            bad = np.where((h < MIN_LINE_DISTANCE_M) | (np.abs(n[..., 2]) < LOST_NZ), 1, 0)
            if check_behind:
                pz = uc[..., 0] * n[..., 1] - uc[..., 1] * n[..., 0]
                uz = np.abs(uc[..., 2])
                top = np.where(pz > 0, np.sqrt(pz * pz + uz * uz), uz)
                bad = np.where((bad == 0) & (top <= cos_limit + 1e-12), 2, bad)
            if step == 0:
                starts_across = np.any(n[..., 2] < 0, axis=1)  # n_z* > 0 (canonical at the goal)
            if sphere:
                n_hat, seen = sphere_normals_batch(n, uc, M_inv, xi, cos_limit,
                                                   n if n_hat_prev is None else n_hat_prev)
                bad = np.where((bad == 1) & (h >= MIN_LINE_DISTANCE_M), 0, bad)  # n_z = 0 is fine here
                bad = np.where((bad == 0) & ~seen, 2, bad)
                n_hat = np.where(seen[..., None], n_hat, 0.0)
                n_hat_prev = np.where(seen[..., None], n_hat, n if n_hat_prev is None else n_hat_prev)
            else:
                A, normA = _features_through_mapping(n, xi, M)
                a5 = A[..., 2]
                bad = np.where((bad == 0) & ~(np.abs(a5) > LOST_NZ * normA), 3, bad)
                if nz_prev is not None:  # a step that jumps over n_z = 0
                    bad = np.where((bad == 0) & (n[..., 2] * nz_prev < 0), 5, bad)
                nz_prev = n[..., 2]
            run_bad = np.max(bad, axis=1)
            newly = active & (run_bad > 0)
            if newly.any():
                lost_step[newly] = step
                lost_reason[newly] = run_bad[newly]
                active &= ~newly
            if sphere:
                s = n_hat.reshape(R, 3 * k)
            else:
                safe = np.where(np.abs(a5) > 0, a5, 1.0)
                s = (A[..., :2] / safe[..., None]).reshape(R, 2 * k)
        if planned:
            if step == 0:
                plan = _make_plan(T, u_m, m_m, n_hat if sphere else _paper_normals(s, R, k), max_lin, max_ang,
                                  geodesic=sphere)
            ref = _planned_reference(plan, u_m, m_m, step * dt, sphere)
            ref = (np.where((step * dt >= plan[1])[:, None], s_star, ref[0]),) + ref[1:]  # the end: s* exactly
            if not sphere:  # the paper set's reference is undefined where its plane reaches the axis
                at_axis = active & (ref[3] < LOST_NZ)
                lost_step[at_axis] = step
                lost_reason[at_axis] = 7
                active &= ~at_axis
            if sphere:
                e[:] = sphere_error(n_hat, ref[0].reshape(R, k, 3)).reshape(R, 3 * k)
            else:
                np.subtract(s, ref[0], out=e)
        elif invariant:
            e[:, :P] = invariant_features(n_hat) - sI_star
            e[:, P:] = sphere_error(n_hat, s_star.reshape(R, k, 3)).reshape(R, 3 * k)
        elif sphere:
            e[:] = sphere_error(n_hat, s_star.reshape(R, k, 3)).reshape(R, 3 * k)
        else:
            np.subtract(s, s_star, out=e)
        e[~active] = 0.0
        err = np.sqrt(np.einsum("ri,ri->r", e, e))
        if step == 0:
            err0 = err.copy()
        far = np.sqrt(np.einsum("ri,ri->r", T[:, :3, 3], T[:, :3, 3])) > DIVERGED_DISTANCE_M
        diverged = active & ((err > DIVERGED_FACTOR * (err0 + 1.0)) | far | ~np.isfinite(err))
        if diverged.any():
            lost_step[diverged] = step
            lost_reason[diverged] = 6
            active &= ~diverged
            e[~active] = 0.0
            err = np.where(active, err, 0.0)
        err_hist[:, step] = np.where(active, err, np.nan)
        if step == steps:
            break
        model_now = None
        if interaction not in ("desired", "planned"):
            Rm_ = T[:, :3, :3]
            tt = T[:, None, :3, 3]
            u_c = np.einsum("rji,rkj->rki", Rm_, u_m)
            m_c_model = np.einsum("rji,rkj->rki", Rm_, m_m - np.cross(tt, u_m))
            h_c = np.linalg.norm(m_c_model, axis=-1)
            n_c = m_c_model / np.maximum(h_c, 1e-300)[..., None]
            model_now = (u_c, n_c, h_c)
        if planned:
            L_pinv, ok_now, _ = _pinv(ref[2])
            e[~active] = 0.0
            _lose_rank(active & ~ok_now, step, lost_step, lost_reason, active, e)
        if interaction not in ("desired", "planned") and not invariant:
            if sphere:
                L_cur = stack_rows(model_lines_sphere(np.where(active[:, None, None], n_hat, n_c), u_c, h_c,
                                                      n_c, u_c))
            else:
                s_cur = np.where(active[:, None], s, s_star).reshape(R, k, 2)
                L_cur = stack_rows(model_lines(s_cur, u_c, h_c, np.where(n_c[..., 2:] < 0, -u_c, u_c)))
            L_use = L_cur if interaction == "current" else 0.5 * (L_cur + L_star_full)
            if interaction == "hybrid":
                L_use, e[:] = hybrid_rows(n_hat, s_star.reshape(R, k, 3), L_cur, L_use)
            L_pinv, ok_now, _ = _pinv(L_use)
            if sphere and interaction == "current":
                e[:] = -sphere_error(s_star.reshape(R, k, 3), n_hat).reshape(R, 3 * k)
            elif sphere and interaction == "mean":
                e[:] = (n_hat.reshape(R, 3 * k) - s_star)
            e[~active] = 0.0
            _lose_rank(active & ~ok_now, step, lost_step, lost_reason, active, e)
        if invariant:
            task, ok_now = _invariant_task(np.where(active[:, None, None], n_hat, s_star.reshape(R, k, 3)),
                                           s_star.reshape(R, k, 3), e[:, :P], interaction, LI_star,
                                           LI_star_pinv, model_now)
            _lose_rank(active & ~ok_now, step, lost_step, lost_reason, active, e)
            task[~active] = 0.0
        else:
            task = np.einsum("rij,rj->ri", L_pinv, e)
        lam = gain(np.max(np.abs(task), axis=1))
        if planned:  # along the path (t < D) the feedback gain scaled by FEEDBACK_GAIN_FACTOR
            lam = lam * np.where(step * dt < plan[1], planning.FEEDBACK_GAIN_FACTOR, 1.0)
        twist = task * (-lam)[:, None]
        if planned:  # the feedforward: ds*/dt = L tau  ->  + L^+ ds*/dt
            twist += np.where(active[:, None], np.einsum("rij,rj->ri", L_pinv, ref[1]), 0.0)
        nv = np.sqrt(np.einsum("ri,ri->r", twist[:, :3], twist[:, :3]))
        nw = np.sqrt(np.einsum("ri,ri->r", twist[:, 3:], twist[:, 3:]))
        with np.errstate(invalid="ignore", divide="ignore"):
            scale = np.minimum(1.0, np.minimum(np.where(nv > max_lin, max_lin / nv, 1.0),
                                               np.where(nw > max_ang, max_ang / nw, 1.0)))
        twist *= (scale * dt)[:, None]
        T = T @ se3_exp(twist)
        if progress is not None:
            if step % 10 == 0:
                value = float(np.median(err[active])) if active.any() else float("nan")
            progress(step + 1, value)

    # --- outcome
    if invariant:
        task = _invariant_task(np.where(active[:, None, None], n_hat, s_star.reshape(R, k, 3)),
                               s_star.reshape(R, k, 3), e[:, :P], "desired", LI_star, LI_star_pinv, None)[0]
        task[~active] = 0.0
    else:
        task = np.einsum("rij,rj->ri", L_pinv, e)
    final_task = np.sqrt(np.einsum("ri,ri->r", task, task))
    final_err = err_hist[:, steps].copy()
    was_lost = lost_reason > 0
    prev = np.clip(lost_step - 1, 0, steps)
    last_valid = np.where(lost_step > 0, err_hist[np.arange(R), prev], np.nan)
    final_err = np.where(was_lost, last_valid, final_err)
    final_task = np.where(was_lost, np.nan, final_task)
    e90, eN = err_hist[:, i90], err_hist[:, steps]
    with np.errstate(invalid="ignore", divide="ignore"):
        stall = np.where(e90 > 0, np.abs(e90 - eN) / e90, 0.0)
    return {
        "T_final": T,
        "T_window": T_window,
        "s_star": s_star,
        "condition_number": cond,
        "initial_feature_error": err_hist[:, 0],
        "final_feature_error": final_err,
        "final_task_error": final_task,
        "stall_relative_change": np.where(was_lost, np.nan, stall),
        "lost_step": lost_step,
        "lost_reason": lost_reason.astype(int),
        "starts_across": starts_across,
        **({"path_clearance_m": plan[3].min(axis=1)} if planned else {}),
    }


def sphere_normals_batch(n: np.ndarray, u: np.ndarray, M_inv: np.ndarray, xi: float, cos_limit: float,
                         n_ref: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Measured unit normals of R x k lines for the ``sphere`` set, through the estimated intrinsics.

    Parameters: n, u (R, k, 3) the true oriented normals and directions in the camera frame;
    M_inv (R, 3, 3) = ``K_hat^-1 K`` (normalised(estimated) <- normalised(true)); xi; cos_limit the
    field of view (points with ``Z > cos_limit`` on the sphere are seen); n_ref (R, k, 3) the
    orientation reference (the previous step's normals). :data:`SPHERE_POINTS` directions
    ``cos(phi) (u x n) + sin(phi) u`` (phi evenly in (-90, 90) deg) are projected with the true
    camera, mapped through M_inv, lifted with xi (:meth:`catavs.camera.CentralCamera.lift`'s
    formula, :func:`catavs.camera.lift_normalized`) and the plane through the centre fitted
    (smallest eigenvector of ``sum X X^T`` over
    the seen points). Exact (n itself) when ``K_hat = K``. Returns (n_hat (R, k, 3) oriented like
    n_ref, seen (R, k): at least 3 points seen).
    """
    phi = np.linspace(-np.pi / 2, np.pi / 2, SPHERE_POINTS + 2)[1:-1]
    p_hat = np.cross(u, n)
    X = np.cos(phi)[:, None] * p_hat[..., None, :] + np.sin(phi)[:, None] * u[..., None, :]  # (R, k, M, 3)
    vis = X[..., 2] > cos_limit + 1e-12
    with np.errstate(invalid="ignore", divide="ignore"):
        den = np.where(vis, X[..., 2] + xi, 1.0)
        mx, my = X[..., 0] / den, X[..., 1] / den
        mh = (np.einsum("rij,rkmj->rkmi", M_inv[..., :2], np.stack([mx, my], axis=-1))
              + M_inv[:, None, None, :, 2])
        Xh, ok = lift_normalized(mh[..., :2] / mh[..., 2:], xi)
        ok &= vis
    Xh = np.where(ok[..., None], Xh, 0.0)
    S = np.einsum("rkmi,rkmj->rkij", Xh, Xh)
    seen = np.count_nonzero(ok, axis=-1) >= 3
    S = np.where(seen[..., None, None], S, np.eye(3))
    nh = np.linalg.eigh(S)[1][..., 0]
    nh = np.where(np.sum(nh * n_ref, axis=-1, keepdims=True) < 0, -nh, nh)
    return nh, seen


def _sample(scenario: ArmScenario, samples: int, rng: np.random.Generator, max_scale: float,
            focal_error: float, center_error_px: float, direction_error: float, h_error: float) -> dict:
    """Draw every run's factors at once (so results do not depend on the chunk size)."""
    R = samples
    lines_o = build_lines(scenario).canonical()
    k = len(lines_o)
    t_max = max_scale * float(np.linalg.norm(scenario.displacement.translation_m))
    r_max = min(max_scale * float(np.linalg.norm(np.radians(scenario.displacement.rotation_deg))), np.pi)
    t_mag = rng.uniform(0.0, t_max, R)
    t_dir = _unit(rng.normal(size=(R, 3)))
    angle = rng.uniform(0.0, r_max, R)
    axis = _unit(rng.normal(size=(R, 3)))
    df = rng.uniform(-focal_error, focal_error, R)
    dc = rng.uniform(-center_error_px, center_error_px, (R, 2))
    du = rng.uniform(-direction_error, direction_error, (R, k, 3))
    dh = rng.uniform(-h_error, h_error, (R, k))

    T0 = pose(so3_exp(angle[:, None] * axis), t_mag[:, None] * t_dir)
    K = scenario.camera.build().K
    K_hat = np.broadcast_to(K, (R, 3, 3)).copy()
    K_hat[:, 0, 0] *= 1.0 + df
    K_hat[:, 1, 1] *= 1.0 + df
    K_hat[:, 0, 2] += dc[:, 0]
    K_hat[:, 1, 2] += dc[:, 1]
    up = lines_o.u[None] + du
    norm_up = np.linalg.norm(up, axis=-1, keepdims=True)
    if np.any(norm_up < 1e-9):
        raise CatavsError("direction_error: a perturbed line direction is zero (use an error < 1)")
    u_hat = up / norm_up
    cosang = np.clip(np.abs(np.einsum("rki,ki->rk", u_hat, lines_o.u)), 0.0, 1.0)
    return {
        "initial_translation_m": t_mag,
        "initial_rotation_deg": np.degrees(angle),
        "focal_error": df,
        "center_error_px_uv": dc,
        "direction_error_deg": np.degrees(np.max(np.arccos(cosang), axis=1)),
        "h_error_per_line": dh,
        "T_initial": T0,
        "K_hat": K_hat,
        "u_hat": u_hat,
        "h_hat": lines_o.h[None] * (1.0 + dh),
    }


def run_convergence_study(
    scenario: ArmScenario,
    samples: int = 1000,
    seed: int = 0,
    max_scale: float = 2.0,
    focal_error: float = 0.2,
    center_error_px: float = 20.0,
    direction_error: float = 0.2,
    h_error: float = 0.3,
    steps: int = 1500,
    progress: ProgressFn | None = None,
    chunk: int | None = None,
    workers: int = 1,
    feature_set: str = "paper",
    interaction: str = "desired",
) -> StudyResult:
    """Run ``samples`` random runs of an eye-in-hand scenario, ``chunk`` runs at a time, with the
    feature set ``feature_set`` (``paper`` or ``sphere``, :mod:`catavs.feature_sets`); the same
    ``seed`` draws the same runs for every set.

    See the module docstring for what is sampled and how outcomes are classified. Every factor is
    drawn up front from ``np.random.default_rng(seed)``, so the results do not depend on ``chunk``
    (default :data:`DEFAULT_CHUNK`). ``progress(done, total, value)`` counts steps over all chunks
    (value: median |s - s*| of the current chunk). ``workers > 1`` simulates that many chunks at
    once in threads (numpy releases the GIL in its loops; same results). Raises :class:`CatavsError` for an eye-to-hand
    scenario or invalid settings.
    """
    scenario = _check(scenario)
    if samples < 1 or steps < 1:
        raise CatavsError(f"samples and steps must be >= 1 (got {samples}, {steps})")
    settings = (max_scale, focal_error, center_error_px, direction_error, h_error)
    if not all(np.isfinite(v) for v in settings):
        raise CatavsError("max_scale and the error amplitudes must be finite numbers")
    if max_scale < 0 or focal_error < 0 or center_error_px < 0 or direction_error < 0 or h_error < 0:
        raise CatavsError("max_scale and the error amplitudes must be >= 0")
    if focal_error >= 1 or h_error >= 1:
        raise CatavsError(f"focal_error and h_error are relative and must be < 1 "
                          f"(got {focal_error}, {h_error})")
    chunk = DEFAULT_CHUNK if chunk is None else int(chunk)
    if chunk < 1:
        raise CatavsError(f"chunk must be >= 1 (got {chunk})")
    rng = np.random.default_rng(seed)
    drawn = _sample(scenario, samples, rng, max_scale, focal_error, center_error_px, direction_error,
                    h_error)
    if workers < 1:
        raise CatavsError(f"workers must be >= 1 (got {workers})")
    if feature_set not in STUDY_FEATURE_SETS:
        raise CatavsError(f"unknown feature set {feature_set!r} (use one of {', '.join(STUDY_FEATURE_SETS)})")
    starts = list(range(0, samples, chunk))
    total = len(starts) * steps
    lock = threading.Lock()
    done = [0]

    def cb(step: int, value: float) -> None:
        with lock:
            done[0] += 1
            progress(done[0], total, value)

    def one(a: int) -> dict:
        b = min(a + chunk, samples)
        return simulate_runs(scenario, drawn["T_initial"][a:b], drawn["K_hat"][a:b], drawn["u_hat"][a:b],
                             drawn["h_hat"][a:b], steps, cb if progress is not None else None, feature_set,
                             interaction)

    if workers == 1 or len(starts) == 1:
        parts = [one(a) for a in starts]
    else:
        with ThreadPoolExecutor(max_workers=min(workers, len(starts))) as pool:
            parts = list(pool.map(one, starts))
    out = {key: np.concatenate([p[key] for p in parts]) for key in parts[0]}

    T_final = out["T_final"]
    te, re = pose_error(T_final, np.broadcast_to(np.eye(4), T_final.shape))
    lost = out["lost_reason"] > 0
    at_goal = (te < CONVERGED_TRANSLATION_M) & (re < CONVERGED_ROTATION_DEG)
    converged = ~lost & at_goal & (out["final_feature_error"] < CONVERGED_FEATURE_ERROR)
    wt, wr = pose_error(out["T_window"], T_final)
    sits = (wt < CONVERGED_TRANSLATION_M) & (wr < CONVERGED_ROTATION_DEG)
    stalled = out["stall_relative_change"] < STALL_RELATIVE_CHANGE
    local_minimum = ~lost & ~at_goal & stalled & sits
    settings = {
        "samples": int(samples), "seed": int(seed), "steps": int(steps),
        "dt_s": float(scenario.control.dt_s), "max_scale": float(max_scale),
        "focal_error": float(focal_error), "center_error_px": float(center_error_px),
        "direction_error": float(direction_error), "h_error": float(h_error), "chunk": chunk, "workers": int(workers),
        "gain": scenario.control.gain.kind, "model": interaction, "configuration": "eye-in-hand",
        **({"plan_speed_fraction": planning.DEFAULT_SPEED_FRACTION,
            "plan_feedback_gain_factor": planning.FEEDBACK_GAIN_FACTOR,
            "plan_detour_margin_m": planning.DETOUR_MARGIN_M} if interaction == "planned" else {}),
    }
    return StudyResult(
        scenario=scenario.name, settings=settings,
        initial_translation_m=drawn["initial_translation_m"],
        initial_rotation_deg=drawn["initial_rotation_deg"], focal_error=drawn["focal_error"],
        center_error_px_uv=drawn["center_error_px_uv"], direction_error_deg=drawn["direction_error_deg"],
        h_error_per_line=drawn["h_error_per_line"], T_initial=drawn["T_initial"], K_hat=drawn["K_hat"],
        u_hat=drawn["u_hat"], h_hat=drawn["h_hat"], s_star=out["s_star"],
        condition_number=out["condition_number"], T_final=T_final,
        initial_feature_error=out["initial_feature_error"],
        final_feature_error=out["final_feature_error"], final_task_error=out["final_task_error"],
        final_translation_error_m=te, final_rotation_error_deg=re,
        stall_relative_change=out["stall_relative_change"], window_translation_m=wt,
        window_rotation_deg=wr, converged=converged,
        local_minimum=local_minimum, lost=lost, lost_step=out["lost_step"],
        lost_reason=out["lost_reason"], starts_across=out["starts_across"], feature_set=feature_set,
        starts_behind_line=starts_behind_line(scenario, drawn["T_initial"]),
        path_clearance_m=out.get("path_clearance_m"),
    )


def starts_behind_line(scenario: ArmScenario, T_initial: np.ndarray) -> np.ndarray:
    """(R,) bool: the initial camera centre c lies beyond some line as seen from the goal,
    ``c . (u x n*) > h*`` for a line of the desired pose (n*, u, h*), i.e. ``m(c) . n* < 0`` with
    ``m(c) = (P - c) x u`` its moment seen from c: that line's interpretation plane has turned by
    more than 90 degrees from the goal's, whatever the camera's rotation, and the camera must go
    around the line (a straight path passes it within the plane through the line). Measured: this
    is what bounds the ``sphere`` and ``invariant`` sets (see docs/features.md)."""
    lines_o = build_lines(scenario).canonical()
    c = np.asarray(T_initial, dtype=float)[:, :3, 3]
    return np.any(c @ np.cross(lines_o.u, lines_o.n).T > lines_o.h, axis=1)


# ---------------------------------------------------------------------------------- reporting
def study_table(result: StudyResult) -> list[dict]:
    """One row per (factor, bin): {"factor", "from", "to", "runs", "converged", "local minima",
    "lost"} (fractions in [0, 1], NaN for an empty bin)."""
    rows = []
    for name in FACTORS:
        b = result.bins(name)
        for j in range(b["runs"].size):
            rows.append({
                "factor": name,
                "from": float(b["edges"][j]),
                "to": float(b["edges"][j + 1]),
                "runs": int(b["runs"][j]),
                "converged": float(b["converged"][j]),
                "local minima": float(b["local_minimum"][j]),
                "lost": float(b["lost"][j]),
            })
    return rows



def _lose_rank(newly: np.ndarray, step: int, lost_step: np.ndarray, lost_reason: np.ndarray,
               active: np.ndarray, e: np.ndarray) -> None:
    """Runs ``newly`` (R,) whose interaction matrix lost rank at ``step``: marked lost (reason 4),
    deactivated, their error zeroed (all arrays updated in place)."""
    if newly.any():
        lost_step[newly] = step
        lost_reason[newly] = 4
        active &= ~newly
        e[~active] = 0.0

def write_study_plot(result: StudyResult, path: str | Path) -> Path:
    """One panel per factor: fraction of runs converged (bars) against the factor's bins, with the
    local-minimum and lost fractions as markers. Writes a PNG; returns its path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(FACTORS)
    cols = 3
    rows = (len(names) + cols - 1) // cols
    fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 3.4 * rows), squeeze=False)
    for ax, name in zip(axes.ravel(), names, strict=False):
        b = result.bins(name)
        edges = b["edges"]
        width = np.diff(edges)
        width = np.where(width > 0, width, max(abs(edges[0]) * 0.1, 1e-3))
        centres = edges[:-1] + 0.5 * np.diff(edges)
        conv = np.nan_to_num(b["converged"])
        ax.bar(centres, conv, width=0.9 * width, color="tab:green", alpha=0.7, label="converged")
        ax.plot(centres, b["local_minimum"], "v", color="tab:orange", label="local minimum")
        ax.plot(centres, b["lost"], "x", color="tab:red", label="lost")
        for x, y, nrun in zip(centres, conv, b["runs"], strict=True):
            ax.annotate(str(int(nrun)), (x, min(y, 0.95)), ha="center", va="bottom", fontsize=7)
        _fraction_axis(ax, name)
    for ax in axes.ravel()[len(names):]:
        ax.set_visible(False)
    return _save_plot(fig, axes, f"convergence study: {result.scenario} ({result.samples} runs, "
                      f"{result.settings['steps']} steps)", path)


def _fraction_axis(ax, name: str) -> None:
    """A study plot's axis: a fraction of runs against the factor ``name``."""
    ax.set_ylim(0.0, 1.05)
    ax.set_xlabel(FACTORS[name])
    ax.set_ylabel("fraction of runs")
    ax.grid(alpha=0.3)


def _save_plot(fig, axes, title: str, path: str | Path) -> Path:
    """The legend on the first axis, the title, the PNG written at ``path`` (returned)."""
    import matplotlib.pyplot as plt

    axes[0, 0].legend(fontsize=7, loc="lower left")
    fig.suptitle(title)
    fig.tight_layout()
    out = Path(path)
    fig.savefig(out, dpi=100)
    plt.close(fig)
    return out


def write_comparison_plot(results: dict, path: str | Path) -> Path:
    """Feature sets side by side (``results``: set name -> :class:`StudyResult` of the same draws):
    converged fraction against the initial rotation and the initial translation, one line per
    set. Writes a PNG; returns its path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8), squeeze=False)
    for ax, name in zip(axes[0], ("initial_rotation_deg", "initial_translation_m"), strict=True):
        for fs, result in results.items():
            b = result.bins(name, n_bins=8)
            centres = b["edges"][:-1] + 0.5 * np.diff(b["edges"])
            ax.plot(centres, b["converged"], "o-", label=f"{fs}: converged")
            ax.plot(centres, b["lost"], "x--", alpha=0.6, label=f"{fs}: lost")
        _fraction_axis(ax, name)
    first = next(iter(results.values()))
    return _save_plot(fig, axes, f"convergence study: {first.scenario} ({first.samples} runs, "
                      f"{first.settings['steps']} steps, seed {first.settings['seed']})", path)


__all__ = [
    "LOST_CATEGORIES",
    "write_comparison_plot",
    "FACTORS",
    "LOST_REASONS",
    "StudyResult",
    "features_from_pixel_conics_batch",
    "run_convergence_study",
    "simulate_runs",
    "starts_behind_line",
    "study_table",
    "write_study_plot",
]
