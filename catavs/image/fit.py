"""Line features s = (B3, B4) from edge sites (pixels): the sphere route and the conic route.

* :func:`fit_great_circle_robust`: lift the sites with the *estimated* calibration onto the unit
  sphere and fit the interpretation plane ``n . X = 0`` through the centre (2 parameters, any
  mirror) by IRLS with Tukey's biweight. Residuals are first-order pixel distances to the fitted
  image curve (Sampson): ``e_i = (n . X_i) / g_i``, ``g_i = |L_i^T n|`` with ``L_i = dX/duv`` (3x2)
  the Jacobian of the lifting at site i, so ``e``, ``rms_px`` and ``sigma_px`` are in pixels.
* :func:`fit_conic_route`: the paper's route: general conic fit (:func:`catavs.conics.fit_conic`,
  a double line for ``xi = 0`` or collinear sites), then eq. (5) with ``K_est``
  (:func:`catavs.conics.features_from_pixel_conic`); optionally robust (Tukey on Sampson distances).

Tukey scale as ViSP's vpRobust: ``scale = 1.4826 median|e - median(e)|`` (floored), ``c = 4.6851``.
Features (eq. (6)/(10)): ``s = (n_x, n_y) / n_z`` with ``n_z >= 0``;
``J_sn = (1/n_z) [[1, 0, -B3], [0, 1, -B4]]``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from catavs.camera import CentralCamera
from catavs.conics import features_from_pixel_conic, fit_conic, fit_double_line
from catavs.errors import ShapeError
from catavs.features import features_from_normal

TUKEY_C = 4.6851
MAD_TO_SIGMA = 1.4826
#: Floor of the Tukey scale (px): noise-free sites must not all be rejected.
MIN_SCALE_PX = 1e-6
MIN_INLIERS = 5
#: The sites must spread along the great circle: second scatter eigenvalue >= this x the smallest.
MIN_EIG_RATIO = 10.0
#: Robust conic route: random subsets (size, count) for the least-median start.
CONIC_SUBSET_SIZE, CONIC_SUBSETS = 6, 128


@dataclass(frozen=True, eq=False)
class GreatCircleFit:
    """Result of :func:`fit_great_circle_robust`. Shapes: n (3,), s (2,), cov_s (2, 2) (s units^2),
    weights (M,), inliers (M,) bool; rms_px over inliers; scale_px the final Tukey scale."""

    n: np.ndarray
    s: np.ndarray
    cov_s: np.ndarray
    weights: np.ndarray
    inliers: np.ndarray
    n_inliers: int
    rms_px: float
    scale_px: float
    valid: bool
    reason: str = ""


@dataclass(frozen=True, eq=False)
class ConicFit:
    """Result of :func:`fit_conic_route`: s (2,), cov_s (2, 2) (NaN unless ``with_cov``),
    Omega_px (3, 3) Frobenius-normalised, weights (M,), rms_px (Sampson distances, px)."""

    s: np.ndarray
    cov_s: np.ndarray
    Omega_px: np.ndarray
    weights: np.ndarray
    n_inliers: int
    rms_px: float
    valid: bool
    reason: str = ""


def tukey_weights(e: np.ndarray, scale: float, c: float = TUKEY_C) -> np.ndarray:
    """Tukey biweight ``w = (1 - (e / (c scale))^2)^2`` inside ``|e| < c scale``, else 0."""
    u = e / (c * scale)
    return np.where(np.abs(u) < 1.0, (1.0 - u * u) ** 2, 0.0)


def mad_scale(e: np.ndarray, floor: float = MIN_SCALE_PX) -> float:
    """Robust standard deviation ``1.4826 median|e - median(e)|``, at least ``floor``."""
    return max(MAD_TO_SIGMA * float(np.median(np.abs(e - np.median(e)))), floor)


def lift_jacobian(uv_px: np.ndarray, camera: CentralCamera) -> np.ndarray:
    """``dX_s / d(u, v)`` (M, 3, 2) of :meth:`CentralCamera.lift` (1/px), analytic.

    ``X = (eta x, eta y, eta - xi)``, ``eta = (xi + q) / (1 + r^2)``, ``q = sqrt(1 + (1 - xi^2) r^2)``;
    with lens distortion, (x, y) is the undistorted point and the chain rule adds the inverse of
    the distortion's Jacobian: ``dX/duv = dX/dxy (dxy_d/dxy)^-1 K^-1``.
    """
    xi = camera.xi
    xy = camera.pixels_to_normalized(uv_px)
    D_inv = None
    if camera.has_distortion:
        xy = camera.undistort(xy, strict=False)[0]
        D_inv = np.linalg.inv(np.where(np.isfinite(xy)[..., None], camera.distortion_jacobian(np.nan_to_num(xy)),
                                       np.eye(2)))
    x, y = xy[:, 0], xy[:, 1]
    r2 = x * x + y * y
    q = np.sqrt(1.0 + (1.0 - xi * xi) * r2)
    eta = (xi + q) / (1.0 + r2)
    deta = ((1.0 - xi * xi) / (2.0 * q) - eta) / (1.0 + r2)  # d eta / d r^2
    # dX/dxy = eta I_32 + 2 eta' (x, y, 1)^T (x, y)
    col = np.stack([x, y, np.ones_like(x)], axis=1)
    J = eta[:, None, None] * np.eye(3, 2) + 2.0 * deta[:, None, None] * col[:, :, None] * xy[:, None, :]
    if D_inv is not None:
        J = J @ D_inv
    return J @ camera.K_inv[:2, :2]


def _smallest_eigvec(S: np.ndarray, ref: np.ndarray | None = None) -> np.ndarray:
    n = np.linalg.eigh(S)[1][:, 0]
    return n if n @ (np.array([0.0, 0.0, 1.0]) if ref is None else ref) >= 0 else -n


def _invalid_gc(m: int, reason: str) -> GreatCircleFit:
    return GreatCircleFit(np.full(3, np.nan), np.full(2, np.nan), np.full((2, 2), np.nan), np.zeros(m),
                          np.zeros(m, bool), 0, float("nan"), float("nan"), False, reason)


def _check_points(points_px: np.ndarray) -> np.ndarray:
    p = np.asarray(points_px, dtype=float)
    if p.ndim != 2 or p.shape[1] != 2:
        raise ShapeError(f"points_px: expected shape (M, 2), got {p.shape}")
    return p


def fit_great_circle_robust(
    points_px: np.ndarray, camera_est: CentralCamera, sigma_px: float | None = None, max_iter: int = 20
) -> GreatCircleFit:
    """Robust interpretation-plane fit on the sphere from image sites points_px (M, 2) px.

    Start: least median of pixel residuals over the total-least-squares plane and planes through
    pairs of sites ``X_i x X_j`` (robust to < 50 % outliers). IRLS: minimise
    ``sum w_i (n . X_i / g_i)^2`` (smallest eigenvector of ``sum w_i X_i X_i^T / g_i^2``).
    Covariance: Huber's M-estimator formula ``cov_d = kappa (sum_in J_i J_i^T)^-1``,
    ``kappa = [sum psi^2 / (n_in - 2)] / mean(psi')^2`` (``psi(e) = w(e) e``, Tukey), with
    ``J_i = E^T X_i / g_i`` (E (3, 2) a basis of the tangent space at n);
    ``cov_s = J_sn E cov_d E^T J_sn^T``. ``sigma_px``: a known pixel noise std; then
    ``kappa = sigma^2 (sum psi^2 / sum e^2) / mean(psi')^2`` and the Tukey scale is at least sigma.
    Not valid (s NaN) if < 5 inliers, ``|n_z| < 1e-9`` (degenerate branch), or the sites do not
    span an arc: the weighted scatter ``sum w X X^T / sum w`` has ``lambda_2 < 10 lambda_3`` or
    ``lambda_2 < 1e-12`` (all sites at one direction of the sphere, or noise as large as the arc).
    """
    p = _check_points(points_px)
    m = p.shape[0]
    X, ok = camera_est.lift(p) if m else (np.zeros((0, 3)), np.zeros(0, bool))
    ok = ok & np.isfinite(p).all(axis=1)
    idx = np.flatnonzero(ok)
    if idx.size < MIN_INLIERS:
        return _invalid_gc(m, f"only {idx.size} sites lift to the sphere (need {MIN_INLIERS})")
    X, L = X[idx], lift_jacobian(p[idx], camera_est)
    floor = MIN_SCALE_PX if sigma_px is None else max(MIN_SCALE_PX, float(sigma_px))

    def residuals(n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        g = np.maximum(np.linalg.norm(np.einsum("mij,i->mj", L, n), axis=1), 1e-300)
        return (X @ n) / g, g

    # robust start: least median of |e| over candidate planes
    k = idx.size
    cands = [_smallest_eigvec(X.T @ X)]
    for off in sorted({max(1, k // 2), max(1, k // 3), max(1, k // 5)}):
        i = np.arange(0, k, max(1, k // 16))
        c = np.cross(X[i], X[(i + off) % k])
        nrm = np.linalg.norm(c, axis=1)
        cands.extend(c[nrm > 1e-9] / nrm[nrm > 1e-9, None])
    n = min(cands, key=lambda c: float(np.median(np.abs(residuals(c)[0]))))
    n = n if n[2] >= 0 else -n
    for _ in range(max_iter):
        e, g = residuals(n)
        w = tukey_weights(e, mad_scale(e, floor))
        if np.count_nonzero(w) < 3:
            break
        n_new = _smallest_eigvec(np.einsum("m,mi,mj->ij", w / g**2, X, X), n)
        done = np.linalg.norm(n_new - n) < 1e-13
        n = n_new
        if done:
            break
    e, g = residuals(n)
    scale = mad_scale(e, floor)
    w = tukey_weights(e, scale)
    n = n if n[2] >= 0 else -n
    weights, inliers, inl = np.zeros(m), np.zeros(m, bool), w > 0
    weights[idx], inliers[idx], n_in = w, inl, int(inl.sum())
    rms = float(np.sqrt(np.mean(e[inl] ** 2))) if n_in else float("nan")
    if n_in < MIN_INLIERS:
        return _invalid_gc(m, f"only {n_in} inliers (need {MIN_INLIERS})")
    lam = np.linalg.eigvalsh(np.einsum("m,mi,mj->ij", w, X, X) / w.sum())
    if lam[1] < 1e-12 or lam[1] < MIN_EIG_RATIO * lam[0]:
        return _invalid_gc(m, "the sites span too short an arc to define a plane")
    s, sv = features_from_normal(n)
    if not sv:
        return _invalid_gc(m, "degenerate branch: n_z = 0 (s is infinite)")
    # covariance of n in its tangent space, then of s
    E = np.linalg.svd(n[None, :])[2][1:].T  # (3, 2), orthonormal, E^T n = 0
    Jd = (X[inl] @ E) / g[inl, None]
    u = e[inl] / (TUKEY_C * scale)
    psi = e[inl] * (1.0 - u * u) ** 2
    dpsi = max(float(np.mean((1.0 - u * u) * (1.0 - 5.0 * u * u))), 1e-3)
    if sigma_px is None:
        kappa = float(np.sum(psi**2)) / max(n_in - 2, 1) / dpsi**2
    else:  # known sigma; the weights' loss of efficiency estimated from the residuals
        kappa = float(sigma_px) ** 2 * float(np.sum(psi**2) / max(np.sum(e[inl] ** 2), 1e-300)) / dpsi**2
    cov_n = E @ (kappa * np.linalg.inv(Jd.T @ Jd)) @ E.T
    J_sn = np.array([[1.0, 0.0, -s[0]], [0.0, 1.0, -s[1]]]) / n[2]
    return GreatCircleFit(n, s, J_sn @ cov_n @ J_sn.T, weights, inliers, n_in, rms, scale, True)


def conic_distance_px(Omega_px: np.ndarray, points_px: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Signed first-order distances (M,) px of points (M, 2) to a conic and its unit normals (M, 2):
    Sampson ``x^T O x / (2 |(O x)_12|)``; for a double line ``l l^T`` (rank 1) ``l.x / |l_12|``."""
    ph = np.concatenate([points_px, np.ones((points_px.shape[0], 1))], axis=1)
    lam, V = np.linalg.eigh(Omega_px)
    if np.sort(np.abs(lam))[1] <= 1e-9 * np.abs(lam).max():
        l = V[:, np.argmax(np.abs(lam))] / np.linalg.norm(V[:2, np.argmax(np.abs(lam))])
        return ph @ l, np.broadcast_to(l[:2], points_px.shape)
    grad = 2.0 * (ph @ Omega_px)[:, :2]
    g = np.maximum(np.linalg.norm(grad, axis=1), 1e-300)
    return np.einsum("mi,ij,mj->m", ph, Omega_px, ph) / g, grad / g[:, None]


def fit_conic_route(
    points_px: np.ndarray, camera_est: CentralCamera, robust: bool = False, max_iter: int = 20,
    with_cov: bool = False,
) -> ConicFit:
    """s from a conic fitted to sites points_px (M, 2) and eq. (5) with ``camera_est.K``.

    ``xi = 0``: the image is straight and the five-parameter fit is ill-posed, so a double line
    (:func:`catavs.conics.fit_double_line`) is fitted. ``robust``: least-median start over 128
    random 6-point subsets (seeded: deterministic), then IRLS with Tukey weights on the Sampson
    distances. ``with_cov``: ``cov_s = sigma^2 sum_i ds/de_i ds/de_i^T``, the derivative of s wrt
    moving site i by ``e_i`` px along the fitted conic's normal (forward differences, M + 1 fits),
    sigma^2 from the residuals; NaN otherwise.
    Not valid when fewer than 5 sites are finite or A5 vanishes (n_z = 0).
    """
    p = _check_points(points_px)
    m = p.shape[0]
    ok = np.isfinite(p).all(axis=1)
    if ok.sum() < MIN_INLIERS:
        return ConicFit(np.full(2, np.nan), np.full((2, 2), np.nan), np.full((3, 3), np.nan), np.zeros(m), 0,
                        float("nan"), False, f"only {int(ok.sum())} finite sites")
    q = p[ok]

    def fit(pts: np.ndarray, w: np.ndarray | None = None) -> np.ndarray:
        return fit_double_line(pts, w) if camera_est.xi == 0 else fit_conic(pts, w)

    w = np.ones(q.shape[0])
    O = fit(q)
    if robust:  # start: least median of |d| over the plain fit and the subset fits
        rng = np.random.default_rng(0)
        k = min(2 if camera_est.xi == 0 else CONIC_SUBSET_SIZE, q.shape[0])
        cands = [O] + [fit(q[rng.choice(q.shape[0], k, replace=False)]) for _ in range(CONIC_SUBSETS)]
        O = min(cands, key=lambda c: float(np.median(np.abs(conic_distance_px(c, q)[0]))))
        for _ in range(max_iter):
            d = conic_distance_px(O, q)[0]
            w_new = tukey_weights(d, mad_scale(d))
            if np.count_nonzero(w_new) < MIN_INLIERS:
                break
            O_new = fit(q, w_new)
            done = np.linalg.norm(O_new - O) < 1e-12
            O, w = O_new, w_new
            if done:
                break
    (d, nrm), inl, weights = conic_distance_px(O, q), w > 0, np.zeros(m)
    weights[ok] = w
    s, valid = features_from_pixel_conic(O, camera_est.K)
    cov = np.full((2, 2), np.nan)
    if valid and with_cov:
        h = 1e-4
        D = np.zeros((q.shape[0], 2))
        for i in np.flatnonzero(inl):
            qi = q.copy()
            qi[i] += h * nrm[i]
            D[i] = (features_from_pixel_conic(fit(qi, w), camera_est.K)[0] - s) / h
        dof = 2 if camera_est.xi == 0 else 5
        cov = float(np.sum(w * d**2) / max(w.sum() - dof, 1.0)) * D.T @ D
    rms = float(np.sqrt(np.mean(d[inl] ** 2)))
    return ConicFit(s, cov, O, weights, int(inl.sum()), rms, bool(valid),
                    "" if valid else "degenerate conic: A5 = 0 (n_z = 0)")


def estimate_features(
    points_px: np.ndarray, camera_est: CentralCamera, method: str = "sphere", **kwargs
) -> GreatCircleFit | ConicFit:
    """Dispatch: ``method="sphere"`` (:func:`fit_great_circle_robust`, the default) or ``"conic"``
    (:func:`fit_conic_route`); kwargs go to the chosen fit. Both results have s, cov_s, valid,
    n_inliers, rms_px."""
    if method == "sphere":
        return fit_great_circle_robust(points_px, camera_est, **kwargs)
    if method == "conic":
        return fit_conic_route(points_px, camera_est, **kwargs)
    raise ValueError(f"unknown method {method!r} (use 'sphere' or 'conic')")
