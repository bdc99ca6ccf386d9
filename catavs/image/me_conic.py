"""Vectorised kernels of the moving-edge tracker's calibration-free mode
(:class:`catavs.image.me.MEConfig` ``model="pixel-conic"``): every function works on all the lines
at once, per-line arrays padded to (k, m) with a mask, pixels (u, v).

The state of a line is its image curve in PIXELS, whatever the calibration: a conic ``O`` (3, 3)
(symmetric, Frobenius-normalised, ``A5 >= 0``) or, for a straight image, the double line ``l l^T``
with ``l`` (3,) scaled so that ``|l_12| = 1`` (``straight`` (k,) says which). Distances are first
order (Sampson): ``d = x^T O x / (2 |(O x)_12|)`` px, or ``l . x`` for a line, and the unit normal
is the gradient. Only the features reported by the tracker use the estimated calibration
(:func:`fit_spheres`); the pixel model is calibration-free (the camera is used here for the image
border and the field of view only).
"""

from __future__ import annotations

import numpy as np

from catavs.camera import CentralCamera
from catavs.image.fit import MAD_TO_SIGMA, MIN_EIG_RATIO, MIN_INLIERS, MIN_SCALE_PX, TUKEY_C, lift_jacobian
from catavs.image.me_core import cross, masked_median
from catavs.lines import DEGENERATE_NZ

#: Robust start of a (re)initialised line: random stratified 6-site subsets (seeded: deterministic).
START_SUBSETS = 48
#: Largest number of sites inserted into one gap between consecutive inliers per frame.
MAX_FILL = 16
#: Circles (and lines) among the conic coefficients: (A, D, E, F) -> (A, A, 0, D, E, F).
_CIRCLE = np.array([[1.0, 0, 0, 0], [1, 0, 0, 0], [0, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]])
#: Model selection of :func:`robust_fit`: a simpler curve within this rms (px) of the best is kept.
SIMPLER_FLOOR_PX = 0.02
#: Consecutive sites further apart than this (steps) are not joined when resampling.
BREAK_STEPS = 2.5


def distances(O: np.ndarray, l: np.ndarray, straight: np.ndarray, P: np.ndarray):
    """Signed distances d (k, m) px and unit normals (k, m, 2) of points P (k, m, 2) to the curves
    (O (k, 3, 3), l (k, 3), straight (k,)): Sampson for a conic, exact for a line."""
    Ox = P @ O[:, :2, :] + O[:, None, 2, :]  # O [x, 1] (O is symmetric)
    g = Ox[..., :2]
    gn = np.maximum(np.sqrt(g[..., 0] ** 2 + g[..., 1] ** 2), 1e-300)
    d = (P[..., 0] * Ox[..., 0] + P[..., 1] * Ox[..., 1] + Ox[..., 2]) / (2.0 * gn)
    if not straight.any():
        return d, g / gn[..., None]
    st = straight[:, None]
    dl = P[..., 0] * l[:, None, 0] + P[..., 1] * l[:, None, 1] + l[:, None, 2]
    return np.where(st, dl, d), np.where(st[..., None], l[:, None, :2], g / gn[..., None])


def project(O: np.ndarray, l: np.ndarray, straight: np.ndarray, P: np.ndarray, steps: int = 2) -> np.ndarray:
    """Points P (k, m, 2) moved onto the curves by ``steps`` Newton steps along the gradient."""
    for _ in range(steps):
        d, nrm = distances(O, l, straight, P)
        P = P - d[..., None] * nrm
    return P


def usable(camera: CentralCamera, P: np.ndarray) -> np.ndarray:
    """Pixels P (..., 2) inside the image and the (estimated) camera's field of view."""
    if camera.has_distortion:  # lift undistorts first
        return camera.in_image(P) & camera.lift(P)[1]
    Ki, xi = camera.K_inv, camera.xi
    xy = P @ Ki[:2, :2].T + Ki[:2, 2]
    r2 = np.sum(xy * xy, axis=-1)
    z = (xi + np.sqrt(1.0 + (1.0 - xi * xi) * r2)) / (1.0 + r2) - xi
    return camera.in_image(P) & (z > camera.cos_view_limit + 1e-12)


def line_conic(l: np.ndarray) -> np.ndarray:
    """The double lines ``l l^T`` (k, 3, 3) of lines l (k, 3), Frobenius-normalised."""
    O = l[:, :, None] * l[:, None, :]
    return O / np.maximum(np.sum(l * l, axis=1), 1e-300)[:, None, None]


def fit_conics(P: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Weighted algebraic conic and circle fits of k point sets at once: P (k, m, 2) px, w (k, m) >= 0
    (0: not used). Minimise ``sum w (c . [x^2, y^2, 2xy, 2x, 2y, 1])^2``, ``|c| = 1``, on
    Hartley-normalised points (weighted centroid at 0, mean distance sqrt 2; as
    :func:`catavs.conics.fit_conic`): the smallest eigenvector of the weighted 6x6 scatter; circles
    (and lines), ``c . [x^2 + y^2, 2x, 2y, 1]``, from the same scatter (Hartley's isotropic scaling
    keeps circles circles). Returns (conics, circles), each (k, 3, 3) px, Frobenius-normalised,
    A5 >= 0."""
    k = P.shape[0]
    sw = np.maximum(w.sum(axis=1), 1e-300)
    c = np.einsum("km,kmi->ki", w, P) / sw[:, None]
    dev = P - c[:, None]
    s = np.sqrt(2.0) / np.maximum(np.einsum("km,km->k", w, np.sqrt(np.sum(dev * dev, axis=-1))) / sw, 1e-12)
    x, y = dev[..., 0] * s[:, None], dev[..., 1] * s[:, None]
    D = np.stack([x * x, y * y, 2 * x * y, 2 * x, 2 * y, np.ones_like(x)], axis=-1)
    S = np.swapaxes(D * w[..., None], 1, 2) @ D
    S /= np.maximum(S[:, 0, 0] + S[:, 1, 1] + S[:, 5, 5], 1e-300)[:, None, None]
    vc = np.linalg.eigh(S)[1][:, :, 0]
    vk = (_CIRCLE @ np.linalg.eigh(_CIRCLE.T @ S @ _CIRCLE)[1][:, :, :1])[..., 0]
    # O = H^T On H with normalised = H pixels, H = [[s, 0, -s cx], [0, s, -s cy], [0, 0, 1]]
    H = np.zeros((2 * k, 3, 3))
    H[:, 0, 0] = H[:, 1, 1] = np.tile(s, 2)
    H[:, :2, 2] = np.tile(-s[:, None] * c, (2, 1))
    H[:, 2, 2] = 1.0
    On = np.concatenate([vc, vk])[:, [0, 2, 3, 2, 1, 4, 3, 4, 5]].reshape(2 * k, 3, 3)
    O = np.swapaxes(H, 1, 2) @ On @ H
    O *= (np.where(O[:, 2, 2] < 0, -1.0, 1.0) / np.maximum(np.sqrt(np.sum(O * O, axis=(1, 2))), 1e-300))[:, None, None]
    return O[:k], O[k:]


def fit_lines(P: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Weighted total-least-squares lines (as :func:`catavs.conics.fit_double_line`) of k point sets
    P (k, m, 2), w (k, m) >= 0. Returns (l (k, 3) with ``|l_12| = 1``, the weighted rms (k,) px of
    the points' distances to l)."""
    sw = np.maximum(w.sum(axis=1), 1e-300)[:, None]
    c = np.einsum("km,kmi->ki", w, P) / sw
    dev = P - c[:, None]
    lam, V = np.linalg.eigh(np.einsum("km,kmi,kmj->kij", w, dev, dev) / sw[..., None])
    nv = V[:, :, 0]
    return np.concatenate([nv, -np.sum(nv * c, axis=1, keepdims=True)], axis=1), np.sqrt(np.maximum(lam[:, 0], 0.0))


def robust_fit(P: np.ndarray, mask: np.ndarray, O0: np.ndarray, l0: np.ndarray, st0: np.ndarray,
               centred: np.ndarray, force_straight: bool, iterations: int = 3, min_scale_px: float = 0.1,
               simpler_f: float = 4.0):
    """IRLS Tukey fits of the pixel curves of k lines to their found sites, from starts (O0, l0, st0).

    P (k, m, 2), mask (k, m). Weights: Tukey (c = 4.6851) on the Sampson distances to the current
    curve, scale ``1.4826 median|d|`` (floor ``min_scale_px``); the first ones on ``d - median(d)``
    with a scale >= 1 px where ``centred`` (k,) (a prediction offset by the motion). Each of the
    ``iterations`` steps refits a general conic and a circle with ``w / |grad|^2`` (the gradient of
    the current curve: Sampson, not algebraic, fits) and a straight line with w, and keeps the
    simplest that explains the sites: the line (a double line, ``straight``) when ``force_straight``
    (xi = 0) or when an F test does not reject it against the best fit, ``(rss - rss_best) / (5 - p)
    <= simpler_f rss_best / (sum w - 5)`` (p = 2; weighted sums of squared distances; plus
    ``SIMPLER_FLOOR_PX`` rms for noise-free sites), else the circle (p = 3) on the same test, else
    the conic (a short or nearly straight arc does not determine five parameters: the general fit
    then returns a thin ellipse hugging the sites, which cannot be extended).
    Returns (O, l, straight, weights (k, m) (the inliers: > 0), rms_px (k,) over the inliers).
    """
    median = masked_median(mask)
    O, l, st = O0, l0, st0
    P2, l2, none2 = np.concatenate([P, P]), np.zeros((2 * P.shape[0], 3)), np.zeros(2 * P.shape[0], bool)
    for it in range(iterations + 1):
        d, _ = distances(O, l, st, P)
        c = np.where(centred[:, None], d - median(d)[:, None], d) if it == 0 else d
        floor = np.where(centred, 1.0, min_scale_px) if it == 0 else min_scale_px
        scale = np.maximum(MAD_TO_SIGMA * median(np.abs(c)), floor)
        u2 = (c / (TUKEY_C * scale[:, None])) ** 2
        w = np.where(mask & (u2 < 1.0), (1.0 - u2) ** 2, 0.0)
        if it == iterations:
            break
        g = P @ O[:, :2, :2] + O[:, None, 2, :2]
        g2 = np.sum(g * g, axis=-1)
        g2 = np.maximum(g2, 1e-12 * np.max(np.where(mask, g2, 0.0), axis=1, keepdims=True) + 1e-300)
        wg = np.where(st[:, None], w, w / g2)
        Oc, Ok = fit_conics(P, wg)
        l, rms_l = fit_lines(P, w)
        sw = np.maximum(w.sum(axis=1), 1e-300)
        rss_c, rss_k = np.sum(np.tile(w, (2, 1)) * distances(np.concatenate([Oc, Ok]), l2, none2, P2)[0] ** 2,
                              axis=1).reshape(2, -1)
        rss_l, rss_f = rms_l**2 * sw, np.minimum(rss_c, rss_k)  # the full model's
        tol = simpler_f * rss_f / np.maximum(sw - 5.0, 1.0) + SIMPLER_FLOOR_PX**2 * sw  # F test: dof 5 - p
        st = force_straight | (rss_l - rss_f <= 3.0 * tol)
        O = np.where(st[:, None, None], line_conic(l), np.where((rss_k - rss_c <= 2.0 * tol)[:, None, None], Ok, Oc))
    inl = w > 0
    return O, l, st, w, np.sqrt(np.sum(inl * d * d, axis=1) / np.maximum(inl.sum(axis=1), 1))


def robust_start(P: np.ndarray, mask: np.ndarray, O0: np.ndarray, l0: np.ndarray, force_straight: bool):
    """Starts for lines without a usable prediction (re-initialisation): least median of the
    |distances| of the found sites P (k, m, 2), mask (k, m), over the given curves (O0, l0: the
    image of the expected great circle), the plain fit of all the sites and the fits of
    ``START_SUBSETS`` random 6-site subsets, one site in each sixth of the sites (in their order
    along the searched curve: well spread; seeded: deterministic). Conics, or lines when
    ``force_straight``. Returns (O (k, 3, 3), l (k, 3), straight (k,))."""
    k, m = mask.shape
    cnt = mask.sum(axis=1)
    order = np.argsort(~mask, axis=1, kind="stable")
    u = np.random.default_rng(0).random((k, START_SUBSETS, 6))
    pos = np.minimum(((np.arange(6) + u) / 6.0 * cnt[:, None, None]).astype(int), np.maximum(cnt - 1, 0)[:, None, None])
    rows = np.arange(k)[:, None, None]
    sub = P[rows, order[rows, pos]].reshape(k * START_SUBSETS, 6, 2)
    w1 = np.ones(sub.shape[:2])
    if force_straight:
        ls = np.concatenate([l0[:, None], fit_lines(P, mask * 1.0)[0][:, None],
                             fit_lines(sub, w1)[0].reshape(k, START_SUBSETS, 3)], axis=1)
        Os = line_conic(ls.reshape(-1, 3)).reshape(k, -1, 3, 3)
    else:
        Os = np.concatenate([O0[:, None], fit_conics(P, mask * 1.0)[0][:, None],
                             fit_conics(sub, w1)[0].reshape(k, START_SUBSETS, 3, 3)], axis=1)
        ls = np.zeros(Os.shape[:2] + (3,))
    C = Os.shape[1]
    d, _ = distances(Os.reshape(-1, 3, 3), ls.reshape(-1, 3), np.full(k * C, force_straight),
                     np.repeat(P, C, axis=0))
    med = masked_median(np.repeat(mask, C, axis=0))(np.abs(d)).reshape(k, C)
    best = np.argmin(np.where(np.isfinite(med), med, np.inf), axis=1)
    return Os[np.arange(k), best], ls[np.arange(k), best], np.full(k, force_straight)


def march(O: np.ndarray, l: np.ndarray, straight: np.ndarray, x0: np.ndarray, t0: np.ndarray,
          n_steps: np.ndarray, step: np.ndarray, camera: CentralCamera) -> tuple[np.ndarray, np.ndarray]:
    """Walk along G curves (O (G, 3, 3), l (G, 3), straight (G,)) from x0 (G, 2) in the direction
    t0 (G, 2) (unit): ``n_steps`` (G,) steps of ``step`` (G,) px along the tangent, each projected
    back onto the curve (a Newton step). A walk stops outside the image or the camera's field of
    view, where the projection fails (> 0.1 px off), or where the curve turns back (less than half
    a step forward, or the tangent turning by more than 60 degrees in one step). Returns
    (points (G, S, 2), ok (G, S), a prefix of each row), S = max n_steps."""
    G, S = x0.shape[0], int(n_steps.max(initial=0))
    pts, ok = np.zeros((G, S, 2)), np.zeros((G, S), bool)
    if S == 0:
        return pts, ok
    alive, x, t = n_steps > 0, x0, t0
    for j in range(S):
        y = project(O, l, straight, (x + step[:, None] * t)[:, None], 1)  # ~ step^2 / 2R px off: one step
        d, nrm = distances(O, l, straight, y)
        y, d, nrm = y[:, 0], d[:, 0], nrm[:, 0]
        tn = np.stack([-nrm[:, 1], nrm[:, 0]], axis=1)
        tn *= np.where(np.sum(tn * t, axis=1) < 0, -1.0, 1.0)[:, None]
        alive &= ((j < n_steps) & (np.abs(d) < 0.1) & (np.sum((y - x) * t, axis=1) > 0.5 * step)
                  & (np.sum(tn * t, axis=1) > 0.5) & usable(camera, y))
        pts[:, j], ok[:, j] = y, alive
        x, t = np.where(alive[:, None], y, x), np.where(alive[:, None], tn, t)
    return pts, ok


def resample(O: np.ndarray, l: np.ndarray, straight: np.ndarray, P: np.ndarray, inl: np.ndarray,
             step_px: float, margin_steps: float, camera: CentralCamera):
    """New sites every ``step_px`` along the curves (O, l, straight) of k lines from their inlier
    sites P (k, m, 2), inl (k, m), kept in their order along the curve (the order of the sites
    searched, carried from frame to frame).

    The inliers are projected onto the curve; the largest gap between consecutive ones (cyclically)
    separates the two ends, unless the curve is an ellipse and that gap is <= ``2 ceil(margin) + 1``
    steps (closed: covered all round). Gaps longer than 1.4 steps are filled by walking along the
    curve (:func:`march`, at most ``MAX_FILL`` sites), and an open curve is extended at both ends by
    ``margin_steps`` steps (walks along the tangent away from the inliers: the curve grows and
    shrinks with the motion). The sites are then redistributed every ``step_px`` along that polyline
    (chords longer than ``BREAK_STEPS`` steps are left out: a gap the walks did not bridge), centred
    on its length, projected onto the curve, with the curve's normals. Returns (sites (N, 2), normals
    (N, 2), line (N,) sorted).
    """
    k, m = inl.shape
    if k == 0:
        return np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0, int)
    rows, j = np.arange(k), np.arange(m)
    cnt = inl.sum(axis=1)
    order = np.argsort(~inl, axis=1, kind="stable")
    V = j < cnt[:, None]
    Q = np.take_along_axis(P, order[..., None], axis=1)
    d, nrm = distances(O, l, straight, Q)
    Q = Q - d[..., None] * nrm  # inliers: ~1 px off, one Newton step
    nxt = np.where(j + 1 < cnt[:, None], j + 1, 0)
    chord = np.where(V, np.linalg.norm(Q[rows[:, None], nxt] - Q, axis=-1), -1.0)
    gi = np.argmax(chord, axis=1)
    n_ext = int(np.ceil(margin_steps))
    ellipse = ~straight & (O[:, 0, 0] * O[:, 1, 1] - O[:, 0, 1] ** 2 > 0)
    closed = ellipse & (chord[rows, gi] <= (2 * n_ext + 1) * step_px) & (cnt >= 3)
    rot = (j + gi[:, None] + 1) % np.maximum(cnt, 1)[:, None]  # start after the largest gap
    Q, nrm = Q[rows[:, None], rot], nrm[rows[:, None], rot]
    vec = Q[rows[:, None], nxt] - Q
    chord = np.linalg.norm(vec, axis=-1)
    pair = V & ((j + 1 < cnt[:, None]) | closed[:, None])
    nfill = np.where(pair & (chord > 1.4 * step_px), np.clip(np.floor(chord / step_px - 0.5), 0, MAX_FILL), 0)
    tan = np.stack([-nrm[..., 1], nrm[..., 0]], axis=-1)
    # gap fills
    gk, gj = np.nonzero(nfill)
    tg = tan[gk, gj] * np.where(np.sum(tan[gk, gj] * vec[gk, gj], axis=1) < 0, -1.0, 1.0)[:, None]
    nf = nfill[gk, gj].astype(int)
    fill, fok = march(O[gk], l[gk], straight[gk], Q[gk, gj], tg, nf, chord[gk, gj] / (nf + 1), camera)
    F = fill.shape[1]
    slots, sok = np.zeros((k, m, 1 + F, 2)), np.zeros((k, m, 1 + F), bool)
    slots[:, :, 0], sok[:, :, 0] = Q, V
    slots[gk, gj, 1:], sok[gk, gj, 1:] = fill, fok
    # the two ends of the open curves
    last = np.maximum(cnt - 1, 0)
    ends = np.concatenate([Q[:, 0], Q[rows, last]])
    away = np.concatenate([Q[:, 0] - Q[:, 1 % m], Q[rows, last] - Q[rows, np.maximum(cnt - 2, 0)]])
    te = np.concatenate([tan[:, 0], tan[rows, last]])
    te = te * np.where(np.sum(te * away, axis=1) < 0, -1.0, 1.0)[:, None]
    n_e = np.tile(np.where(~closed & (cnt >= 2), n_ext, 0), 2)
    ext, eok = march(np.concatenate([O, O]), np.concatenate([l, l]), np.concatenate([straight, straight]), ends, te,
                     n_e, np.full(2 * k, margin_steps * step_px / max(n_ext, 1)), camera)
    poly = np.concatenate([ext[:k, ::-1], slots.reshape(k, -1, 2), ext[k:], Q[:, :1]], axis=1)
    pok = np.concatenate([eok[:k, ::-1], sok.reshape(k, -1), eok[k:], closed[:, None]], axis=1)
    idx = np.argsort(~pok, axis=1, kind="stable")
    poly, pok = np.take_along_axis(poly, idx[..., None], axis=1), np.take_along_axis(pok, idx, axis=1)
    # redistribution along the polyline (as catavs.image.me_core.sample_arcs)
    ch = np.diff(poly, axis=1)
    seg = np.sqrt(np.sum(ch * ch, axis=-1)) * (pok[:, 1:] & pok[:, :-1])
    seg[seg > BREAK_STEPS * step_px] = 0.0
    cum = np.cumsum(seg, axis=1)
    length = cum[:, -1]
    count = np.where(length < step_px, 0, (length // step_px).astype(int) + 1)
    line = np.repeat(rows, count)
    S1 = seg.shape[1]
    big = rows * (length.max() + step_px + 1.0)
    x = (np.arange(line.size) - (np.cumsum(count) - count)[line]) * step_px + (0.5 * (length % step_px) + big)[line]
    flat = (cum + big[:, None]).ravel()
    c = np.minimum(np.searchsorted(flat, x, side="right"), (line + 1) * S1 - 1)
    sg = np.maximum(seg.ravel()[c], 1e-12)
    frac = np.clip((x - flat[c]) / sg + 1.0, 0.0, 1.0)
    start = c + line  # the chord's first point in poly (k, S1 + 1)
    sites = poly.reshape(-1, 2)[start] + frac[:, None] * ch.reshape(-1, 2)[c]
    d, nrm = distances(O[line], l[line], straight[line], sites[:, None])  # chords: < 0.5 px off, one step
    sites, nrm = sites - d * nrm[:, 0], nrm[:, 0]
    keep = usable(camera, sites)
    return sites[keep], nrm[keep], line[keep]


def fit_spheres(camera: CentralCamera, P: np.ndarray, mask: np.ndarray, n0: np.ndarray, start: np.ndarray,
                iterations: int, robust: bool = False):
    """Great-circle fits of k lines' sites P (k, m, 2), mask (k, m), lifted with the (estimated)
    camera, on the Sampson pixel residuals ``e = n.X / g``: each step the smallest eigenvector of
    ``sum w X X^T / g^2`` (g from the current n); from n0 (k, 3) (warm start), or where ``start``
    (k,) from the total-least-squares plane. Least squares (w = 1: the sites are the tracking
    model's inliers, evenly spaced along the curve; any other weighting moves s when the
    calibration is wrong, the residuals being then systematic) or, ``robust``, a batched
    :func:`catavs.image.fit.fit_great_circle_robust` (w Tukey on e, scale
    ``1.4826 median|e - median(e)|``, floor 1e-6 px). Validity and covariance (Huber's formula,
    the classical one for least squares) as the reference.
    Returns (n (k, 3) oriented like n0, cov_s (k, 2, 2), valid (k,))."""
    k, m = mask.shape
    X, ok = camera.lift(P)
    mask = mask & ok
    L = lift_jacobian(np.where(mask[..., None], P, camera.K[:2, 2]).reshape(-1, 2), camera).reshape(k, m, 3, 2)

    def gradient(n: np.ndarray) -> np.ndarray:
        Ln = np.sum(L * n[:, None, :, None], axis=2)
        return np.maximum(np.sqrt(np.sum(Ln * Ln, axis=-1)), 1e-300)

    X = np.where(mask[..., None], X, 0.0)
    n = n0
    if start.any():
        tls = np.linalg.eigh(np.swapaxes(X, 1, 2) @ X)[1][:, :, 0]
        n = np.where(start[:, None], tls * np.where(np.sum(tls * n0, axis=1) < 0, -1.0, 1.0)[:, None], n0)
    median = masked_median(mask)
    for it in range(iterations + 1):
        g = gradient(n)
        e = np.sum(X * n[:, None], axis=-1) / g
        scale = np.maximum(MAD_TO_SIGMA * median(np.abs(e - median(e)[:, None])), MIN_SCALE_PX)
        u2 = (e / (TUKEY_C * scale[:, None])) ** 2
        w = np.where(mask & (u2 < 1.0), (1.0 - u2) ** 2, 0.0) if robust else mask * 1.0
        if it == iterations:
            break
        Xw = X * (w / (g * g))[..., None]
        nn = np.linalg.eigh(np.swapaxes(Xw, 1, 2) @ X)[1][:, :, 0]
        n = nn * np.where(np.sum(nn * n, axis=1) < 0, -1.0, 1.0)[:, None]
    inl = w > 0
    n_in = inl.sum(axis=1)
    lam = np.linalg.eigvalsh(np.swapaxes(X * w[..., None], 1, 2) @ X / np.maximum(w.sum(axis=1), 1e-300)[:, None, None])
    valid = ((n_in >= MIN_INLIERS) & (lam[:, 1] >= 1e-12) & (lam[:, 1] >= MIN_EIG_RATIO * lam[:, 0])
             & (np.abs(n[:, 2]) > DEGENERATE_NZ))
    # covariance: cov_d = kappa (sum_in J J^T)^-1, J = E^T X / g, E a basis of the tangent space at n
    e_ = np.where(np.abs(n[:, :1]) < 0.9, [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]])
    a = cross(n, e_)
    a /= np.sqrt(np.sum(a * a, axis=1, keepdims=True))
    E = np.stack([a, cross(n, a)], axis=2)  # (k, 3, 2)
    J = (X @ E) / g[..., None] * inl[..., None]
    if robust:
        u2 = (e / (TUKEY_C * scale[:, None])) ** 2
        psi, dpsi = inl * e * (1.0 - u2) ** 2, inl * (1.0 - u2) * (1.0 - 5.0 * u2)
    else:
        psi, dpsi = w * e, w * 1.0
    dpsi = np.maximum(np.sum(dpsi, axis=1) / np.maximum(n_in, 1), 1e-3)
    kappa = np.sum(psi * psi, axis=1) / np.maximum(n_in - 2, 1) / dpsi**2
    N = np.swapaxes(J, 1, 2) @ J + (~valid)[:, None, None] * np.eye(2)
    nz = np.where(valid, n[:, 2], 1.0)
    s = n[:, :2] / nz[:, None]
    Jsn = np.concatenate([np.eye(2)[None].repeat(k, 0), -s[:, :, None]], axis=2) / nz[:, None, None]
    M = Jsn @ E
    cov = kappa[:, None, None] * M @ np.linalg.inv(N) @ np.swapaxes(M, 1, 2)
    cov[~valid] = np.nan
    return n, cov, valid
