"""Compiled (numba, ``cache=True``) sensor noise of the renderer, pixel-identical to OpenCV's.

:func:`add_randn_noise_u8` adds to an 8-bit image (H, W), in place, the very noise
``cv2.setRNGSeed(seed); cv2.randn(f32, 0, sigma); np.rint(f32); cv2.add(img, f32, dtype=CV_8U)``
gives (the default noise of :func:`catavs.image.render.render`), in one pass and without the
float32 buffer: the same generator, the same draws, the same float32 arithmetic, the same rounding
(half to even) and saturation. ``tests/test_render_jit.py`` compares it with that OpenCV path byte
for byte on many frames, seeds and sigmas.

The generator is OpenCV's ``cv::RNG``: a 64-bit multiply-with-carry,
``state' = (state mod 2^32) * 4164903690 + floor(state / 2^32)``, seeded with the seed itself
(``0xFFFFFFFF`` for seed 0), and its normal deviates are Marsaglia and Tsang's ziggurat ("The
Ziggurat Method for Generating Random Variables", J. Stat. Softw. 5(8), 2000) on 128 strips with
OpenCV's tables and float32 arithmetic (``cv::RNG::fill`` with ``NORMAL``, 32-bit float output,
then ``x * sigma + 0`` in float32). The tables are built once, in double precision, with the
platform's ``exp``/``log``/``sqrt`` (Python's ``math``, the C library OpenCV calls too).

:func:`warm_up` compiles (or loads from the cache) the kernel; the camera service calls it before
it declares its liveliness token, so no frame waits for a compilation.
"""

from __future__ import annotations

import math
import time

import numpy as np
from numba import njit

_MWC_A = np.uint64(4164903690)
_LOW32 = np.uint64(0xFFFFFFFF)
_FLT_MIN = np.float32(1.1754943508222875e-38)
_TAIL_R = np.float32(3.442620)  # the start of the ziggurat's right tail
_INV_TAIL_R = 0.2904764  # 1 / r, double (as OpenCV multiplies it)
_TWO31 = 2**31
_TWO_M32 = np.float32(2.3283064365386962890625e-10)  # 2^-32


def _ziggurat_tables() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(kn uint32, wn float32, fn float32) (128,): OpenCV's ziggurat tables for N(0, 1)."""
    m1 = 2147483648.0
    dn = tn = 3.442619855899
    vn = 9.91256303526217e-3
    kn = np.zeros(128, np.uint32)
    wn = np.zeros(128, np.float32)
    fn = np.zeros(128, np.float32)
    q = vn / math.exp(-0.5 * dn * dn)
    kn[0] = int((dn / q) * m1)
    kn[1] = 0
    wn[0] = np.float32(q / m1)
    wn[127] = np.float32(dn / m1)
    fn[0] = 1.0
    fn[127] = np.float32(math.exp(-0.5 * dn * dn))
    for i in range(126, 0, -1):
        dn = math.sqrt(-2.0 * math.log(vn / dn + math.exp(-0.5 * dn * dn)))
        kn[i + 1] = int((dn / tn) * m1)
        tn = dn
        fn[i] = np.float32(math.exp(-0.5 * dn * dn))
        wn[i] = np.float32(dn / m1)
    return kn, wn, fn


_KN, _WN, _FN = _ziggurat_tables()


@njit(cache=True, nogil=True)
def _next(t):  # pragma: no cover (compiled)
    """One step of OpenCV's multiply-with-carry generator (uint64 state)."""
    return (t & _LOW32) * _MWC_A + (t >> np.uint64(32))


@njit(cache=True, nogil=True)
def _reject(hz, iz, t, kn, wn, fn):  # pragma: no cover (compiled)
    """The ziggurat's slow path after the draw ``hz`` (strip ``iz``) failed the box test: the
    tail (strip 0) or the wedge test, then new draws until one is accepted; (x float32, state)."""
    while True:
        if iz == 0:  # the base strip: the tail beyond r
            while True:
                x = np.float32(np.uint32(t & _LOW32)) * _TWO_M32
                t = _next(t)
                y = np.float32(np.uint32(t & _LOW32)) * _TWO_M32
                t = _next(t)
                x = np.float32(-np.float64(math.log(x + _FLT_MIN)) * _INV_TAIL_R)
                y = np.float32(-math.log(y + _FLT_MIN))
                if not (y + y < x * x):
                    break
            return (_TAIL_R + x if hz > 0 else -_TAIL_R - x), t
        x = np.float32(hz) * wn[iz]
        y = np.float32(np.uint32(t & _LOW32)) * _TWO_M32  # a wedge of strip iz
        t = _next(t)
        xd = np.float64(x)
        if np.float64(fn[iz] + y * (fn[iz - 1] - fn[iz])) < math.exp(-0.5 * xd * xd):
            return x, t
        lo = np.int64(t & _LOW32)  # a new draw
        hz = (lo ^ _TWO31) - _TWO31
        t = _next(t)
        iz = hz & 127
        sgn = hz >> 63
        if (hz ^ sgn) - sgn < np.int64(kn[iz]):
            return np.float32(hz) * wn[iz], t


@njit(cache=True, nogil=True)
def _ziggurat_block(out, t, kn, wn, fn):  # pragma: no cover (compiled)
    """out (n,) float32 <- n N(0, 1) ziggurat draws from the state t; returns the state."""
    for i in range(out.size):
        lo = np.int64(t & _LOW32)
        hz = (lo ^ _TWO31) - _TWO31  # the low 32 bits as a signed int32 (no branch)
        t = _next(t)
        iz = hz & 127
        sgn = hz >> 63
        if (hz ^ sgn) - sgn < np.int64(kn[iz]):  # |hz| inside the strip's box (~99 %)
            out[i] = np.float32(hz) * wn[iz]
        else:
            out[i], t = _reject(hz, iz, t, kn, wn, fn)
    return t


@njit(cache=True, nogil=True)
def _add_rounded(img, z, s):  # pragma: no cover (compiled)
    """img (n,) uint8 <- saturate(img + rint(float32(z * s))), z (n,) float32 (cv2.add's rounding
    and saturation: the sum is an integer, exact in float32)."""
    for i in range(img.size):
        v = np.float32(img[i]) + np.rint(z[i] * s)
        img[i] = np.uint8(min(max(v, np.float32(0.0)), np.float32(255.0)))


@njit(cache=True, nogil=True)
def _add_randn_kernel(img, state, sigma, kn, wn, fn):  # pragma: no cover (compiled)
    """img (N,) uint8 += rint(float32(z * sigma)), saturated, z the ziggurat's N(0, 1) draws from
    the MWC ``state`` (uint64), made in blocks of 1024; returns the final state."""
    s = np.float32(sigma)
    t = state
    buf = np.empty(1024, np.float32)
    for j in range(0, img.size, 1024):
        n = min(1024, img.size - j)
        t = _ziggurat_block(buf[:n], t, kn, wn, fn)
        _add_rounded(img[j:j + n], buf[:n], s)
    return t


@njit(cache=True, nogil=True, inline="always")
def _edge(centre, half, sign):  # pragma: no cover (compiled)
    """centre + half (sign 1) or centre - half (sign -1), as numpy computes them (no sign product)."""
    return centre + half if sign > 0 else centre - half


@njit(cache=True, nogil=True)
def strip_edges_px(p0, u, b, half_w, ext, uniform, near, xi, cos_limit, K):  # pragma: no cover
    """Both edges of k strips projected (distortion-free camera, eq. (1)), with numpy's operations
    in numpy's order (the renderer's reference path: the very doubles, test_render_jit).

    p0 (k, 3) closest points, u (k, 3) directions, b (k, 3) unit widths (camera frame, m); half_w
    (k,) half widths, ext (k,) extents (m); uniform, near (S,): the sample abscissae's shapes;
    cos_limit: the field-of-view test's threshold; K (3, 3). Returns (uv (2, k, 2S, 2) px, NaN
    where not visible; visible (2, k, 2S))."""
    k, S = p0.shape[0], uniform.size
    uv = np.empty((2, k, 2 * S, 2))
    vis = np.empty((2, k, 2 * S), np.bool_)
    tt = np.empty(2 * S)
    for i in range(k):
        c = -((p0[i, 0] * u[i, 0] + p0[i, 1] * u[i, 1]) + p0[i, 2] * u[i, 2])  # closest to the centre
        w0, w1, w2 = p0[i, 0] + c * u[i, 0], p0[i, 1] + c * u[i, 1], p0[i, 2] + c * u[i, 2]
        h = np.sqrt((w0 * w0 + w1 * w1) + w2 * w2)
        for j in range(S):
            tt[j] = uniform[j] * ext[i]
            tt[S + j] = min(max(c + h * near[j], -ext[i]), ext[i])
        tt.sort()
        for e in range(2):
            for j in range(2 * S):
                sg = 1.0 if e == 0 else -1.0  # centre + half, centre - half
                X0 = _edge(p0[i, 0] + tt[j] * u[i, 0], half_w[i] * b[i, 0], sg)
                X1 = _edge(p0[i, 1] + tt[j] * u[i, 1], half_w[i] * b[i, 1], sg)
                X2 = _edge(p0[i, 2] + tt[j] * u[i, 2], half_w[i] * b[i, 2], sg)
                rho = np.sqrt((X0 * X0 + X1 * X1) + X2 * X2)
                ok = rho > 0 and X2 / rho > cos_limit
                vis[e, i, j] = ok
                if ok:
                    den = X2 + xi * rho
                    x, y = X0 / den, X1 / den
                    uv[e, i, j, 0] = (K[0, 0] * x + K[0, 1] * y) + K[0, 2]
                    uv[e, i, j, 1] = K[1, 1] * y + K[1, 2]
                else:
                    uv[e, i, j, 0] = np.nan
                    uv[e, i, j, 1] = np.nan
    return uv, vis


@njit(cache=True, nogil=True)
def strip_polygon_runs(uv_px, visible, lim_px, shift):  # pragma: no cover (compiled)
    """The strips' fixed-point polygons from their projected edge samples.

    uv_px (2, k, S, 2) float64: both edges of k strips at S samples (pixels); visible (2, k, S).
    A sample is usable where both edges are visible and every coordinate is within ``lim_px``; each
    run of >= 2 consecutive usable samples makes one polygon: edge 0 forward, then edge 1 backward,
    at ``rint(uv * 2^shift)`` (half to even, int32: OpenCV ``fillPoly`` with ``shift``).
    Returns (pts (P, 2) int32, runs (R, 3) int64: strip, first and past-the-end row in pts)."""
    k, S = uv_px.shape[1], uv_px.shape[2]
    scale = float(1 << shift)
    pts = np.empty((2 * k * S, 2), np.int32)
    runs = np.empty((k * S, 3), np.int64)
    npts = 0
    nruns = 0
    for i in range(k):
        j = 0
        while j < S:
            while j < S and not (visible[0, i, j] and visible[1, i, j] and abs(uv_px[0, i, j, 0]) < lim_px
                                 and abs(uv_px[0, i, j, 1]) < lim_px and abs(uv_px[1, i, j, 0]) < lim_px
                                 and abs(uv_px[1, i, j, 1]) < lim_px):
                j += 1
            a = j
            while j < S and (visible[0, i, j] and visible[1, i, j] and abs(uv_px[0, i, j, 0]) < lim_px
                             and abs(uv_px[0, i, j, 1]) < lim_px and abs(uv_px[1, i, j, 0]) < lim_px
                             and abs(uv_px[1, i, j, 1]) < lim_px):
                j += 1
            if j - a >= 2:
                start = npts
                for e, order in ((0, 1), (1, -1)):
                    for m in range(j - a):
                        q = a + m if order == 1 else j - 1 - m
                        pts[npts, 0] = np.int32(np.rint(uv_px[e, i, q, 0] * scale))
                        pts[npts, 1] = np.int32(np.rint(uv_px[e, i, q, 1] * scale))
                        npts += 1
                runs[nruns, 0] = i
                runs[nruns, 1] = start
                runs[nruns, 2] = npts
                nruns += 1
    return pts[:npts], runs[:nruns]


def add_randn_noise_u8(img_u8: np.ndarray, seed: int, sigma: float) -> None:
    """Add, in place, to a C-contiguous uint8 image (H, W) the noise of OpenCV's generator seeded
    with ``seed`` (``cv2.setRNGSeed``), ``N(0, sigma)`` grey levels drawn as float32, rounded half
    to even and saturated to 0..255 (module docstring). OpenCV's own generator is not advanced."""
    if img_u8.dtype != np.uint8 or not img_u8.flags.c_contiguous:
        raise ValueError("add_randn_noise_u8: expected a C-contiguous uint8 image")
    state = np.uint64(seed if seed != 0 else 0xFFFFFFFF)
    _add_randn_kernel(img_u8.reshape(-1), state, np.float32(sigma), _KN, _WN, _FN)


def warm_up() -> float:
    """Compile (or load from numba's cache) the noise and polygon kernels on tiny cases; seconds it took."""
    t0 = time.perf_counter()
    add_randn_noise_u8(np.zeros((2, 2), np.uint8), 1, 1.0)
    strip_polygon_runs(np.zeros((2, 1, 3, 2)), np.ones((2, 1, 3), np.bool_), 10.0, 4)
    one = np.array([[0.0, 0.0, 1.0]])
    strip_edges_px(one, np.array([[1.0, 0.0, 0.0]]), np.array([[0.0, 1.0, 0.0]]), np.ones(1), np.ones(1),
                   np.zeros(2), np.zeros(2), 1.0, -0.5, np.eye(3))
    return time.perf_counter() - t0
