"""Sampling line images and fitting conics to image points (the paper's Section III-B-1).

* :func:`sample_line_image`: points of a line's image every ``step_px`` pixels of arc length,
  restricted to what the camera sees (field of view, image bounds), with the conic's unit normals.
  Only the half great circle of real line points is sampled (its ends are the vanishing points).
* :func:`fit_conic`: algebraic least-squares fit of a general conic (5 degrees of freedom) with
  Hartley normalisation of the points, the paper's "the obtained points are fitted to get the
  coefficients of the conic curve".
* :func:`features_from_pixel_conic`: the conic in normalised coordinates with the *estimated*
  intrinsics, then the normalisation of eq. (5): ``B3 = A3 / A5``, ``B4 = A4 / A5``.
"""

from __future__ import annotations

import numpy as np

from catavs.camera import CentralCamera
from catavs.errors import ShapeError
from catavs.lines import PluckerLine, conic_to_normalized

#: Dense samples on the half great circle before arc-length resampling.
DENSE_SAMPLES = 1500
#: Fewer points than this cannot define a conic robustly.
MIN_FIT_POINTS = 8


def sample_line_image(
    line_c: PluckerLine, camera: CentralCamera, step_px: float = 10.0
) -> tuple[np.ndarray, np.ndarray]:
    """Sample the image of one line every ``step_px`` pixels of arc length.

    Parameters: line_c, a single line in the mirror frame; camera, the true camera; step_px.
    Returns: (points_px (M, 2), normals (M, 2) unit conic normals); M may be 0 if the line is
    not seen. Disjoint visible pieces are each resampled from their own start.
    """
    if line_c.n.ndim != 1:
        raise ShapeError("sample_line_image takes a single line")
    p_hat = np.cross(line_c.u, line_c.n)  # direction of the closest point
    phi = np.linspace(-np.pi / 2, np.pi / 2, DENSE_SAMPLES + 2)[1:-1]
    dirs = np.cos(phi)[:, None] * p_hat + np.sin(phi)[:, None] * line_c.u
    uv, visible = camera.project(dirs)
    seen = visible & camera.in_image(uv)
    if seen.sum() < 2:
        return np.zeros((0, 2)), np.zeros((0, 2))
    # contiguous runs of seen samples
    idx = np.flatnonzero(seen)
    breaks = np.flatnonzero(np.diff(idx) > 1)
    runs = np.split(idx, breaks + 1)
    points, normals = [], []
    for run in runs:
        if run.size < 2:
            continue
        pts = uv[run]
        seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
        arc = np.concatenate([[0.0], np.cumsum(seg)])
        if arc[-1] < step_px:
            continue
        targets = np.arange(0.0, arc[-1], step_px)
        # interpolate the angle along the great circle by arc length, then project: exact points
        phi_t = np.interp(targets, arc, phi[run])
        p_t, n_t = _project_with_normals(phi_t, p_hat, line_c.u, camera, float(phi[1] - phi[0]))
        points.append(p_t)
        normals.append(n_t)
    if not points:
        return np.zeros((0, 2)), np.zeros((0, 2))
    return np.concatenate(points), np.concatenate(normals)


def _project_with_normals(
    phi: np.ndarray, p_hat: np.ndarray, u: np.ndarray, camera: CentralCamera, dphi: float
) -> tuple[np.ndarray, np.ndarray]:
    """Image points at angles phi on the half great circle and unit normals of the image curve,
    from its tangent (central difference in phi): defined for every xi, straight images included."""
    def at(a: np.ndarray) -> np.ndarray:
        return camera.project(np.cos(a)[:, None] * p_hat + np.sin(a)[:, None] * u)[0]

    pts = at(phi)
    h = 0.25 * dphi
    tangent = at(phi + h) - at(phi - h)
    normal = np.stack([-tangent[:, 1], tangent[:, 0]], axis=1)
    return pts, normal / np.linalg.norm(normal, axis=1, keepdims=True)


def conic_normals(Omega_px: np.ndarray, points_px: np.ndarray) -> np.ndarray:
    """Unit normals (M, 2) of the conic ``Omega_px`` (3, 3) at points (M, 2): its gradient."""
    ph = np.concatenate([points_px, np.ones((points_px.shape[0], 1))], axis=1)
    g = (ph @ Omega_px)[:, :2]
    return g / np.linalg.norm(g, axis=1, keepdims=True)


def fit_conic(points_px: np.ndarray, weights: np.ndarray | None = None) -> np.ndarray:
    """Algebraic least-squares conic through points (M, 2), M >= 5.

    Minimises ``sum w_i (c . [x^2, y^2, 2xy, 2x, 2y, 1])^2`` with ``|c| = 1`` on Hartley-normalised
    points (centroid at 0, mean distance sqrt 2), then maps back to pixels.
    Returns: Omega_px (3, 3), Frobenius-normalised with A5 >= 0.
    """
    points_px = np.asarray(points_px, dtype=float)
    if points_px.ndim != 2 or points_px.shape[1] != 2 or points_px.shape[0] < 5:
        raise ShapeError(f"fit_conic needs (M >= 5, 2) points, got {points_px.shape}")
    if not np.isfinite(points_px).all():
        raise ShapeError("fit_conic: points must be finite")
    w = np.ones(points_px.shape[0]) if weights is None else np.asarray(weights, dtype=float)
    if _collinear(points_px):
        return fit_double_line(points_px, w)
    c = points_px.mean(axis=0)
    d = np.mean(np.linalg.norm(points_px - c, axis=1))
    scale = np.sqrt(2.0) / max(d, 1e-12)
    x, y = ((points_px - c) * scale).T
    D = np.stack([x * x, y * y, 2 * x * y, 2 * x, 2 * y, np.ones_like(x)], axis=1) * np.sqrt(w)[:, None]
    _, _, Vt = np.linalg.svd(D, full_matrices=False)
    a0, a1, a2, a3, a4, a5 = Vt[-1]
    On = np.array([[a0, a2, a3], [a2, a1, a4], [a3, a4, a5]])
    # normalised = H @ pixel, so Omega_px = H^T On H
    H = np.array([[scale, 0.0, -scale * c[0]], [0.0, scale, -scale * c[1]], [0.0, 0.0, 1.0]])
    O = H.T @ On @ H
    O = O / np.linalg.norm(O)
    return -O if O[2, 2] < 0 else O


def _collinear(points_px: np.ndarray, rel_tol: float = 1e-6) -> bool:
    """True when the points lie on a straight line (to rel_tol of their spread)."""
    sv = np.linalg.svd(points_px - points_px.mean(axis=0), compute_uv=False)
    return bool(sv[-1] <= rel_tol * max(sv[0], 1e-300))


def fit_double_line(points_px: np.ndarray, weights: np.ndarray | None = None) -> np.ndarray:
    """The degenerate conic ``l l^T`` of the straight line l through points (M, 2), M >= 2.

    The image of a line is straight when xi = 0 (perspective and planar mirrors) or n_z = 0; a
    general conic fit is then ill-posed (every conic containing that line fits), while
    ``K^T l l^T K`` still gives ``B3 = A3 / A5``, ``B4 = A4 / A5`` (eq. (5)) since
    ``K^T l`` is the interpretation-plane normal. Total least squares; Frobenius-normalised.
    """
    points_px = np.asarray(points_px, dtype=float)
    w = np.ones(points_px.shape[0]) if weights is None else np.asarray(weights, dtype=float)
    c = np.average(points_px, axis=0, weights=w)
    d = (points_px - c) * np.sqrt(w)[:, None]
    _, _, Vt = np.linalg.svd(d, full_matrices=False)
    normal = Vt[-1]
    l = np.array([normal[0], normal[1], -normal @ c])
    O = np.outer(l, l)
    O = O / np.linalg.norm(O)
    return O


def features_from_pixel_conic(Omega_px: np.ndarray, K_est: np.ndarray) -> tuple[np.ndarray, bool]:
    """``s = (A3 / A5, A4 / A5)`` of the conic in normalised coordinates of K_est (eq. (5)).

    Returns (s (2,), valid). Not valid when A5 vanishes (degenerate image, n_z = 0).
    """
    On = conic_to_normalized(Omega_px, K_est)
    a5 = On[2, 2]
    if not np.isfinite(On).all() or abs(a5) <= 1e-12 * np.linalg.norm(On):
        return np.full(2, np.nan), False
    return np.array([On[0, 2] / a5, On[1, 2] / a5]), True


def features_from_pixel_conics(Omega_px: np.ndarray, K_est: np.ndarray, tol: float = 1e-12
                               ) -> tuple[np.ndarray, np.ndarray]:
    """Batched :func:`features_from_pixel_conic`: R runs of k conics each (eq. (5)).

    Parameters: Omega_px (R, k, 3, 3) pixel conics (any scale); K_est (R, 3, 3) the intrinsics each
    run reads them with. ``On = K_est^T Omega_px K_est`` and ``s = (A3 / A5, A4 / A5)``.
    Returns: (s (R, k, 2), valid (R, k)); not valid (s NaN) where ``|A5| <= tol |On|`` (n_z = 0
    through K_est) or On is not finite."""
    Omega_px = np.asarray(Omega_px, dtype=float)
    K_est = np.asarray(K_est, dtype=float)
    if Omega_px.ndim != 4 or Omega_px.shape[-2:] != (3, 3) or K_est.shape != (Omega_px.shape[0], 3, 3):
        raise ShapeError(f"Omega_px {Omega_px.shape} and K_est {K_est.shape}: expected (R, k, 3, 3), (R, 3, 3)")
    On = np.einsum("rji,rkjl,rlm->rkim", K_est, Omega_px, K_est, optimize=True)
    a5 = On[..., 2, 2]
    valid = np.isfinite(On).all(axis=(-2, -1)) & (np.abs(a5) > tol * np.linalg.norm(On, axis=(-2, -1)))
    safe = np.where(valid, a5, 1.0)
    s = np.stack([On[..., 0, 2] / safe, On[..., 1, 2] / safe], axis=-1)
    return np.where(valid[..., None], s, np.nan), valid
