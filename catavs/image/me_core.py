"""Vectorised kernels of the moving-edge tracker (:mod:`catavs.image.me`): every function works on
all the sites of all the lines at once (a Python loop over sites or lines would dominate the cost).

Conventions: a line's image is the image of the great circle ``X(psi) = cos psi a + sin psi b``,
(a, b) an orthonormal basis of its interpretation plane ``n . X = 0`` in the estimated camera's
mirror frame; per-line arrays are padded to (k, m) with a mask; pixels are (u, v).
"""

from __future__ import annotations

import cv2
import numpy as np

from catavs.camera import CentralCamera
from catavs.image.fit import MAD_TO_SIGMA, MIN_EIG_RATIO, TUKEY_C, fit_great_circle_robust
from catavs.lines import DEGENERATE_NZ

TWO_PI = 2.0 * np.pi
_ADJ_SIGN = np.array([[1.0, -1.0], [-1.0, 1.0]])


def mask_kernel(mask: str, width_px: float) -> np.ndarray:
    """Correlation masks (q, 2H + 1) float32 across the curve, each zero-mean with response 1 to an
    ideal tape (ridge) or step (edge, dark to bright along the normal) of contrast 1 and width
    ``width_px``; sigma = width / 2, H = ceil(2.5 sigma). Ridge: q = 2, the Mexican hat split into
    centre-minus-left and centre-minus-right flank (a tape is brighter than BOTH sides, a step is
    not); edge: q = 1, derivative of Gaussian."""
    sigma = max(0.5 * width_px, 0.5)
    d = np.arange(-int(np.ceil(2.5 * sigma)), int(np.ceil(2.5 * sigma)) + 1, dtype=float)
    g = np.exp(-0.5 * d * d / sigma**2)
    if mask == "ridge":
        k = (1.0 - d * d / sigma**2) * g
        pos, neg = np.maximum(k, 0.0), np.minimum(k, 0.0)
        ks = [pos + 2.0 * neg * (d < 0), pos + 2.0 * neg * (d > 0)]
        ideal = np.clip(0.5 * width_px + 0.5 - np.abs(d), 0, 1)
    elif mask == "edge":
        ks, ideal = [d * g], np.clip(d + 0.5, 0, 1)
    else:
        raise ValueError(f"unknown mask {mask!r} (use 'ridge' or 'edge')")
    ks = [k - k.mean() for k in ks]
    return np.array([k / (k @ ideal) for k in ks], dtype=np.float32)


def cross(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Row-wise cross product of (k, 3) arrays (np.cross is slow on small arrays)."""
    return u[:, [1, 2, 0]] * v[:, [2, 0, 1]] - u[:, [2, 0, 1]] * v[:, [1, 2, 0]]


def plane_basis(n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Orthonormal (a, b), each (k, 3), of the planes ``n . X = 0``, unit normals n (k, 3):
    ``a = n x e_x / |.|`` (``e_y`` when n is near e_x), ``b = n x a``."""
    e = np.where(np.abs(n[:, :1]) < 0.9, [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]])
    a = cross(n, e)
    a /= np.sqrt(np.sum(a * a, axis=1, keepdims=True))
    return a, cross(n, a)


def project_in_image(camera: CentralCamera, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Lean :meth:`CentralCamera.project` of UNIT vectors X (..., 3): (uv (..., 2) px, ok (...,)
    visible and inside the image); uv is finite but meaningless where not ok."""
    Z, K = X[..., 2], camera.K
    ok = Z > camera.cos_view_limit + 1e-12
    xy = X[..., :2] / np.where(ok, Z + camera.xi, 1.0)[..., None]
    if camera.has_distortion:  # lens distortion (catavs.camera), where it is invertible
        ok = ok & (np.sum(xy * xy, axis=-1) < camera.r2_max)
        xy = camera.distort(np.where(ok[..., None], xy, 0.0))
    uv = xy * K[[0, 1], [0, 1]] + K[:2, 2] if K[0, 1] == 0 else xy @ K[:2, :2].T + K[:2, 2]
    half = 0.5 * np.array([camera.width_px - 1, camera.height_px - 1])
    inside = np.abs(uv - half) <= half
    return uv, ok & inside[..., 0] & inside[..., 1]


def lift_with_gradient(camera: CentralCamera, P: np.ndarray, n: np.ndarray):
    """Lift pixels P (k, m, 2) to the sphere, and ``g = |L^T n|`` with ``L = dX/duv`` (as
    :func:`catavs.image.fit.lift_jacobian`), n (k, 3): the Sampson residual of a site is
    ``(n . X) / g`` px. Returns (X (k, m, 3), g (k, m) 1/px, ok (k, m) in the field of view)."""
    Ki, xi = camera.K_inv, camera.xi
    xy = P @ Ki[:2, :2].T + Ki[:2, 2]
    undist = np.ones(xy.shape[:-1], bool)
    if camera.has_distortion:  # sites undistorted before lifting (catavs.camera.CentralCamera.undistort)
        xy, undist = camera.undistort(xy, strict=False)
        xy = np.where(undist[..., None], xy, 0.0)
    r2 = np.sum(xy * xy, axis=-1)
    q = np.sqrt(1.0 + (1.0 - xi * xi) * r2)
    eta = (xi + q) / (1.0 + r2)
    X = np.concatenate([eta[..., None] * xy, (eta - xi)[..., None]], axis=-1)
    # d(n.X)/d(x, y) = eta n_xy + 2 (d eta / d r^2) (n . (x, y, 1)) (x, y)
    dot = ((1.0 - xi * xi) / q - 2.0 * eta) / (1.0 + r2) * ((xy @ n[:, :2, None])[..., 0] + n[:, None, 2])
    grad = eta[..., None] * n[:, None, :2] + dot[..., None] * xy
    if camera.has_distortion:  # chain rule through the undistortion: (d xy_d / d xy)^-1
        grad = (grad[..., None, :] @ np.linalg.inv(camera.distortion_jacobian(xy)))[..., 0, :]
    grad = grad @ Ki[:2, :2]
    ok = (X[..., 2] > camera.cos_view_limit + 1e-12) & undist
    return X, np.maximum(np.sqrt(np.sum(grad * grad, axis=-1)), 1e-300), ok


def sample_arcs(camera: CentralCamera, a: np.ndarray, b: np.ndarray, arcs: np.ndarray, step_px: float,
                dense: int = 128):
    """Sites every ``step_px`` of image arc on ``X(psi) = cos psi a + sin psi b`` (a, b (k, 3)),
    ``psi in [arcs[i, 0], arcs[i, 1]]`` rad, where visible and inside the image.

    One dense projection (k, dense) for all lines; the sites are placed on its chords by arc
    length (one ``searchsorted``), with the chords' normals (finite differences in psi: every xi,
    straight images too), centred on the visible length. Returns (sites (N, 2) px, normals (N, 2),
    line (N,) sorted, psi (N,) rad, speed (N,) px/rad).
    """
    k = a.shape[0]
    if k == 0:
        return np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0, int), np.zeros(0), np.zeros(0)
    dpsi = (arcs[:, 1] - arcs[:, 0]) / (dense - 1)
    psi = arcs[:, :1] + np.arange(dense) * dpsi[:, None]
    uv, ok = project_in_image(camera, np.stack([np.cos(psi), np.sin(psi)], axis=-1) @ np.stack([a, b], axis=1))
    chord = np.diff(uv, axis=1)
    seg = np.hypot(chord[..., 0], chord[..., 1]) * (ok[:, 1:] & ok[:, :-1])  # (k, dense - 1)
    cum = np.cumsum(seg, axis=1)
    length = cum[:, -1]
    count = (length // step_px).astype(int) + 1
    count[length < step_px] = 0
    line = np.repeat(np.arange(k), count)
    big = np.arange(k) * (length.max() + step_px + 1.0)
    x = (np.arange(line.size) - (np.cumsum(count) - count)[line]) * step_px + (0.5 * (length % step_px) + big)[line]
    flat = (cum + big[:, None]).ravel()
    c = np.minimum(np.searchsorted(flat, x, side="right"), (line + 1) * (dense - 1) - 1)
    sg = np.maximum(seg.ravel()[c], 1e-12)
    frac = np.clip((x - flat[c]) / sg + 1.0, 0.0, 1.0)
    ch, start, dp = chord.reshape(-1, 2)[c], c + line, dpsi[line]  # start: the chord's first point
    return (uv.reshape(-1, 2)[start] + frac[:, None] * ch, ch[:, ::-1] * [-1.0, 1.0] / sg[:, None], line,
            psi.ravel()[start] + frac * dp, sg / np.maximum(dp, 1e-12))


def search_sites(image: np.ndarray, sites: np.ndarray, normals: np.ndarray, ranges: np.ndarray,
                 kern: np.ndarray, tangent_offsets_px) -> tuple[np.ndarray, np.ndarray]:
    """1-D search along the normals with ONE bilinear ``cv2.remap`` of image (H, W) uint8.

    Candidates at offsets ``-range..+range`` px (1 px) along each site's normal (sites, normals
    (N, 2); ranges (N,) int); at each, the profile across the curve (``kern`` (q, 2H + 1) from
    :func:`mask_kernel`) averaged over ``tangent_offsets_px`` along the curve. Detection score:
    ``min`` of the two flank responses (ridge) or ``|response|`` (edge); the best candidate is
    refined to sub-pixel by a parabola on the full mask response. Returns (offset (N,) px along
    the normal, score (N,) grey levels of contrast).
    """
    H, rmax, N = kern.shape[1] // 2, int(ranges.max(initial=0)), sites.shape[0]
    if N == 0:
        return np.zeros(0), np.zeros(0)
    j = np.arange(-(rmax + H), rmax + H + 1, dtype=np.float32)
    t = np.asarray(tangent_offsets_px, dtype=np.float32)[:, None]
    s, nr = sites.astype(np.float32)[:, :, None, None], normals.astype(np.float32)[:, :, None, None]
    shape = (N * t.size, j.size)  # site x tangent offset, offset along the normal
    mx = (s[:, 0] + j * nr[:, 0] - t * nr[:, 1]).reshape(shape)
    my = (s[:, 1] + j * nr[:, 1] + t * nr[:, 0]).reshape(shape)
    vals = cv2.remap(image, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    prof = vals.reshape(N, t.size, j.size).sum(axis=1, dtype=np.float32)  # the masks carry the 1 / T
    resp = [cv2.filter2D(prof, -1, kk[None, :] / t.size, anchor=(H, 0))[:, H:-H] for kk in kern]
    smooth = np.abs(resp[0]) if len(resp) == 1 else 0.5 * (resp[0] + resp[1])
    score = smooth.copy() if len(resp) == 1 else np.minimum(resp[0], resp[1])  # masked below, not smooth
    if ranges.min() < rmax:
        score[np.abs(np.arange(-rmax, rmax + 1))[None, :] > ranges[:, None]] = -np.inf
    best = np.argmax(score, axis=1)
    flat, W = smooth.ravel(), 2 * rmax + 1
    row = np.arange(N) * W
    i = row + np.minimum(np.maximum(best, 1), W - 2)  # the parabola through (best - 1, best, best + 1)
    rm, r0, rp = flat[i - 1], flat[i], flat[i + 1]
    den = rm - 2.0 * r0 + rp
    ok = (den < -1e-3) & (i == row + best)  # a proper peak inside the candidates
    delta = np.minimum(np.maximum(0.5 * (rm - rp) / np.minimum(den, -1e-3), -0.5), 0.5) * ok
    return best - rmax + delta, score.ravel()[row + best].astype(float)


def scatter_sites(P: np.ndarray, off: np.ndarray, Nr: np.ndarray, resp: np.ndarray, found: np.ndarray,
                  psi: np.ndarray, speed: np.ndarray, line: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """The searched sites (N,) of k lines (``line`` (N,) sorted) padded per line: D (k, m, 6) of
    (u, v) moved to the edge found (``P + off Nr`` px), response, found (0/1), psi rad, speed
    px/rad; zeros where padded (m = the most sites of a line, >= 1). Returns (D, count (k,))."""
    count = np.bincount(line, minlength=k)
    pos = np.arange(line.size) - (np.cumsum(count) - count)[line]
    D = np.zeros((k, int(count.max(initial=1)), 6))
    D[line, pos] = np.column_stack([P + off[:, None] * Nr, resp, found, psi, speed])
    return D, count


def masked_median(mask: np.ndarray):
    """A function giving the median over axis 1 of (k, m) arrays where mask (k, m) (1e30 if none)."""
    c = np.maximum(mask.sum(axis=1), 1)
    lo, hi, rows = (c - 1) // 2, c // 2, np.arange(mask.shape[0])

    def median(e: np.ndarray) -> np.ndarray:
        srt = np.sort(np.where(mask, e, 1e30), axis=1)
        return 0.5 * (srt[rows, lo] + srt[rows, hi])

    return median


def fit_batched(X: np.ndarray, g: np.ndarray, mask: np.ndarray, n0: np.ndarray, ab: np.ndarray,
                iterations: int = 2, min_scale_px: float = 0.1):
    """IRLS Tukey great-circle fits of k lines at once, warm-started from predicted normals n0 (k, 3).

    X (k, m, 3) lifted sites, g (k, m) (:func:`lift_with_gradient`), mask (k, m), ab (k, 3, 2) an
    orthonormal basis of each plane ``n0 . X = 0``. As :func:`catavs.image.fit.fit_great_circle_robust`:
    Sampson residuals ``e = n.X / g`` px, Tukey ``c = 4.6851``, scale ``1.4826 median|e|`` (floor
    ``min_scale_px``), validity (>= 5 inliers spanning an arc: in-plane scatter eigenvalue >= 10 x
    the out-of-plane one; ``n_z != 0``). The first weights are centred on the median residual with
    scale >= 1 px (the prediction is offset by the motion); then ``iterations`` Gauss-Newton steps
    ``n <- normalise(n - ab d)`` (Jacobian ``X ab / g``, fixed: the steps are small).
    Returns (n (k, 3) oriented like n0, cov_s (k, 2, 2) = M sigma^2 (J^T J)^-1 M^T over the inliers,
    M = ds/dd; inliers (k, m); rms_px (k,); valid (k,)).
    """
    median = masked_median(mask)
    J = (X @ ab) / g[..., None]  # (k, m, 2): de/dd
    n = n0
    for it in range(iterations + 1):
        e = (X @ n[:, :, None])[..., 0] / g
        c = e - median(e)[:, None] if it == 0 else e
        scale = np.maximum(MAD_TO_SIGMA * median(np.abs(c)), 1.0 if it == 0 else min_scale_px)
        u2 = (c / (TUKEY_C * scale[:, None])) ** 2
        w = np.where(mask & (u2 < 1.0), (1.0 - u2) ** 2, 0.0)
        if it == iterations:
            break
        wJt = np.swapaxes(J * w[..., None], 1, 2)
        A = wJt @ J
        det = A[:, 0, 0] * A[:, 1, 1] - A[:, 0, 1] ** 2
        d = (A[:, ::-1, ::-1] * _ADJ_SIGN) @ (wJt @ e[..., None]) / np.where(det > 0, det, np.inf)[:, None, None]
        n = n - (ab @ d)[..., 0]
        n = n / np.sqrt(np.sum(n * n, axis=1, keepdims=True))
    inl = w > 0
    n_in = inl.sum(axis=1)
    Xp = X @ ab  # in-plane coordinates
    C = np.swapaxes(Xp * w[..., None], 1, 2) @ Xp
    lam1 = 0.5 * (C[:, 0, 0] + C[:, 1, 1]) - np.hypot(0.5 * (C[:, 0, 0] - C[:, 1, 1]), C[:, 0, 1])
    spread = lam1 > np.maximum(1e-12 * w.sum(1), MIN_EIG_RATIO * np.sum(w * (e * g) ** 2, axis=1))
    valid = (np.abs(n[:, 2]) > DEGENERATE_NZ) & (n_in >= 5) & spread
    e2 = np.sum(inl * e * e, axis=1)
    Ji = J * inl[..., None]
    N = np.swapaxes(Ji, 1, 2) @ Ji + (~valid)[:, None, None] * np.eye(2)
    det = N[:, 0, 0] * N[:, 1, 1] - N[:, 0, 1] ** 2
    E = ab - n[:, :, None] * (n[:, None, :] @ ab)  # tangent basis at n
    nz = np.where(valid, n[:, 2], 1.0)[:, None, None]
    M = (E[:, :2, :] - n[:, :2, None] / nz * E[:, 2:, :]) / nz  # ds/dd, s = n_xy / n_z
    adj = N[:, ::-1, ::-1] * _ADJ_SIGN  # det N x N^-1
    cov = (e2 / np.maximum(n_in - 2, 1) / det)[:, None, None] * M @ adj @ np.swapaxes(M, 1, 2)
    cov[~valid] = np.nan
    return n, cov, inl, np.sqrt(e2 / np.maximum(n_in, 1)), valid


def fit_each(P: np.ndarray, mask: np.ndarray, camera: CentralCamera) -> tuple:
    """Same output as :func:`fit_batched` from :func:`fit_great_circle_robust`, line by line (the
    reference: robust start, no prediction needed)."""
    k, m = mask.shape
    n, cov, inl = np.full((k, 3), np.nan), np.full((k, 2, 2), np.nan), np.zeros((k, m), bool)
    rms, valid = np.full(k, np.nan), np.zeros(k, bool)
    for i in range(k):
        r = fit_great_circle_robust(P[i][mask[i]], camera)
        n[i], cov[i], rms[i], valid[i] = r.n, r.cov_s, r.rms_px, r.valid
        inl[i, np.flatnonzero(mask[i])[r.inliers]] = True
    return n, cov, inl, rms, valid


def inlier_arcs(psi: np.ndarray, speed: np.ndarray, inl: np.ndarray, margin_px: float) -> np.ndarray:
    """Arcs (k, 2) rad (psi0 < psi1) spanned by the inlier sites (psi, speed px/rad, inl (k, m),
    >= 2 per line): the complement of the largest gap between them, extended by ``margin_px`` of
    image arc at both ends; the whole circle (0, 2 pi) when that gap is < 3 x their mean gap."""
    k = inl.shape[0]
    order = np.argsort(np.where(inl, np.mod(psi, TWO_PI), np.inf), axis=1)
    ps = np.take_along_axis(np.mod(psi, TWO_PI), order, axis=1)
    cnt = inl.sum(axis=1)
    rows = np.arange(k)
    first = ps[:, :1] + TWO_PI
    ps = np.where(np.arange(inl.shape[1]) < cnt[:, None], ps, first)
    gaps = np.diff(ps, axis=1, append=first)  # the last real one wraps around
    g = np.argmax(gaps, axis=1)
    gmax, i0 = gaps[rows, g], (g + 1) % np.maximum(cnt, 1)
    p0 = ps[rows, i0] - margin_px / np.maximum(speed[rows, order[rows, i0]], 1e-3)
    p1 = ps[rows, g] + TWO_PI * (i0 > g) + margin_px / np.maximum(speed[rows, order[rows, g]], 1e-3)
    full = (gmax < 3.0 * (TWO_PI - gmax) / np.maximum(cnt - 1, 1)) | (p1 - p0 >= TWO_PI)
    return np.where(full[:, None], [[0.0, TWO_PI]], np.stack([p0, p1], axis=1))
