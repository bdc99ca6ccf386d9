"""Compiled (numba, ``cache=True``) kernels of the moving-edge tracker's sphere model: the same
functions as :mod:`catavs.image.me_core`, same arguments and results, one loop over lines and
sites instead of ~100 small numpy operations per frame (whose dispatch cost dominated).

The numpy functions of :mod:`catavs.image.me_core` stay the reference; ``MEConfig(kernels="numpy")``
selects them. ``tests/test_me_jit.py`` checks that both give the same sites and features on every
built-in scenario (to 1e-9) and kernel by kernel on random cases. The arithmetic follows the
reference operation by operation, float32 where it is float32 (the search's profiles and
responses: the sub-pixel offsets are then identical); the only differences are the order of
summation of reductions and BLAS's fused multiply-adds in the reference's small matrix products
(~1e-16 relative).

The bilinear sampling and the mask correlation stay OpenCV's (``cv2.remap``, ``cv2.filter2D``:
compiled already, and their fixed-point interpolation is what the reference computes): only the
sampling maps, the profile sums and the detection/sub-pixel step around them are compiled here.

:func:`warm_up` compiles (or loads from the cache) every kernel on a tiny case; services call it
before declaring their liveliness (a running loop never waits for the compiler) and report how
long it took.
"""

from __future__ import annotations

import math
import time

import cv2
import numpy as np
from numba import njit

from catavs.camera import UNDISTORT_MAX_ITER, UNDISTORT_TOL, CentralCamera
from catavs.image.fit import MAD_TO_SIGMA, MIN_EIG_RATIO, TUKEY_C
from catavs.lines import DEGENERATE_NZ

TWO_PI = 2.0 * np.pi
_F32_HALF, _F32_TWO, _F32_EPS = np.float32(0.5), np.float32(2.0), np.float32(-1e-3)


_CAMERAS: dict[int, tuple[CentralCamera, tuple]] = {}  # id -> (camera, its scalars): cameras are frozen


def _cam_args(camera: CentralCamera) -> tuple:
    hit = _CAMERAS.get(id(camera))
    if hit is not None and hit[0] is camera:
        return hit[1]
    K = camera.K
    args = (float(K[0, 0]), float(K[0, 1]), float(K[0, 2]), float(K[1, 0]), float(K[1, 1]), float(K[1, 2]),
            float(camera.xi), float(camera.cos_view_limit), float(camera.width_px), float(camera.height_px))
    args = args + _dist_args(camera)
    if len(_CAMERAS) > 64:
        _CAMERAS.clear()
    _CAMERAS[id(camera)] = (camera, args)
    return args


def _dist_args(camera: CentralCamera) -> tuple:
    """(has distortion, k1, k2, p1, p2, r2_max) of the radial-tangential lens model (catavs.camera)."""
    k1, k2, p1, p2 = (float(x) for x in camera.distortion)
    return (bool(camera.has_distortion), k1, k2, p1, p2, float(camera.r2_max))


# --- lens distortion (catavs.camera.CentralCamera.distort / distortion_jacobian / undistort) ---------------
@njit(cache=True, error_model="numpy")
def _distort(x, y, k1, k2, p1, p2):
    r2 = x * x + y * y
    f = 1.0 + r2 * (k1 + k2 * r2)
    return (x * f + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x),
            y * f + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y)


@njit(cache=True, error_model="numpy")
def _distortion_jacobian(x, y, k1, k2, p1, p2):
    r2 = x * x + y * y
    f = 1.0 + r2 * (k1 + k2 * r2)
    g = k1 + 2.0 * k2 * r2
    off = 2.0 * x * y * g + 2.0 * p1 * x + 2.0 * p2 * y
    return (f + 2.0 * x * x * g + 2.0 * p1 * y + 6.0 * p2 * x, off, off,
            f + 2.0 * y * y * g + 6.0 * p1 * y + 2.0 * p2 * x)


@njit(cache=True, error_model="numpy")
def _newton_step(x, y, tx, ty, k1, k2, p1, p2):
    j00, j01, j10, j11 = _distortion_jacobian(x, y, k1, k2, p1, p2)
    dx, dy = _distort(x, y, k1, k2, p1, p2)
    b0, b1 = dx - tx, dy - ty
    det = j00 * j11 - j01 * j10
    return (j11 * b0 - j01 * b1) / det, (j00 * b1 - j10 * b0) / det  # catavs.camera._solve2


@njit(cache=True, error_model="numpy")
def _undistort(xd, yd, k1, k2, p1, p2, r2_max, max_iter, tol):
    """One point of CentralCamera.undistort(strict=False): (x, y, ok); (0, 0, False) where it fails."""
    if not (math.isfinite(xd) and math.isfinite(yd)):
        return 0.0, 0.0, False
    r_lim = math.sqrt(r2_max) * (1.0 - 1e-9) if math.isfinite(r2_max) else np.inf
    x, y = xd, yd
    for _ in range(max_iter):
        s0, s1 = _newton_step(x, y, xd, yd, k1, k2, p1, p2)
        s0 = s0 if math.isfinite(s0) else 0.0
        s1 = s1 if math.isfinite(s1) else 0.0
        x, y = x - s0, y - s1
        if math.isfinite(r_lim):  # keep the iterate inside the invertible region
            r = math.sqrt(x * x + y * y)
            if r > r_lim:
                fac = r_lim / max(r, 1e-300)
                x, y = x * fac, y * fac
        if s0 * s0 + s1 * s1 < 1e-30:
            break
    e0, e1 = _newton_step(x, y, xd, yd, k1, k2, p1, p2)
    ok = math.sqrt(e0 * e0 + e1 * e1) <= tol and x * x + y * y < r2_max
    return (x, y, True) if ok else (0.0, 0.0, False)


# --- resampling -------------------------------------------------------------------------------------
@njit(cache=True)
def _sample_arcs(a, b, arcs, step_px, dense, k00, k01, k02, k10, k11, k12, xi, cos_lim, width, height,
                 has_d, d_k1, d_k2, d_p1, d_p2, r2_max):
    k = a.shape[0]
    half_u, half_v = 0.5 * (width - 1.0), 0.5 * (height - 1.0)
    uv = np.empty((k, dense, 2))
    ok = np.empty((k, dense), np.bool_)
    psi = np.empty((k, dense))
    dpsi = np.empty(k)
    for i in range(k):
        dpsi[i] = (arcs[i, 1] - arcs[i, 0]) / (dense - 1)
        for j in range(dense):
            p = arcs[i, 0] + j * dpsi[i]
            psi[i, j] = p
            c, s = math.cos(p), math.sin(p)
            X0 = c * a[i, 0] + s * b[i, 0]
            X1 = c * a[i, 1] + s * b[i, 1]
            Z = c * a[i, 2] + s * b[i, 2]
            vis = Z > cos_lim + 1e-12
            den = Z + xi if vis else 1.0
            x, y = X0 / den, X1 / den
            if has_d:  # me_core.project_in_image: distorted where invertible
                vis = vis and x * x + y * y < r2_max
                if not vis:
                    x, y = 0.0, 0.0
                x, y = _distort(x, y, d_k1, d_k2, d_p1, d_p2)
            if k01 == 0.0:
                u, v = x * k00 + k02, y * k11 + k12
            else:
                u, v = x * k00 + y * k01 + k02, x * k10 + y * k11 + k12
            uv[i, j, 0], uv[i, j, 1] = u, v
            ok[i, j] = vis and abs(u - half_u) <= half_u and abs(v - half_v) <= half_v
    seg = np.empty((k, dense - 1))
    cum = np.empty((k, dense - 1))
    length = np.empty(k)
    count = np.zeros(k, np.int64)
    for i in range(k):
        acc = 0.0
        for j in range(dense - 1):
            du, dv = uv[i, j + 1, 0] - uv[i, j, 0], uv[i, j + 1, 1] - uv[i, j, 1]
            sg = math.hypot(du, dv) if (ok[i, j + 1] and ok[i, j]) else 0.0
            seg[i, j] = sg
            acc += sg
            cum[i, j] = acc
        length[i] = acc
        if acc >= step_px:
            count[i] = int(acc // step_px) + 1
    lmax = length.max()
    total = count.sum()
    sites, normals = np.empty((total, 2)), np.empty((total, 2))
    line, psis, speed = np.empty(total, np.int64), np.empty(total), np.empty(total)
    q = 0
    for i in range(k):
        big = i * (lmax + step_px + 1.0)
        off = 0.5 * (length[i] % step_px) + big
        c = 0
        for p in range(count[i]):
            x = p * step_px + off
            while c < dense - 1 and cum[i, c] + big <= x:  # searchsorted, side="right"
                c += 1
            cc = min(c, dense - 2)
            sg = max(seg[i, cc], 1e-12)
            frac = min(max((x - (cum[i, cc] + big)) / sg + 1.0, 0.0), 1.0)
            du, dv = uv[i, cc + 1, 0] - uv[i, cc, 0], uv[i, cc + 1, 1] - uv[i, cc, 1]
            sites[q, 0], sites[q, 1] = uv[i, cc, 0] + frac * du, uv[i, cc, 1] + frac * dv
            normals[q, 0], normals[q, 1] = -dv / sg, du / sg
            line[q] = i
            psis[q] = psi[i, cc] + frac * dpsi[i]
            speed[q] = sg / max(dpsi[i], 1e-12)
            q += 1
    return sites, normals, line, psis, speed


def sample_arcs(camera: CentralCamera, a: np.ndarray, b: np.ndarray, arcs: np.ndarray, step_px: float,
                dense: int = 128):
    """:func:`catavs.image.me_core.sample_arcs`, compiled (lens distortion included)."""
    if a.shape[0] == 0:
        return np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0, int), np.zeros(0), np.zeros(0)
    return _sample_arcs(np.ascontiguousarray(a, float), np.ascontiguousarray(b, float),
                        np.ascontiguousarray(arcs, float), float(step_px), int(dense), *_cam_args(camera))


@njit(cache=True)
def _mod2pi(x):
    return np.remainder(x, TWO_PI)  # numpy's semantics (np.mod)


@njit(cache=True)
def _inlier_arcs(psi, speed, inl, margin_px):
    k, m = inl.shape
    out = np.empty((k, 2))
    ps = np.empty(m)
    for i in range(k):
        key = np.empty(m)
        for j in range(m):
            key[j] = _mod2pi(psi[i, j]) if inl[i, j] else np.inf
        order = np.argsort(key)
        cnt = 0
        for j in range(m):
            cnt += inl[i, j]
        first = _mod2pi(psi[i, order[0]]) + TWO_PI
        for j in range(m):
            ps[j] = _mod2pi(psi[i, order[j]]) if j < cnt else first
        g, gmax = 0, -np.inf
        for j in range(m):
            gap = (ps[j + 1] if j + 1 < m else first) - ps[j]
            if gap > gmax:
                g, gmax = j, gap
        i0 = (g + 1) % max(cnt, 1)
        p0 = ps[i0] - margin_px / max(speed[i, order[i0]], 1e-3)
        p1 = ps[g] + TWO_PI * (i0 > g) + margin_px / max(speed[i, order[g]], 1e-3)
        if gmax < 3.0 * (TWO_PI - gmax) / max(cnt - 1, 1) or p1 - p0 >= TWO_PI:
            out[i, 0], out[i, 1] = 0.0, TWO_PI
        else:
            out[i, 0], out[i, 1] = p0, p1
    return out


def inlier_arcs(psi: np.ndarray, speed: np.ndarray, inl: np.ndarray, margin_px: float) -> np.ndarray:
    """:func:`catavs.image.me_core.inlier_arcs`, compiled."""
    return _inlier_arcs(np.ascontiguousarray(psi, float), np.ascontiguousarray(speed, float),
                        np.ascontiguousarray(inl, np.bool_), float(margin_px))


@njit(cache=True)
def _scatter_sites(P, off, Nr, resp, found, psi, speed, line, k):
    N = line.shape[0]
    count = np.zeros(k, np.int64)
    for q in range(N):
        count[line[q]] += 1
    m = 1
    for i in range(k):
        m = max(m, count[i])
    D = np.zeros((k, m, 6))
    start, prev = 0, -1
    for q in range(N):
        i = line[q]
        if i != prev:
            start, prev = q, i
        j = q - start
        D[i, j, 0] = P[q, 0] + off[q] * Nr[q, 0]
        D[i, j, 1] = P[q, 1] + off[q] * Nr[q, 1]
        D[i, j, 2] = resp[q]
        D[i, j, 3] = 1.0 if found[q] else 0.0
        D[i, j, 4] = psi[q]
        D[i, j, 5] = speed[q]
    return D, count


def scatter_sites(P, off, Nr, resp, found, psi, speed, line, k):
    """:func:`catavs.image.me_core.scatter_sites`, compiled."""
    return _scatter_sites(np.ascontiguousarray(P, float), np.ascontiguousarray(off, float),
                          np.ascontiguousarray(Nr, float), np.ascontiguousarray(resp, float),
                          np.ascontiguousarray(found, np.bool_), np.ascontiguousarray(psi, float),
                          np.ascontiguousarray(speed, float), np.ascontiguousarray(line, np.int64), int(k))


# --- the search along the normals ----------------------------------------------------------------------
@njit(cache=True)
def _maps(sites, normals, j, t):
    N, T, J = sites.shape[0], t.shape[0], j.shape[0]
    mx, my = np.empty((N * T, J), np.float32), np.empty((N * T, J), np.float32)
    for n in range(N):
        sx, sy = np.float32(sites[n, 0]), np.float32(sites[n, 1])
        nx, ny = np.float32(normals[n, 0]), np.float32(normals[n, 1])
        for a in range(T):
            r = n * T + a
            for b in range(J):
                mx[r, b] = sx + j[b] * nx - t[a] * ny
                my[r, b] = sy + j[b] * ny + t[a] * nx
    return mx, my


@njit(cache=True)
def _profiles(vals, N, T):
    J = vals.shape[1]
    prof = np.empty((N, J), np.float32)
    for n in range(N):
        for b in range(J):
            acc = np.float32(vals[n * T, b])
            for a in range(1, T):
                acc += np.float32(vals[n * T + a, b])
            prof[n, b] = acc
    return prof


@njit(cache=True)
def _detect(r0, r1, two, ranges, rmax, H):
    N = r0.shape[0]
    W = 2 * rmax + 1
    off, score_out = np.empty(N), np.empty(N)
    smooth = np.empty(W, np.float32)
    half, f2, eps = np.float32(0.5), np.float32(2.0), np.float32(-1e-3)
    for n in range(N):
        best, bs = 0, -np.inf
        for c in range(W):
            a = r0[n, H + c]
            if two:
                b = r1[n, H + c]
                smooth[c] = half * (a + b)
                sc = min(a, b)
            else:
                smooth[c] = abs(a)
                sc = abs(a)
            if abs(c - rmax) > ranges[n]:
                sc = -np.inf
            if sc > bs or (c == 0):
                best, bs = c, sc
        i = min(max(best, 1), W - 2)
        rm, rz, rp = smooth[i - 1], smooth[i], smooth[i + 1]
        den = rm - f2 * rz + rp
        delta = np.float32(0.0)
        if den < eps and i == best:
            delta = min(max(half * (rm - rp) / min(den, eps), -half), half)
        off[n] = (best - rmax) + np.float64(delta)
        score_out[n] = np.float64(bs)
    return off, score_out


def search_sites(image: np.ndarray, sites: np.ndarray, normals: np.ndarray, ranges: np.ndarray,
                 kern: np.ndarray, tangent_offsets_px) -> tuple[np.ndarray, np.ndarray]:
    """:func:`catavs.image.me_core.search_sites`: maps, profile sums and the detection compiled,
    the sampling (``cv2.remap``) and the mask correlation (``cv2.filter2D``) OpenCV's, as there."""
    H, rmax, N = kern.shape[1] // 2, int(ranges.max(initial=0)), sites.shape[0]
    if N == 0:
        return np.zeros(0), np.zeros(0)
    j = np.arange(-(rmax + H), rmax + H + 1, dtype=np.float32)
    t = np.asarray(tangent_offsets_px, dtype=np.float32)
    mx, my = _maps(np.ascontiguousarray(sites, float), np.ascontiguousarray(normals, float), j, t)
    vals = cv2.remap(image, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    prof = _profiles(vals, N, t.size)
    resp = [cv2.filter2D(prof, -1, kk[None, :] / t.size, anchor=(H, 0)) for kk in kern]
    return _detect(resp[0], resp[-1], len(resp) == 2, np.ascontiguousarray(ranges, np.int64), rmax, H)


# --- lifting and the robust fit ---------------------------------------------------------------------------
@njit(cache=True)
def _lift_with_gradient(P, n, ki00, ki01, ki02, ki10, ki11, ki12, xi, cos_lim, has_d, d_k1, d_k2, d_p1, d_p2,
                        r2_max, max_iter, tol):
    k, m = P.shape[0], P.shape[1]
    X, g, ok = np.empty((k, m, 3)), np.empty((k, m)), np.empty((k, m), np.bool_)
    for i in range(k):
        for j in range(m):
            x = P[i, j, 0] * ki00 + P[i, j, 1] * ki01 + ki02
            y = P[i, j, 0] * ki10 + P[i, j, 1] * ki11 + ki12
            undist = True
            if has_d:  # sites undistorted before lifting
                x, y, undist = _undistort(x, y, d_k1, d_k2, d_p1, d_p2, r2_max, max_iter, tol)
            r2 = x * x + y * y
            q = math.sqrt(1.0 + (1.0 - xi * xi) * r2)
            eta = (xi + q) / (1.0 + r2)
            X[i, j, 0], X[i, j, 1], X[i, j, 2] = eta * x, eta * y, eta - xi
            dot = ((1.0 - xi * xi) / q - 2.0 * eta) / (1.0 + r2) * ((x * n[i, 0] + y * n[i, 1]) + n[i, 2])
            t0, t1 = eta * n[i, 0] + dot * x, eta * n[i, 1] + dot * y
            if has_d:  # chain rule through the undistortion: (d xy_d / d xy)^-1
                j00, j01, j10, j11 = _distortion_jacobian(x, y, d_k1, d_k2, d_p1, d_p2)
                det = j00 * j11 - j01 * j10
                t0, t1 = (t0 * j11 - t1 * j10) / det, (-t0 * j01 + t1 * j00) / det
            gu, gv = t0 * ki00 + t1 * ki10, t0 * ki01 + t1 * ki11
            g[i, j] = max(math.sqrt(gu * gu + gv * gv), 1e-300)
            ok[i, j] = X[i, j, 2] > cos_lim + 1e-12 and undist
    return X, g, ok


def lift_with_gradient(camera: CentralCamera, P: np.ndarray, n: np.ndarray):
    """:func:`catavs.image.me_core.lift_with_gradient`, compiled (lens distortion included: the
    sites undistorted by the same Newton iterations as :meth:`CentralCamera.undistort`)."""
    Ki = camera.K_inv
    return _lift_with_gradient(np.ascontiguousarray(P, float), np.ascontiguousarray(n, float), Ki[0, 0], Ki[0, 1],
                               Ki[0, 2], Ki[1, 0], Ki[1, 1], Ki[1, 2], float(camera.xi), float(camera.cos_view_limit),
                               *_dist_args(camera), UNDISTORT_MAX_ITER, UNDISTORT_TOL)


@njit(cache=True)
def _masked_median(v, mask, buf):
    m, c = v.shape[0], 0
    for j in range(m):
        buf[j] = v[j] if mask[j] else 1e30
        c += mask[j]
    srt = np.sort(buf)
    c = max(c, 1)
    return 0.5 * (srt[(c - 1) // 2] + srt[c // 2])


@njit(cache=True, inline="always")
def _centred_residuals(e, mask, buf, centre, out):
    """The residuals of an IRLS iteration: ``out`` = e minus its masked median when ``centre`` (the
    first iteration of a robust fit started off the curve), else e."""
    if centre:
        med = _masked_median(e, mask, buf)
        for j in range(e.shape[0]):
            out[j] = e[j] - med
    else:
        for j in range(e.shape[0]):
            out[j] = e[j]


@njit(cache=True)
def _fit_batched(X, g, mask, n0, ab, iterations, min_scale_px, tukey_c, mad, min_eig, nz_min):
    k, m = mask.shape
    n_out, cov, inl = np.empty((k, 3)), np.empty((k, 2, 2)), np.zeros((k, m), np.bool_)
    rms, valid = np.empty(k), np.zeros(k, np.bool_)
    J, e, c, w, buf = np.empty((m, 2)), np.empty(m), np.empty(m), np.empty(m), np.empty(m)
    for i in range(k):
        for j in range(m):
            for q in range(2):
                J[j, q] = (X[i, j, 0] * ab[i, 0, q] + X[i, j, 1] * ab[i, 1, q] + X[i, j, 2] * ab[i, 2, q]) / g[i, j]
        n = n0[i].copy()
        for it in range(iterations + 1):
            for j in range(m):
                e[j] = (X[i, j, 0] * n[0] + X[i, j, 1] * n[1] + X[i, j, 2] * n[2]) / g[i, j]
            _centred_residuals(e, mask[i], buf, it == 0, c)
            for j in range(m):
                buf[j] = abs(c[j])
            scale = max(mad * _masked_median(buf.copy(), mask[i], buf), 1.0 if it == 0 else min_scale_px)
            for j in range(m):
                u = c[j] / (tukey_c * scale)
                u2 = u * u
                w[j] = (1.0 - u2) ** 2 if (mask[i, j] and u2 < 1.0) else 0.0
            if it == iterations:
                break
            a00 = a01 = a10 = a11 = b0 = b1 = 0.0
            for j in range(m):
                w0, w1 = J[j, 0] * w[j], J[j, 1] * w[j]
                a00 += w0 * J[j, 0]
                a01 += w0 * J[j, 1]
                a10 += w1 * J[j, 0]
                a11 += w1 * J[j, 1]
                b0 += w0 * e[j]
                b1 += w1 * e[j]
            det = a00 * a11 - a01 * a01
            den = det if det > 0 else np.inf
            d0, d1 = (a11 * b0 - a10 * b1) / den, (-a01 * b0 + a00 * b1) / den
            s2 = 0.0
            for r in range(3):
                n[r] = n[r] - (ab[i, r, 0] * d0 + ab[i, r, 1] * d1)
                s2 += n[r] * n[r]
            nn = math.sqrt(s2)
            for r in range(3):
                n[r] /= nn
        n_in, sw, sres, e2 = 0, 0.0, 0.0, 0.0
        c00 = c01 = c11 = 0.0
        n00 = n01 = n10 = n11 = 0.0
        for j in range(m):
            x0 = X[i, j, 0] * ab[i, 0, 0] + X[i, j, 1] * ab[i, 1, 0] + X[i, j, 2] * ab[i, 2, 0]
            x1 = X[i, j, 0] * ab[i, 0, 1] + X[i, j, 1] * ab[i, 1, 1] + X[i, j, 2] * ab[i, 2, 1]
            c00 += x0 * w[j] * x0
            c01 += x0 * w[j] * x1
            c11 += x1 * w[j] * x1
            sw += w[j]
            eg = e[j] * g[i, j]
            sres += w[j] * (eg * eg)
            if w[j] > 0:
                inl[i, j] = True
                n_in += 1
                e2 += e[j] * e[j]
                n00 += J[j, 0] * J[j, 0]
                n01 += J[j, 0] * J[j, 1]
                n10 += J[j, 1] * J[j, 0]
                n11 += J[j, 1] * J[j, 1]
        lam1 = 0.5 * (c00 + c11) - math.hypot(0.5 * (c00 - c11), c01)
        spread = lam1 > max(1e-12 * sw, min_eig * sres)
        ok = abs(n[2]) > nz_min and n_in >= 5 and spread
        if not ok:
            n00 += 1.0
            n11 += 1.0
        det = n00 * n11 - n01 * n01
        E = np.empty((3, 2))
        for q in range(2):
            nab = n[0] * ab[i, 0, q] + n[1] * ab[i, 1, q] + n[2] * ab[i, 2, q]
            for r in range(3):
                E[r, q] = ab[i, r, q] - n[r] * nab
        nz = n[2] if ok else 1.0
        M = np.empty((2, 2))
        for r in range(2):
            for q in range(2):
                M[r, q] = (E[r, q] - n[r] / nz * E[2, q]) / nz
        f = e2 / max(n_in - 2, 1) / det
        adj00, adj01, adj10, adj11 = n11, -n10, -n01, n00
        for r in range(2):
            for q in range(2):  # ((f M) adj) M^T, the reference's order
                t0 = (f * M[r, 0]) * adj00 + (f * M[r, 1]) * adj10
                t1 = (f * M[r, 0]) * adj01 + (f * M[r, 1]) * adj11
                cov[i, r, q] = t0 * M[q, 0] + t1 * M[q, 1] if ok else np.nan
        n_out[i] = n
        rms[i] = math.sqrt(e2 / max(n_in, 1))
        valid[i] = ok
    return n_out, cov, inl, rms, valid


def fit_batched(X: np.ndarray, g: np.ndarray, mask: np.ndarray, n0: np.ndarray, ab: np.ndarray,
                iterations: int = 2, min_scale_px: float = 0.1):
    """:func:`catavs.image.me_core.fit_batched`, compiled."""
    return _fit_batched(np.ascontiguousarray(X, float), np.ascontiguousarray(g, float),
                        np.ascontiguousarray(mask, np.bool_), np.ascontiguousarray(n0, float),
                        np.ascontiguousarray(ab, float), int(iterations), float(min_scale_px), TUKEY_C,
                        MAD_TO_SIGMA, MIN_EIG_RATIO, DEGENERATE_NZ)


def warm_up() -> float:
    """Compile (or load from numba's cache) every kernel on a tiny case; seconds it took."""
    t0 = time.perf_counter()
    cam = CentralCamera.from_generalized_focal(1.0, 161.0, 161.0, 320.0, 240.0, 640, 480)
    n = np.array([[0.3, 0.1, 0.95]])
    n /= np.linalg.norm(n)
    a = np.array([[0.0, 0.995, -0.1]])
    a -= n * (a @ n.T)
    a /= np.linalg.norm(a)
    b = np.cross(n, a)
    for kernel_args in ((cam, a, b, np.array([[0.0, TWO_PI]]), 10.0, 128),):
        p, nr, line, psi, speed = sample_arcs(*kernel_args)
    image = np.zeros((480, 640), np.uint8)
    from catavs.image.me_core import mask_kernel

    for mask in ("ridge", "edge"):
        search_sites(image, p, nr, np.full(line.size, 4), mask_kernel(mask, 4.0), (-2.0, 0.0, 2.0))
    X, g, ok = lift_with_gradient(cam, p[None], n)
    fit_batched(X, g, ok, n, np.stack([a, b], axis=2))
    inlier_arcs(psi[None], speed[None], ok, 20.0)
    scatter_sites(p, np.zeros(line.size), nr, np.zeros(line.size), np.ones(line.size, bool), psi, speed, line, 1)
    for mask in ("ridge", "edge"):  # the fused frame of the sphere model (MultiLineTracker.track)
        D, _, _, F, nf, cov, inl, rms, okf = track_sphere_frame(
            image, SearchPlan(mask_kernel(mask, 4.0), (-2.0, 0.0, 2.0)), (p, nr, line, psi, speed),
            np.full(line.size, 4), 1, cam, np.zeros(1), n, a, b, 20.0, 0.3, 2, 0.1)
        update_sphere_state(D, F, nf, cov, inl, rms, okf, n, a, np.ones(1, bool), 8, 3.0, 20.0)
    from catavs.image import me_conic_jit  # the pixel-conic model's kernels

    me_conic_jit.warm_up()
    return time.perf_counter() - t0


# --- one frame of the sphere model, fused (MultiLineTracker.track's compiled path) ----------------------
@njit(cache=True)
def _measure_fit(P, Nr, line, psi, speed, k, r0, r1, two, ranges, rmax, H, ref, thr, lr, n0, a, b,
                 ki00, ki01, ki02, ki10, ki11, ki12, xi, cos_lim, has_d, d_k1, d_k2, d_p1, d_p2, r2_max, max_iter,
                 tol, iterations, min_scale_px, tukey_c, mad, min_eig, nz_min):
    off, resp = _detect(r0, r1, two, ranges, rmax, H)
    N = line.shape[0]
    found = np.empty(N, np.bool_)
    for q in range(N):
        found[q] = resp[q] >= thr and resp[q] >= lr * ref[line[q]]
    D, count = _scatter_sites(P, off, Nr, resp, found, psi, speed, line, k)
    m = D.shape[1]
    Pf = np.empty((k, m, 2))
    for i in range(k):
        for j in range(m):
            Pf[i, j, 0], Pf[i, j, 1] = D[i, j, 0], D[i, j, 1]
    X, g, F = _lift_with_gradient(Pf, n0, ki00, ki01, ki02, ki10, ki11, ki12, xi, cos_lim, has_d, d_k1, d_k2, d_p1,
                                  d_p2, r2_max, max_iter, tol)
    for i in range(k):
        for j in range(m):
            F[i, j] = F[i, j] and D[i, j, 3] > 0
    ab = np.empty((k, 3, 2))
    for i in range(k):
        for r in range(3):
            ab[i, r, 0], ab[i, r, 1] = a[i, r], b[i, r]
    n, cov, inl, rms, ok = _fit_batched(X, g, F, n0, ab, iterations, min_scale_px, tukey_c, mad, min_eig, nz_min)
    return D, count, Pf, F, n, cov, inl, rms, ok


@njit(cache=True)
def _update(D, F, n, cov, inl, rms, ok, n_prev, a_prev, lost_prev, min_sites, max_rms, margin_px, nz_tol):
    k, m = inl.shape
    n_new, a_new, b_new = np.empty((k, 3)), np.empty((k, 3)), np.empty((k, 3))
    n_out, s_out, cov_out = np.empty((k, 3)), np.empty((k, 2)), np.empty((k, 2, 2))
    status, n_found, n_in = np.empty(k, np.int64), np.zeros(k, np.int64), np.zeros(k, np.int64)
    ref, mean_resp, rms_out = np.empty(k), np.empty(k), np.empty(k)
    okf = np.empty(k, np.bool_)
    psi, speed, inl2 = np.empty((k, m)), np.empty((k, m)), np.empty((k, m), np.bool_)
    buf, R = np.empty(m), np.empty(m)
    for i in range(k):
        if n[i, 0] * n_prev[i, 0] + n[i, 1] * n_prev[i, 1] + n[i, 2] * n_prev[i, 2] < 0:  # continuity of n
            for r in range(3):
                n[i, r] = -n[i, r]
        sr = 0.0
        for j in range(m):
            n_in[i] += inl[i, j]
            n_found[i] += F[i, j]
            sr += inl[i, j] * D[i, j, 2]
        o = ok[i] and n_in[i] >= min_sites and rms[i] <= max_rms
        okf[i] = o
        status[i] = o * (1 + lost_prev[i])
        for r in range(3):
            n_new[i, r] = n[i, r] if o else n_prev[i, r]
        d = n_new[i, 0] * a_prev[i, 0] + n_new[i, 1] * a_prev[i, 1] + n_new[i, 2] * a_prev[i, 2]
        a0, a1, a2 = a_prev[i, 0] - n_new[i, 0] * d, a_prev[i, 1] - n_new[i, 1] * d, a_prev[i, 2] - n_new[i, 2] * d
        nrm = math.sqrt(a0 * a0 + a1 * a1 + a2 * a2)
        a0, a1, a2 = a0 / nrm, a1 / nrm, a2 / nrm
        a_new[i, 0], a_new[i, 1], a_new[i, 2] = a0, a1, a2
        u0, u1, u2 = n_new[i, 0], n_new[i, 1], n_new[i, 2]
        b_new[i, 0], b_new[i, 1], b_new[i, 2] = u1 * a2 - u2 * a1, u2 * a0 - u0 * a2, u0 * a1 - u1 * a0
        for j in range(m):
            psi[i, j], speed[i, j] = D[i, j, 4], D[i, j, 5]
            inl2[i, j] = inl[i, j] or not o
            R[j] = D[i, j, 2]
        ref[i] = _masked_median(R, inl[i], buf) if o else 0.0
        sgn = -1.0 if n[i, 2] < 0 else 1.0
        for r in range(3):
            n_out[i, r] = sgn * n[i, r] if o else np.nan
        if o and abs(n_out[i, 2]) > nz_tol:
            s_out[i, 0], s_out[i, 1] = n_out[i, 0] / n_out[i, 2], n_out[i, 1] / n_out[i, 2]
        else:
            s_out[i, 0], s_out[i, 1] = np.nan, np.nan
        for r in range(2):
            for q in range(2):
                cov_out[i, r, q] = cov[i, r, q] if o else np.nan
        mean_resp[i] = sr / max(n_in[i], 1) if o else np.nan
        rms_out[i] = rms[i] if o else np.nan
    arcs = _inlier_arcs(psi, speed, inl2, margin_px)
    for i in range(k):
        if not okf[i]:
            arcs[i, 0], arcs[i, 1] = 0.0, TWO_PI
    return (n_new, a_new, b_new, arcs, ref, okf, status, n_out, s_out, cov_out, n_found, n_in, mean_resp, rms_out)


class SearchPlan:
    """What :func:`search_sites` recomputes every frame, prepared once per tracker: the masks scaled
    by 1 / T and the sampling offsets along the normal for each search half-range."""

    def __init__(self, kern: np.ndarray, tangent_offsets_px):
        self.H = kern.shape[1] // 2
        self.t = np.asarray(tangent_offsets_px, dtype=np.float32)
        self.kks = [kk[None, :] / self.t.size for kk in kern]
        self._j: dict[int, np.ndarray] = {}

    def j(self, rmax: int) -> np.ndarray:
        hit = self._j.get(rmax)
        if hit is None:
            hit = self._j[rmax] = np.arange(-(rmax + self.H), rmax + self.H + 1, dtype=np.float32)
        return hit


def track_sphere_frame(image: np.ndarray, plan: SearchPlan, flat: tuple, ranges: np.ndarray, k: int,
                       camera: CentralCamera, ref: np.ndarray, n0: np.ndarray, a: np.ndarray, b: np.ndarray,
                       threshold: float, likelihood_ratio: float, iterations: int, min_scale_px: float):
    """The search (:func:`search_sites`), likelihood test, scatter (:func:`scatter_sites`), lifting
    (:func:`lift_with_gradient`) and batched fit (:func:`fit_batched`) of one frame of the sphere
    model in two compiled calls around OpenCV's ``remap``/``filter2D`` (the same arithmetic as those
    kernels, hence as the reference), lens distortion included. Returns (D (k, m, 6), count (k,),
    Pf (k, m, 2) px, F (k, m), n (k, 3), cov (k, 2, 2), inl (k, m), rms (k,) px, ok (k,))."""
    P, Nr, line, psi, speed = flat
    N = line.shape[0]
    rmax = int(ranges.max(initial=0))
    H = plan.H
    if N:
        mx, my = _maps(P, Nr, plan.j(rmax), plan.t)
        vals = cv2.remap(image, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        prof = _profiles(vals, N, plan.t.size)
        resp = [cv2.filter2D(prof, -1, kk, anchor=(H, 0)) for kk in plan.kks]
    else:
        resp = [np.zeros((0, 2 * (rmax + H) + 1), np.float32)]
    Ki = camera.K_inv
    return _measure_fit(P, Nr, line, psi, speed, k, resp[0], resp[-1], len(resp) == 2, ranges, rmax, H, ref,
                        float(threshold), float(likelihood_ratio), n0, a, b, Ki[0, 0], Ki[0, 1], Ki[0, 2], Ki[1, 0],
                        Ki[1, 1], Ki[1, 2], float(camera.xi), float(camera.cos_view_limit), *_dist_args(camera),
                        UNDISTORT_MAX_ITER, UNDISTORT_TOL, int(iterations),
                        float(min_scale_px), TUKEY_C, MAD_TO_SIGMA, MIN_EIG_RATIO, DEGENERATE_NZ)


def update_sphere_state(D, F, n, cov, inl, rms, ok, n_prev, a_prev, lost_prev, min_sites: int, max_rms_px: float,
                        margin_px: float):
    """The end of :meth:`catavs.image.me.MultiLineTracker.track` (sphere model), compiled: continuity
    of n, the validity tests, the minimal rotation of (a, b), the inlier arcs (:func:`inlier_arcs`),
    the median responses and the reported s (eq. (6)), n, cov, counts, mean responses and rms.
    Returns (n, a, b, arcs, ref, ok, status index, n_out, s, cov_s, n_found, n_inliers,
    mean_response, rms_px)."""
    return _update(D, F, n, cov, inl, rms, ok, n_prev, a_prev, lost_prev, int(min_sites), float(max_rms_px),
                   float(margin_px), DEGENERATE_NZ)
