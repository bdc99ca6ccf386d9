"""Compiled (numba, ``cache=True``) geometry of the renderer: the strips' edges sampled and
projected (eq. (1), distortion-free cameras; numpy's operations in numpy's order, so the same
doubles) and their fixed-point polygon runs, the int32 vertices of the numpy reference
(:func:`catavs.image.render._polygon_runs_numpy`; ``tests/test_render_jit.py``).

The sensor noise stays OpenCV's (``cv2.randn``): a compiled copy of its generator gained ~0.2 ms
per VGA frame, not worth a second implementation of a library's generator.

:func:`warm_up` compiles (or loads from the cache) the kernels; the camera service calls it before
it declares its liveliness token, so no frame waits for a compilation.
"""

from __future__ import annotations

import time

import numpy as np
from numba import njit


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


def warm_up() -> float:
    """Compile (or load from numba's cache) the polygon kernels on tiny cases; seconds it took."""
    t0 = time.perf_counter()
    strip_polygon_runs(np.zeros((2, 1, 3, 2)), np.ones((2, 1, 3), np.bool_), 10.0, 4)
    one = np.array([[0.0, 0.0, 1.0]])
    strip_edges_px(one, np.array([[1.0, 0.0, 0.0]]), np.array([[0.0, 1.0, 0.0]]), np.ones(1), np.ones(1),
                   np.zeros(2), np.zeros(2), 1.0, -0.5, np.eye(3))
    return time.perf_counter() - t0
