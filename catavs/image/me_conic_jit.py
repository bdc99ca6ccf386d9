"""Compiled (numba, ``cache=True``) kernels of the moving-edge tracker's pixel-conic model: the
same functions as :mod:`catavs.image.me_conic` (:func:`robust_fit`, :func:`fit_spheres`,
:func:`resample`, with :func:`march` and the Sampson :func:`distances` inside them), same
arguments and results, one loop over lines and sites instead of ~300 small numpy operations per
frame (whose dispatch cost dominated: ~3.4 ms per VGA four-line frame unloaded).

The numpy functions of :mod:`catavs.image.me_conic` stay the reference; ``MEConfig(kernels="numpy")``
selects them. The arithmetic follows the reference operation by operation: the Sampson distances
``d = x^T O x / (2 |(O x)_12|)``, the IRLS Tukey conic/circle/line fits with their F test, the
least-squares great-circle fit of s (eq. (6)) and its covariance, the walks along the curves and
the redistribution of the sites every ``step_px`` (including the reference's shift of each line's
arc lengths by ``big`` before the search, so that the same chord is found). The reference's
eigenvectors are LAPACK's ``syevd``; here, on the same lower triangles, the 2x2 of the line fit is
LAPACK's own path in closed form (:func:`_eigh2`: the same signs, so the same ``l``), the conic and
circle fits' 6x6/4x4 smallest eigenvectors come from inverse iteration on a Cholesky factor
(:func:`_smallest_eigvec_psd`, ~3.5x faster than Jacobi there; it falls back to Jacobi on ties and
indefinite matrices) and the 3x3 ones from cyclic Jacobi (:func:`_jacobi_eigh`); both equal up to
sign to ``eps ||S|| / gap``, the callers fix the sign, without the LAPACK calls' overhead. The other
differences are the order of summation of reductions and BLAS's fused multiply-adds in the
reference's small matrix products (~1e-16 relative), and the 2x2 inverse of the covariance
(adjugate here, LU in numpy). ``tests/test_me_conic_eig.py`` checks the two solvers against
``np.linalg.eigh``; ``tests/test_me_conic_jit.py`` compares the kernels one by one on
random cases and ``tests/test_me_jit.py`` on every built-in scenario, to 1e-9.

Cameras with lens distortion take the numpy reference (their lifting and field-of-view test are
numpy's ``CentralCamera.lift``; not compiled here).
"""

from __future__ import annotations

import math

import cv2
import numpy as np
from numba import njit

from catavs.camera import CentralCamera
from catavs.image import me_conic
from catavs.image.fit import MAD_TO_SIGMA, MIN_EIG_RATIO, MIN_INLIERS, MIN_SCALE_PX, TUKEY_C
from catavs.image.me_conic import BREAK_STEPS, MAX_FILL, SIMPLER_FLOOR_PX
from catavs.image.me_jit import _centred_residuals, _detect, _maps, _profiles, _scatter_sites
from catavs.image.me_jit import _masked_median as _median  # me_core.masked_median of one row
from catavs.lines import DEGENERATE_NZ

_SQRT2 = math.sqrt(2.0)


# --- curves: Sampson distances, field of view --------------------------------------------------------
@njit(cache=True, error_model="numpy")
def _dist(O, l, st, x, y):
    """me_conic.distances for one point (x, y) and one curve: (d, normal_u, normal_v)."""
    if st:
        return x * l[0] + y * l[1] + l[2], l[0], l[1]
    o0 = x * O[0, 0] + y * O[1, 0] + O[2, 0]
    o1 = x * O[0, 1] + y * O[1, 1] + O[2, 1]
    o2 = x * O[0, 2] + y * O[1, 2] + O[2, 2]
    gn = max(math.sqrt(o0 * o0 + o1 * o1), 1e-300)
    return (x * o0 + y * o1 + o2) / (2.0 * gn), o0 / gn, o1 / gn


@njit(cache=True, error_model="numpy")
def _usable(u, v, cam):
    """me_conic.usable for one pixel, a camera without lens distortion; cam = (ki00, ki01, ki02, ki10,
    ki11, ki12, xi, cos_lim, width, height)."""
    if not (u >= 0 and u <= cam[8] - 1 and v >= 0 and v <= cam[9] - 1):
        return False
    x = u * cam[0] + v * cam[1] + cam[2]
    y = u * cam[3] + v * cam[4] + cam[5]
    xi = cam[6]
    r2 = x * x + y * y
    z = (xi + math.sqrt(1.0 + (1.0 - xi * xi) * r2)) / (1.0 + r2) - xi
    return z > cam[7] + 1e-12


_EPS_LAPACK = 2.0 ** -53  # dlamch('E'): the relative machine precision dsteqr splits at


@njit(cache=True, error_model="numpy")
def _eigh2(C):
    """np.linalg.eigh of the symmetric 2x2 C (lower triangle) in closed form, as LAPACK's ``syevd``
    computes it (dsytd2 leaves a 2x2 as it is; dsteqr splits when |c10| <= sqrt|c00| sqrt|c11| eps,
    else takes dlaev2's rotation (cs, sn), the eigenvector of the eigenvalue rt1 of larger modulus
    in column 0 and (-sn, cs) in column 1; then sorts the eigenvalues ascending), so that the
    eigenvectors' signs are LAPACK's: (eigenvector of the smallest eigenvalue (2,), eigenvalues (2,)
    ascending). NaN when C is not finite."""
    a, b, c = C[0, 0], C[1, 0], C[1, 1]
    if not (math.isfinite(a) and math.isfinite(b) and math.isfinite(c)):
        return np.full(2, np.nan), np.full(2, np.nan)
    if abs(b) <= math.sqrt(abs(a)) * math.sqrt(abs(c)) * _EPS_LAPACK:  # dsteqr: already diagonal
        if c < a:
            return np.array([0.0, 1.0]), np.array([c, a])
        return np.array([1.0, 0.0]), np.array([a, c])
    # dlaev2(a, b, c): rt1 (larger |.|), rt2, and the unit eigenvector (cs1, sn1) of rt1
    sm, df = a + c, a - c
    adf, tb = abs(df), b + b
    ab = abs(tb)
    if abs(a) > abs(c):
        acmx, acmn = a, c
    else:
        acmx, acmn = c, a
    if adf > ab:
        rt = adf * math.sqrt(1.0 + (ab / adf) ** 2)
    elif adf < ab:
        rt = ab * math.sqrt(1.0 + (adf / ab) ** 2)
    else:
        rt = ab * _SQRT2
    if sm < 0.0:
        rt1 = 0.5 * (sm - rt)
        sgn1 = -1
        rt2 = (acmx / rt1) * acmn - (b / rt1) * b
    elif sm > 0.0:
        rt1 = 0.5 * (sm + rt)
        sgn1 = 1
        rt2 = (acmx / rt1) * acmn - (b / rt1) * b
    else:
        rt1, rt2, sgn1 = 0.5 * rt, -0.5 * rt, 1
    if df >= 0.0:
        cs, sgn2 = df + rt, 1
    else:
        cs, sgn2 = df - rt, -1
    if abs(cs) > ab:
        ct = -tb / cs
        sn1 = 1.0 / math.sqrt(1.0 + ct * ct)
        cs1 = ct * sn1
    elif ab == 0.0:
        cs1, sn1 = 1.0, 0.0
    else:
        tn = -cs / tb
        cs1 = 1.0 / math.sqrt(1.0 + tn * tn)
        sn1 = tn * cs1
    if sgn1 == sgn2:
        cs1, sn1 = -sn1, cs1
    # dlasr on Z = I: columns (cs1, sn1) for rt1, (-sn1, cs1) for rt2; dsteqr's selection sort (strict <)
    if rt2 < rt1:
        return np.array([-sn1, cs1]), np.array([rt2, rt1])
    return np.array([cs1, sn1]), np.array([rt1, rt2])


@njit(cache=True, error_model="numpy")
def _jacobi_eigh(S):
    """Eigen-decomposition of the small symmetric S (n, n) (its lower triangle) by cyclic Jacobi
    rotations (Rutishauser's threshold sweeps, Numerical Recipes' ``jacobi``): (eigenvalues (n,),
    eigenvectors V (n, n) in columns), unsorted. Backward stable like LAPACK's ``syevd`` (and with
    high relative accuracy on the positive semi-definite scatter matrices here), without its calling
    cost on 3x3..6x6 matrices; the eigenvectors' signs are not LAPACK's (callers fix them)."""
    n = S.shape[0]
    A, V, W = np.empty((n, n)), np.zeros((n, n)), np.zeros((3, n))
    d, bb, z = W[0], W[1], W[2]
    for p in range(n):
        for q in range(p + 1):
            A[p, q] = A[q, p] = S[p, q]
        V[p, p] = 1.0
        d[p] = bb[p] = A[p, p]
    for sweep in range(60):
        off = 0.0
        for p in range(n - 1):
            for q in range(p + 1, n):
                off += abs(A[p, q])
        if off == 0.0:
            break
        tresh = 0.2 * off / (n * n) if sweep < 3 else 0.0
        for p in range(n - 1):
            for q in range(p + 1, n):
                apq = A[p, q]
                g = 100.0 * abs(apq)
                if sweep > 3 and abs(d[p]) + g == abs(d[p]) and abs(d[q]) + g == abs(d[q]):
                    A[p, q] = 0.0
                elif abs(apq) > tresh:
                    h = d[q] - d[p]
                    if abs(h) + g == abs(h):
                        t = apq / h
                    else:
                        theta = 0.5 * h / apq
                        t = 1.0 / (abs(theta) + math.sqrt(1.0 + theta * theta))
                        if theta < 0.0:
                            t = -t
                    c = 1.0 / math.sqrt(1.0 + t * t)
                    s = t * c
                    tau = s / (1.0 + c)
                    h = t * apq
                    z[p] -= h
                    z[q] += h
                    d[p] -= h
                    d[q] += h
                    A[p, q] = 0.0
                    for j in range(p):
                        g, h = A[j, p], A[j, q]
                        A[j, p], A[j, q] = g - s * (h + g * tau), h + s * (g - h * tau)
                    for j in range(p + 1, q):
                        g, h = A[p, j], A[j, q]
                        A[p, j], A[j, q] = g - s * (h + g * tau), h + s * (g - h * tau)
                    for j in range(q + 1, n):
                        g, h = A[p, j], A[q, j]
                        A[p, j], A[q, j] = g - s * (h + g * tau), h + s * (g - h * tau)
                    for j in range(n):
                        g, h = V[j, p], V[j, q]
                        V[j, p], V[j, q] = g - s * (h + g * tau), h + s * (g - h * tau)
        for p in range(n):
            bb[p] += z[p]
            d[p] = bb[p]
            z[p] = 0.0
    return d, V


@njit(cache=True, error_model="numpy")
def _smallest_eigvec(S):
    """np.linalg.eigh(S)[1][:, 0] up to sign, and the eigenvalues ascending, of the small symmetric S
    (lower triangle), by :func:`_jacobi_eigh` (the first of equal smallest eigenvalues, as LAPACK's
    sort: on a diagonal S the same unit vector); NaN when S is not finite (numpy would raise there;
    the reference never reaches it with finite sites)."""
    n = S.shape[0]
    for p in range(n):
        for q in range(n):
            if not math.isfinite(S[p, q]):
                return np.full(n, np.nan), np.full(n, np.nan)
    d, V = _jacobi_eigh(S)
    k = 0
    for p in range(1, n):
        if d[p] < d[k]:
            k = p
    v = np.empty(n)
    for p in range(n):
        v[p] = V[p, k]
    for p in range(1, n):  # insertion sort of the n <= 6 eigenvalues, ascending
        x, q = d[p], p - 1
        while q >= 0 and d[q] > x:
            d[q + 1] = d[q]
            q -= 1
        d[q + 1] = x
    return v, d


_II_START = np.array([1.0, 0.71, 0.53, 0.41, 0.29, 0.23, 0.17, 0.13])  # inverse iteration's start (unnormalised)


@njit(cache=True, error_model="numpy")
def _smallest_eigvec_psd(S):
    """np.linalg.eigh(S)[1][:, 0] up to sign of the small positive semi-definite S (n, n) (its lower
    triangle; the fits' weighted scatter matrices): inverse iteration on the Cholesky factor of
    S + delta I (delta = 1e-13 tr S: a shift changes the rate, not the eigenvectors), each step
    x <- (S + delta I)^-1 x / |...|, which contracts the error by rho = (lambda_1 + delta) /
    (lambda_2 + delta). Accepted when a step moved x by < 1e-14 while contracting by rho < 1/2 (so
    the error left is below ~1e-14, and ``eps ||S|| / gap`` as LAPACK's); any other case — not
    finite, a zero trace, a non-positive pivot (S indefinite at rounding level), equal or nearly
    equal smallest eigenvalues (rho near 1: 40 steps without acceptance) — takes
    :func:`_smallest_eigvec` (Jacobi: LAPACK's choice among ties). ~1 us on a 6x6 where Jacobi takes
    ~10."""
    n = S.shape[0]
    tr = 0.0
    for p in range(n):
        tr += S[p, p]
    if not (math.isfinite(tr) and tr > 0.0):
        return _smallest_eigvec(S)[0]
    delta = 1e-13 * tr
    C = np.zeros((n, n))  # lower Cholesky factor of S + delta I, from S's lower triangle
    for j in range(n):
        acc = S[j, j] + delta
        for k in range(j):
            acc -= C[j, k] * C[j, k]
        if not acc > 0.0:  # indefinite (or NaN): not for inverse iteration
            return _smallest_eigvec(S)[0]
        C[j, j] = math.sqrt(acc)
        for i in range(j + 1, n):
            acc = S[i, j]
            for k in range(j):
                acc -= C[i, k] * C[j, k]
            C[i, j] = acc / C[j, j]
    x, y = np.empty(n), np.empty(n)
    nrm = 0.0
    for p in range(n):
        x[p] = _II_START[p]
        nrm += x[p] * x[p]
    nrm = math.sqrt(nrm)
    for p in range(n):
        x[p] /= nrm
    dx_prev = -1.0
    for _ in range(40):
        for i in range(n):  # C z = x, then C^T y = z
            acc = x[i]
            for k in range(i):
                acc -= C[i, k] * y[k]
            y[i] = acc / C[i, i]
        for i in range(n - 1, -1, -1):
            acc = y[i]
            for k in range(i + 1, n):
                acc -= C[k, i] * y[k]
            y[i] = acc / C[i, i]
        nrm, dot = 0.0, 0.0
        for p in range(n):
            nrm += y[p] * y[p]
            dot += y[p] * x[p]
        if not (math.isfinite(nrm) and nrm > 0.0):
            return _smallest_eigvec(S)[0]
        f = (1.0 if dot >= 0.0 else -1.0) / math.sqrt(nrm)
        dx = 0.0
        for p in range(n):
            y[p] *= f
            dx = max(dx, abs(y[p] - x[p]))
            x[p] = y[p]
        if dx < 1e-14 and dx_prev > 0.0 and dx < 0.5 * dx_prev:
            return x
        dx_prev = dx
    return _smallest_eigvec(S)[0]


# --- the IRLS fit of the pixel curves (me_conic.robust_fit, fit_conics, fit_lines) -----------------------
@njit(cache=True, inline="always")
def _mul3(A, B, a_transposed, out):
    """out (3, 3) = A^T B when ``a_transposed``, else A B (sums in index order)."""
    for a in range(3):
        for b in range(3):
            acc = 0.0
            for i in range(3):
                acc += (A[i, a] if a_transposed else A[a, i]) * B[i, b]
            out[a, b] = acc


@njit(cache=True, error_model="numpy")
def _weighted_centroid(P, w):
    """(sum of w floored at 1e-300, the w-weighted centroid x, y) of P (m, 2): the fits' first step."""
    m = P.shape[0]
    sw = 0.0
    for j in range(m):
        sw += w[j]
    sw = max(sw, 1e-300)
    c0 = c1 = 0.0
    for j in range(m):
        c0 += w[j] * P[j, 0]
        c1 += w[j] * P[j, 1]
    return sw, c0 / sw, c1 / sw


@njit(cache=True, error_model="numpy")
def _fit_conic_circle(P, w, Oc, Ok):
    """me_conic.fit_conics of one point set P (m, 2), weights w (m,): writes the conic Oc and circle Ok."""
    m = P.shape[0]
    sw, c0, c1 = _weighted_centroid(P, w)
    md = 0.0
    for j in range(m):
        d0, d1 = P[j, 0] - c0, P[j, 1] - c1
        md += w[j] * math.sqrt(d0 * d0 + d1 * d1)
    s = _SQRT2 / max(md / sw, 1e-12)
    D = np.empty((m, 6))
    for j in range(m):
        x, y = (P[j, 0] - c0) * s, (P[j, 1] - c1) * s
        D[j, 0], D[j, 1], D[j, 2], D[j, 3], D[j, 4], D[j, 5] = x * x, y * y, 2 * x * y, 2 * x, 2 * y, 1.0
    S = np.zeros((6, 6))
    for a in range(6):
        for b in range(6):
            acc = 0.0
            for j in range(m):
                acc += (D[j, a] * w[j]) * D[j, b]
            S[a, b] = acc
    tr = max(S[0, 0] + S[1, 1] + S[5, 5], 1e-300)
    for a in range(6):
        for b in range(6):
            S[a, b] /= tr
    vc = _smallest_eigvec_psd(S)
    # _CIRCLE^T S _CIRCLE, (A, D, E, F) -> (A, A, 0, D, E, F), as the reference's two products
    T = np.empty((4, 6))
    for b in range(6):
        T[0, b] = S[0, b] + S[1, b]
        T[1, b], T[2, b], T[3, b] = S[3, b], S[4, b], S[5, b]
    Sk = np.empty((4, 4))
    for a in range(4):
        Sk[a, 0] = T[a, 0] + T[a, 1]
        Sk[a, 1], Sk[a, 2], Sk[a, 3] = T[a, 3], T[a, 4], T[a, 5]
    u = _smallest_eigvec_psd(Sk)
    vk = np.array([u[0], u[0], 0.0, u[1], u[2], u[3]])
    H = np.zeros((3, 3))
    H[0, 0] = H[1, 1] = s
    H[0, 2], H[1, 2], H[2, 2] = -s * c0, -s * c1, 1.0
    for v, O in ((vc, Oc), (vk, Ok)):
        On = np.array([[v[0], v[2], v[3]], [v[2], v[1], v[4]], [v[3], v[4], v[5]]])
        HtOn = np.zeros((3, 3))
        _mul3(H, On, True, HtOn)
        _mul3(HtOn, H, False, O)
        fro = 0.0
        for a in range(3):
            for b in range(3):
                fro += O[a, b] * O[a, b]
        f = (-1.0 if O[2, 2] < 0 else 1.0) / max(math.sqrt(fro), 1e-300)
        for a in range(3):
            for b in range(3):
                O[a, b] *= f


@njit(cache=True, error_model="numpy")
def _fit_line(P, w, l):
    """me_conic.fit_lines of one point set: writes l (3,), returns the weighted rms px."""
    m = P.shape[0]
    sw, c0, c1 = _weighted_centroid(P, w)
    C = np.zeros((2, 2))
    for j in range(m):
        d0, d1 = P[j, 0] - c0, P[j, 1] - c1
        C[0, 0] += w[j] * d0 * d0
        C[0, 1] += w[j] * d0 * d1
        C[1, 0] += w[j] * d1 * d0
        C[1, 1] += w[j] * d1 * d1
    for a in range(2):
        for b in range(2):
            C[a, b] /= sw
    nv, lam = _eigh2(C)
    l[0], l[1], l[2] = nv[0], nv[1], -(nv[0] * c0 + nv[1] * c1)
    return math.sqrt(max(lam[0], 0.0))


@njit(cache=True, error_model="numpy")
def _line_conic(l, O):
    n2 = max(l[0] * l[0] + l[1] * l[1] + l[2] * l[2], 1e-300)
    for a in range(3):
        for b in range(3):
            O[a, b] = l[a] * l[b] / n2


@njit(cache=True, error_model="numpy")
def _robust_fit(P, mask, O0, l0, st0, centred, force, iterations, min_scale, simpler_f, tukey_c, mad, floor_px):
    k, m = mask.shape
    O_out, l_out, st_out = O0.copy(), l0.copy(), st0.copy()
    W, rms = np.zeros((k, m)), np.empty(k)
    d, c, w, wg, buf = np.empty(m), np.empty(m), np.empty(m), np.empty(m), np.empty(m)
    Oc, Ok, Ol, lt = np.empty((3, 3)), np.empty((3, 3)), np.empty((3, 3)), np.empty(3)
    zero3 = np.zeros(3)
    for i in range(k):
        O, l, st = O_out[i], l_out[i], st0[i]
        for it in range(iterations + 1):
            for j in range(m):
                d[j] = _dist(O, l, st, P[i, j, 0], P[i, j, 1])[0]
            _centred_residuals(d, mask[i], buf, it == 0 and centred[i], c)
            floor = (1.0 if centred[i] else min_scale) if it == 0 else min_scale
            for j in range(m):
                wg[j] = abs(c[j])
            scale = max(mad * _median(wg, mask[i], buf), floor)
            for j in range(m):
                u2 = (c[j] / (tukey_c * scale)) ** 2
                w[j] = (1.0 - u2) ** 2 if (mask[i, j] and u2 < 1.0) else 0.0
            if it == iterations:
                break
            gmax = 0.0
            for j in range(m):
                x, y = P[i, j, 0], P[i, j, 1]
                g0, g1 = x * O[0, 0] + y * O[1, 0] + O[2, 0], x * O[0, 1] + y * O[1, 1] + O[2, 1]
                wg[j] = g0 * g0 + g1 * g1
                if mask[i, j]:
                    gmax = max(gmax, wg[j])
            lo = 1e-12 * gmax + 1e-300
            for j in range(m):
                wg[j] = w[j] if st else w[j] / max(wg[j], lo)
            _fit_conic_circle(P[i], wg, Oc, Ok)
            rms_l = _fit_line(P[i], w, lt)
            sw, rss_c, rss_k = 0.0, 0.0, 0.0
            for j in range(m):
                sw += w[j]
                dc = _dist(Oc, zero3, False, P[i, j, 0], P[i, j, 1])[0]
                dk = _dist(Ok, zero3, False, P[i, j, 0], P[i, j, 1])[0]
                rss_c += w[j] * dc ** 2
                rss_k += w[j] * dk ** 2
            sw = max(sw, 1e-300)
            rss_l, rss_f = rms_l ** 2 * sw, min(rss_c, rss_k)
            tol = simpler_f * rss_f / max(sw - 5.0, 1.0) + floor_px ** 2 * sw
            st = force or (rss_l - rss_f <= 3.0 * tol)
            for r in range(3):
                l[r] = lt[r]
            if st:
                _line_conic(l, Ol)
                O[:, :] = Ol
            elif rss_k - rss_c <= 2.0 * tol:
                O[:, :] = Ok
            else:
                O[:, :] = Oc
        st_out[i] = st
        n_in, s2 = 0, 0.0
        for j in range(m):
            W[i, j] = w[j]
            if w[j] > 0:
                n_in += 1
                s2 += d[j] * d[j]
        rms[i] = math.sqrt(s2 / max(n_in, 1))
    return O_out, l_out, st_out, W, rms


def robust_fit(P: np.ndarray, mask: np.ndarray, O0: np.ndarray, l0: np.ndarray, st0: np.ndarray,
               centred: np.ndarray, force_straight: bool, iterations: int = 3, min_scale_px: float = 0.1,
               simpler_f: float = 4.0):
    """:func:`catavs.image.me_conic.robust_fit`, compiled (same arguments and results)."""
    return _robust_fit(np.ascontiguousarray(P, float), np.ascontiguousarray(mask, np.bool_),
                       np.ascontiguousarray(O0, float), np.ascontiguousarray(l0, float),
                       np.ascontiguousarray(st0, np.bool_), np.ascontiguousarray(centred, np.bool_),
                       bool(force_straight), int(iterations), float(min_scale_px), float(simpler_f), TUKEY_C,
                       MAD_TO_SIGMA, SIMPLER_FLOOR_PX)


# --- s from the inliers (me_conic.fit_spheres, a camera without lens distortion) -------------------------
@njit(cache=True, error_model="numpy")
def _fit_spheres(P, mask_in, n0, start, iterations, robust, ki00, ki01, ki02, ki10, ki11, ki12, xi, cos_lim,
                 cu, cv, tukey_c, mad, min_scale, min_inliers, min_eig, nz_min):
    k, m = mask_in.shape
    n_out, cov, valid = np.empty((k, 3)), np.empty((k, 2, 2)), np.zeros(k, np.bool_)
    X, L = np.empty((m, 3)), np.empty((m, 3, 2))
    mask, e, w, t, buf, g = (np.empty(m, np.bool_), np.empty(m), np.empty(m), np.empty(m), np.empty(m),
                             np.empty(m))
    for i in range(k):
        for j in range(m):  # lift (CentralCamera.lift) and its Jacobian (fit.lift_jacobian)
            u, v = P[i, j, 0], P[i, j, 1]
            x, y = ki00 * u + ki01 * v + ki02, ki11 * v + ki12
            r2 = x * x + y * y
            disc = 1.0 + (1.0 - xi ** 2) * r2
            okl = math.isfinite(r2) and disc >= 0
            eta = (xi + math.sqrt(disc if okl else 1.0)) / (r2 + 1.0)
            mask[j] = mask_in[i, j] and okl and (eta - xi) > cos_lim + 1e-12
            if mask[j]:
                X[j, 0], X[j, 1], X[j, 2] = eta * x, eta * y, eta - xi
            else:
                X[j, 0] = X[j, 1] = X[j, 2] = 0.0
                u, v = cu, cv
                x, y = ki00 * u + ki01 * v + ki02, ki11 * v + ki12
                r2 = x * x + y * y
            q = math.sqrt(1.0 + (1.0 - xi * xi) * r2)
            et = (xi + q) / (1.0 + r2)
            deta = ((1.0 - xi * xi) / (2.0 * q) - et) / (1.0 + r2)
            col = (x, y, 1.0)
            for r in range(3):
                j0 = (et if r == 0 else 0.0) + 2.0 * deta * col[r] * x
                j1 = (et if r == 1 else 0.0) + 2.0 * deta * col[r] * y
                L[j, r, 0] = j0 * ki00 + j1 * ki10
                L[j, r, 1] = j0 * ki01 + j1 * ki11
        n = n0[i].copy()
        if start[i]:  # the total-least-squares plane
            S = np.zeros((3, 3))
            for a in range(3):
                for b in range(3):
                    acc = 0.0
                    for j in range(m):
                        acc += X[j, a] * X[j, b]
                    S[a, b] = acc
            tls = _smallest_eigvec(S)[0]
            sg = -1.0 if tls[0] * n0[i, 0] + tls[1] * n0[i, 1] + tls[2] * n0[i, 2] < 0 else 1.0
            for r in range(3):
                n[r] = tls[r] * sg
        scale = 0.0
        for it in range(iterations + 1):
            for j in range(m):
                l0 = L[j, 0, 0] * n[0] + L[j, 1, 0] * n[1] + L[j, 2, 0] * n[2]
                l1 = L[j, 0, 1] * n[0] + L[j, 1, 1] * n[1] + L[j, 2, 1] * n[2]
                g[j] = max(math.sqrt(l0 * l0 + l1 * l1), 1e-300)
                e[j] = (X[j, 0] * n[0] + X[j, 1] * n[1] + X[j, 2] * n[2]) / g[j]
            med = _median(e, mask, buf)
            for j in range(m):
                t[j] = abs(e[j] - med)
            scale = max(mad * _median(t, mask, buf), min_scale)
            for j in range(m):
                if robust:
                    u2 = (e[j] / (tukey_c * scale)) ** 2
                    w[j] = (1.0 - u2) ** 2 if (mask[j] and u2 < 1.0) else 0.0
                else:
                    w[j] = 1.0 if mask[j] else 0.0
            if it == iterations:
                break
            S = np.zeros((3, 3))
            for a in range(3):
                for b in range(3):
                    acc = 0.0
                    for j in range(m):
                        acc += (X[j, a] * (w[j] / (g[j] * g[j]))) * X[j, b]
                    S[a, b] = acc
            nn = _smallest_eigvec(S)[0]
            sg = -1.0 if nn[0] * n[0] + nn[1] * n[1] + nn[2] * n[2] < 0 else 1.0
            for r in range(3):
                n[r] = nn[r] * sg
        n_in, sw = 0, 0.0
        for j in range(m):
            n_in += w[j] > 0
            sw += w[j]
        S = np.zeros((3, 3))
        sw = max(sw, 1e-300)
        for a in range(3):
            for b in range(3):
                acc = 0.0
                for j in range(m):
                    acc += (X[j, a] * w[j]) * X[j, b]
                S[a, b] = acc / sw
        lam = _smallest_eigvec(S)[1]  # np.linalg.eigvalsh(S); NaN when not finite
        ok = (n_in >= min_inliers and lam[1] >= 1e-12 and lam[1] >= min_eig * lam[0] and abs(n[2]) > nz_min)
        # covariance: cov_d = kappa (sum_in J J^T)^-1, J = E^T X / g, E a basis of the tangent space at n
        if abs(n[0]) < 0.9:
            e0, e1, e2 = 1.0, 0.0, 0.0
        else:
            e0, e1, e2 = 0.0, 1.0, 0.0
        a0, a1, a2 = n[1] * e2 - n[2] * e1, n[2] * e0 - n[0] * e2, n[0] * e1 - n[1] * e0
        an = math.sqrt(a0 * a0 + a1 * a1 + a2 * a2)
        a0, a1, a2 = a0 / an, a1 / an, a2 / an
        b0, b1, b2 = n[1] * a2 - n[2] * a1, n[2] * a0 - n[0] * a2, n[0] * a1 - n[1] * a0
        N00 = N01 = N10 = N11 = 0.0
        sp, sd = 0.0, 0.0
        for j in range(m):
            inl = w[j] > 0
            if not inl:
                continue
            J0 = (X[j, 0] * a0 + X[j, 1] * a1 + X[j, 2] * a2) / g[j]
            J1 = (X[j, 0] * b0 + X[j, 1] * b1 + X[j, 2] * b2) / g[j]
            N00 += J0 * J0
            N01 += J0 * J1
            N10 += J1 * J0
            N11 += J1 * J1
            if robust:
                u2 = (e[j] / (tukey_c * scale)) ** 2
                psi, dpsi = e[j] * (1.0 - u2) ** 2, (1.0 - u2) * (1.0 - 5.0 * u2)
            else:
                psi, dpsi = w[j] * e[j], w[j]
            sp += psi * psi
            sd += dpsi
        dpsi_m = max(sd / max(n_in, 1), 1e-3)
        kappa = sp / max(n_in - 2, 1) / dpsi_m ** 2
        if not ok:
            N00 += 1.0
            N11 += 1.0
        det = N00 * N11 - N01 * N10
        i00, i01, i10, i11 = N11 / det, -N01 / det, -N10 / det, N00 / det
        nz = n[2] if ok else 1.0
        jd, j0s, j1s = 1.0 / nz, -(n[0] / nz) / nz, -(n[1] / nz) / nz  # Jsn = [[1, 0, -s0], [0, 1, -s1]] / nz
        M00 = jd * a0 + 0.0 * a1 + j0s * a2  # M = Jsn @ E
        M01 = jd * b0 + 0.0 * b1 + j0s * b2
        M10 = 0.0 * a0 + jd * a1 + j1s * a2
        M11 = 0.0 * b0 + jd * b1 + j1s * b2
        K00, K01, K10, K11 = kappa * M00, kappa * M01, kappa * M10, kappa * M11
        T00, T01 = K00 * i00 + K01 * i10, K00 * i01 + K01 * i11
        T10, T11 = K10 * i00 + K11 * i10, K10 * i01 + K11 * i11
        if ok:
            cov[i, 0, 0], cov[i, 0, 1] = T00 * M00 + T01 * M01, T00 * M10 + T01 * M11
            cov[i, 1, 0], cov[i, 1, 1] = T10 * M00 + T11 * M01, T10 * M10 + T11 * M11
        else:
            cov[i, :, :] = np.nan
        n_out[i] = n
        valid[i] = ok
    return n_out, cov, valid


def fit_spheres(camera: CentralCamera, P: np.ndarray, mask: np.ndarray, n0: np.ndarray, start: np.ndarray,
                iterations: int, robust: bool = False):
    """:func:`catavs.image.me_conic.fit_spheres`, compiled (the numpy reference with lens distortion)."""
    if camera.has_distortion:
        return me_conic.fit_spheres(camera, P, mask, n0, start, iterations, robust)
    Ki, K = camera.K_inv, camera.K
    return _fit_spheres(np.ascontiguousarray(P, float), np.ascontiguousarray(mask, np.bool_),
                        np.ascontiguousarray(n0, float), np.ascontiguousarray(start, np.bool_), int(iterations),
                        bool(robust), Ki[0, 0], Ki[0, 1], Ki[0, 2], Ki[1, 0], Ki[1, 1], Ki[1, 2], float(camera.xi),
                        float(camera.cos_view_limit), float(K[0, 2]), float(K[1, 2]), TUKEY_C, MAD_TO_SIGMA,
                        MIN_SCALE_PX, MIN_INLIERS, MIN_EIG_RATIO, DEGENERATE_NZ)


# --- resampling along the pixel curves (me_conic.resample, march) ------------------------------------------
@njit(cache=True, error_model="numpy")
def _march(O, l, st, x0, y0, t0, t1, n_steps, step, cam, out, n0):
    """me_conic.march of one walk: appends its alive points to out from row n0; returns the new row."""
    x, y = x0, y0
    for _ in range(n_steps):
        py, px = y + step * t1, x + step * t0
        d, nu, nv = _dist(O, l, st, px, py)
        px, py = px - d * nu, py - d * nv
        d, nu, nv = _dist(O, l, st, px, py)
        tn0, tn1 = -nv, nu
        if tn0 * t0 + tn1 * t1 < 0:
            tn0, tn1 = -tn0, -tn1
        if not (abs(d) < 0.1 and (px - x) * t0 + (py - y) * t1 > 0.5 * step and tn0 * t0 + tn1 * t1 > 0.5
                and _usable(px, py, cam)):
            break
        out[n0, 0], out[n0, 1] = px, py
        n0 += 1
        x, y, t0, t1 = px, py, tn0, tn1
    return n0



@njit(cache=True, inline="always")
def _segment_px(poly, q, break_px):
    """Length (px) of the polyline's segment q -> q + 1; 0 for a break (longer than ``break_px``)."""
    c0, c1 = poly[q + 1, 0] - poly[q, 0], poly[q + 1, 1] - poly[q, 1]
    sg = math.sqrt(c0 * c0 + c1 * c1)
    return 0.0 if sg > break_px else sg

@njit(cache=True, error_model="numpy")
def _resample(O, l, st, P, inl, step_px, margin_steps, cam, max_fill, break_steps):
    k, m = inl.shape
    n_ext = int(math.ceil(margin_steps))
    ext_step = margin_steps * step_px / max(n_ext, 1)
    polys = np.empty((k, 2 * n_ext + m * (1 + max_fill) + 1, 2))
    npts, length = np.zeros(k, np.int64), np.zeros(k)
    Q, nr = np.empty((m, 2)), np.empty((m, 2))
    Qr, nrr = np.empty((m, 2)), np.empty((m, 2))
    ext = np.empty((max(n_ext, 1), 2))
    for i in range(k):
        Oi, li, sti = O[i], l[i], st[i]
        cnt = 0
        for j in range(m):  # the inliers in their order, one Newton step onto the curve
            if inl[i, j]:
                d, nu, nv = _dist(Oi, li, sti, P[i, j, 0], P[i, j, 1])
                Q[cnt, 0], Q[cnt, 1] = P[i, j, 0] - d * nu, P[i, j, 1] - d * nv
                nr[cnt, 0], nr[cnt, 1] = nu, nv
                cnt += 1
        if cnt == 0:
            continue
        gi, gmax = 0, -1.0
        for j in range(cnt):  # the largest gap between consecutive ones (cyclically)
            q = j + 1 if j + 1 < cnt else 0
            c0, c1 = Q[q, 0] - Q[j, 0], Q[q, 1] - Q[j, 1]
            ch = math.sqrt(c0 * c0 + c1 * c1)
            if ch > gmax:
                gi, gmax = j, ch
        ellipse = (not sti) and (Oi[0, 0] * Oi[1, 1] - Oi[0, 1] ** 2 > 0)
        closed = ellipse and gmax <= (2 * n_ext + 1) * step_px and cnt >= 3
        for j in range(cnt):  # start after the largest gap
            r = (j + gi + 1) % cnt
            Qr[j, 0], Qr[j, 1], nrr[j, 0], nrr[j, 1] = Q[r, 0], Q[r, 1], nr[r, 0], nr[r, 1]
        poly, n = polys[i], 0
        if (not closed) and cnt >= 2:  # the start of an open curve, walked away from the inliers
            te0, te1 = -nrr[0, 1], nrr[0, 0]
            aw0, aw1 = Qr[0, 0] - Qr[1, 0], Qr[0, 1] - Qr[1, 1]
            if te0 * aw0 + te1 * aw1 < 0:
                te0, te1 = -te0, -te1
            ne = _march(Oi, li, sti, Qr[0, 0], Qr[0, 1], te0, te1, n_ext, ext_step, cam, ext, 0)
            for q in range(ne):
                poly[n, 0], poly[n, 1] = ext[ne - 1 - q, 0], ext[ne - 1 - q, 1]
                n += 1
        for j in range(cnt):  # each inlier and the fill of the gap after it
            poly[n, 0], poly[n, 1] = Qr[j, 0], Qr[j, 1]
            n += 1
            if j + 1 < cnt or closed:
                q = j + 1 if j + 1 < cnt else 0
                v0, v1 = Qr[q, 0] - Qr[j, 0], Qr[q, 1] - Qr[j, 1]
                ch = math.sqrt(v0 * v0 + v1 * v1)
                if ch > 1.4 * step_px:
                    nf = int(min(max(math.floor(ch / step_px - 0.5), 0.0), max_fill))
                    if nf > 0:
                        t0, t1 = -nrr[j, 1], nrr[j, 0]
                        if t0 * v0 + t1 * v1 < 0:
                            t0, t1 = -t0, -t1
                        n = _march(Oi, li, sti, Qr[j, 0], Qr[j, 1], t0, t1, nf, ch / (nf + 1), cam, poly, n)
        if (not closed) and cnt >= 2:  # the other end
            te0, te1 = -nrr[cnt - 1, 1], nrr[cnt - 1, 0]
            aw0, aw1 = Qr[cnt - 1, 0] - Qr[max(cnt - 2, 0), 0], Qr[cnt - 1, 1] - Qr[max(cnt - 2, 0), 1]
            if te0 * aw0 + te1 * aw1 < 0:
                te0, te1 = -te0, -te1
            n = _march(Oi, li, sti, Qr[cnt - 1, 0], Qr[cnt - 1, 1], te0, te1, n_ext, ext_step, cam, poly, n)
        if closed:
            poly[n, 0], poly[n, 1] = Qr[0, 0], Qr[0, 1]
            n += 1
        npts[i] = n
        cum = 0.0
        for q in range(n - 1):
            cum += _segment_px(poly, q, break_steps * step_px)
        length[i] = cum
    # redistribution along the polylines (the reference's arc lengths shifted by big per line)
    lmax = length.max() if k else 0.0
    count = np.zeros(k, np.int64)
    for i in range(k):
        count[i] = 0 if length[i] < step_px else int(length[i] // step_px) + 1
    total = count.sum()
    sites, nrm, line = np.empty((total, 2)), np.empty((total, 2)), np.empty(total, np.int64)
    keep = np.zeros(total, np.bool_)
    q = 0
    for i in range(k):
        if count[i] == 0:
            continue
        poly, n = polys[i], npts[i]
        big = i * (lmax + step_px + 1.0)
        off = 0.5 * (length[i] % step_px) + big
        seg, flat = np.empty(n - 1), np.empty(n - 1)
        cum = 0.0
        for c in range(n - 1):
            sg = _segment_px(poly, c, break_steps * step_px)
            cum += sg
            seg[c], flat[c] = sg, cum + big
        c = 0
        for p in range(count[i]):
            x = p * step_px + off
            while c < n - 2 and not flat[c] > x:
                c += 1
            frac = min(max((x - flat[c]) / max(seg[c], 1e-12) + 1.0, 0.0), 1.0)
            su = poly[c, 0] + frac * (poly[c + 1, 0] - poly[c, 0])
            sv = poly[c, 1] + frac * (poly[c + 1, 1] - poly[c, 1])
            d, nu, nv = _dist(O[i], l[i], st[i], su, sv)
            su, sv = su - d * nu, sv - d * nv
            sites[q, 0], sites[q, 1], nrm[q, 0], nrm[q, 1], line[q] = su, sv, nu, nv, i
            keep[q] = _usable(su, sv, cam)
            q += 1
    return sites[keep], nrm[keep], line[keep]


def _cam_tuple(camera: CentralCamera) -> np.ndarray:
    Ki = camera.K_inv
    return np.array([Ki[0, 0], Ki[0, 1], Ki[0, 2], Ki[1, 0], Ki[1, 1], Ki[1, 2], camera.xi, camera.cos_view_limit,
                     camera.width_px, camera.height_px], dtype=float)


def resample(O: np.ndarray, l: np.ndarray, straight: np.ndarray, P: np.ndarray, inl: np.ndarray,
             step_px: float, margin_steps: float, camera: CentralCamera):
    """:func:`catavs.image.me_conic.resample`, compiled (the numpy reference with lens distortion)."""
    if camera.has_distortion:
        return me_conic.resample(O, l, straight, P, inl, step_px, margin_steps, camera)
    return _resample(np.ascontiguousarray(O, float), np.ascontiguousarray(l, float),
                     np.ascontiguousarray(straight, np.bool_), np.ascontiguousarray(P, float),
                     np.ascontiguousarray(inl, np.bool_), float(step_px), float(margin_steps), _cam_tuple(camera),
                     MAX_FILL, BREAK_STEPS)


def warm_up() -> float:
    """Compile (or load from numba's cache) the pixel-conic kernels on a tiny case; seconds it took."""
    import time

    from catavs.image.me_core import mask_kernel
    from catavs.image.me_jit import SearchPlan

    t0 = time.perf_counter()
    cam = CentralCamera.from_generalized_focal(1.0, 161.0, 161.0, 320.0, 240.0, 640, 480)
    ang = np.linspace(0.0, 2.0, 12)
    P = np.stack([320 + 100 * np.cos(ang), 240 + 100 * np.sin(ang)], axis=1)[None]
    mask = np.ones((1, 12), bool)
    O = np.diag([1.0, 1.0, -1e4])[None]
    O[0, 2, 0] = O[0, 0, 2] = -320.0
    O[0, 2, 1] = O[0, 1, 2] = -240.0
    O[0, 2, 2] = 320.0**2 + 240.0**2 - 1e4
    for force in (False, True):
        Of, lf, st, w, _ = robust_fit(P, mask, O, np.zeros((1, 3)), np.zeros(1, bool), np.ones(1, bool), force, 2)
        resample(Of, lf, st, P, w > 0, 10.0, 2.0, cam)
    fit_spheres(cam, P, mask, np.array([[0.0, 0.0, 1.0]]), np.ones(1, bool), 2, False)
    fit_spheres(cam, P, mask, np.array([[0.0, 0.0, 1.0]]), np.zeros(1, bool), 2, True)
    from catavs.image.me import MEConfig

    image = np.zeros((480, 640), np.uint8)
    flat = (P[0], np.tile([[1.0, 0.0]], (12, 1)), np.zeros(12, np.int64), np.zeros(12), np.zeros(12))
    for mask_name in ("ridge", "edge"):
        track_conic_frame(image, SearchPlan(mask_kernel(mask_name, 4.0), (-2.0, 0.0, 2.0)), flat, np.full(12, 4), 1,
                          cam, np.zeros(1), O, np.zeros((1, 3)), np.zeros(1, bool), np.array([[0.0, 0.0, 1.0]]),
                          MEConfig(model="pixel-conic", mask=mask_name))
    return time.perf_counter() - t0


# --- one frame of the pixel-conic model, fused (MultiLineTracker._track_conic's compiled path) -----------
@njit(cache=True, error_model="numpy")
def _conic_frame(P, Nr, line, k, r0, r1, two, ranges, rmax, H, ref, thr, lr, O_prev, l_prev, st_prev, n_prev, cam,
                 force, conic_iter, min_scale, simpler_f, feature_iter, robust_feat, min_sites, max_rms, step_px,
                 margin_steps, cu, cv, tukey_c, mad, floor_px, min_scale_s, min_inliers, min_eig, nz_min, max_fill,
                 break_steps):
    N = line.shape[0]
    off, resp = _detect(r0, r1, two, ranges, rmax, H)
    found = np.empty(N, np.bool_)
    for q in range(N):
        found[q] = resp[q] >= thr and resp[q] >= lr * ref[line[q]]
    z = np.zeros(N)
    D, count = _scatter_sites(P, off, Nr, resp, found, z, z, line, k)
    m = D.shape[1]
    Pf, F = np.empty((k, m, 2)), np.empty((k, m), np.bool_)
    for i in range(k):
        for j in range(m):
            Pf[i, j, 0], Pf[i, j, 1] = D[i, j, 0], D[i, j, 1]
            F[i, j] = D[i, j, 3] > 0 and _usable(D[i, j, 0], D[i, j, 1], cam)
    O, l, st, w, rms = _robust_fit(Pf, F, O_prev, l_prev, st_prev, np.ones(k, np.bool_), force, conic_iter,
                                   min_scale, simpler_f, tukey_c, mad, floor_px)
    inl = np.empty((k, m), np.bool_)
    n_in, n_found = np.zeros(k, np.int64), np.zeros(k, np.int64)
    for i in range(k):
        for j in range(m):
            inl[i, j] = w[i, j] > 0
            n_in[i] += inl[i, j]
            n_found[i] += F[i, j]
    n, cov, ok = _fit_spheres(Pf, inl, n_prev, np.zeros(k, np.bool_), feature_iter, robust_feat, cam[0], cam[1],
                              cam[2], cam[3], cam[4], cam[5], cam[6], cam[7], cu, cv, tukey_c, mad, min_scale_s,
                              min_inliers, min_eig, nz_min)
    n_new, O_new, l_new, st_new = n_prev.copy(), O_prev.copy(), l_prev.copy(), st_prev.copy()
    ref_new, n_out, s_out = np.zeros(k), np.full((k, 3), np.nan), np.full((k, 2), np.nan)
    cov_out, O_out = np.full((k, 2, 2), np.nan), np.full((k, 3, 3), np.nan)
    mean_resp, rms_out = np.full(k, np.nan), np.full(k, np.nan)
    R, buf = np.empty(m), np.empty(m)
    for i in range(k):
        o = ok[i] and n_in[i] >= min_sites and rms[i] <= max_rms and np.isfinite(O[i]).all()
        ok[i] = o
        if not o:
            continue
        n_new[i], O_new[i], l_new[i], st_new[i] = n[i], O[i], l[i], st[i]
        sr = 0.0
        for j in range(m):
            R[j] = D[i, j, 2]
            sr += inl[i, j] * D[i, j, 2]
        ref_new[i] = _median(R, inl[i], buf)
        sgn = -1.0 if n[i, 2] < 0 else 1.0
        for r in range(3):
            n_out[i, r] = sgn * n[i, r]
        if abs(n_out[i, 2]) > nz_min:
            s_out[i, 0], s_out[i, 1] = n_out[i, 0] / n_out[i, 2], n_out[i, 1] / n_out[i, 2]
        cov_out[i] = cov[i]
        O_out[i] = O[i]
        mean_resp[i] = sr / max(n_in[i], 1)
        rms_out[i] = rms[i]
    # the tracked lines' new sites (me_conic.resample on the subset, its line indices mapped back)
    tr = np.flatnonzero(ok)
    t = tr.shape[0]
    Ot, lt, stt, Pt, it = np.empty((t, 3, 3)), np.empty((t, 3)), np.empty(t, np.bool_), np.empty((t, m, 2)), \
        np.empty((t, m), np.bool_)
    for a in range(t):
        Ot[a], lt[a], stt[a], Pt[a], it[a] = O_new[tr[a]], l_new[tr[a]], st_new[tr[a]], Pf[tr[a]], inl[tr[a]]
    p1, n1, i1 = _resample(Ot, lt, stt, Pt, it, step_px, margin_steps, cam, max_fill, break_steps)
    for q in range(i1.shape[0]):
        i1[q] = tr[i1[q]]
    return (count, Pf, inl, ok, n_new, O_new, l_new, st_new, ref_new, n_out, s_out, cov_out, n_found, n_in,
            mean_resp, rms_out, O_out, p1, n1, i1)


def track_conic_frame(image: np.ndarray, plan, flat: tuple, ranges: np.ndarray, k: int, camera: CentralCamera,
                      ref: np.ndarray, O_prev: np.ndarray, l_prev: np.ndarray, st_prev: np.ndarray, n_prev: np.ndarray,
                      cfg) -> tuple:
    """One frame of the pixel-conic model when no line is being (re)initialised, a camera without
    lens distortion: the search (:func:`catavs.image.me_jit.search_sites`), likelihood test, the
    curve fit (:func:`robust_fit`), s (:func:`fit_spheres`), the state update and the tracked lines'
    resampling (:func:`resample`) in one compiled call after OpenCV's ``remap``/``filter2D``; the same
    steps and arithmetic as those kernels, hence as the reference. ``plan`` a
    :class:`catavs.image.me_jit.SearchPlan`, ``cfg`` the :class:`catavs.image.me.MEConfig`.
    Returns (n_searched, Pf, inl, ok, n, Omega_px, l, straight, ref, n_out, s, cov_s, n_found, n_inliers,
    mean_response, rms_px, Omega_out, new sites (N, 2), their normals (N, 2), their lines (N,))."""
    P, Nr, line, _, _ = flat
    rmax, H = int(ranges.max(initial=0)), plan.H
    if line.shape[0]:
        mx, my = _maps(P, Nr, plan.j(rmax), plan.t)
        vals = cv2.remap(image, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        prof = _profiles(vals, line.shape[0], plan.t.size)
        resp = [cv2.filter2D(prof, -1, kk, anchor=(H, 0)) for kk in plan.kks]
    else:
        resp = [np.zeros((0, 2 * (rmax + H) + 1), np.float32)]
    K, c = camera.K, np.ascontiguousarray
    return _conic_frame(P, Nr, line, int(k), resp[0], resp[-1], len(resp) == 2, ranges, rmax, H, ref,
                        float(cfg.threshold), float(cfg.likelihood_ratio), c(O_prev, float), c(l_prev, float),
                        c(st_prev, np.bool_), c(n_prev, float),
                        _cam_tuple(camera), bool(camera.xi == 0), int(cfg.conic_iter), float(cfg.min_scale_px),
                        float(cfg.simpler_f), int(cfg.feature_iter), cfg.feature_fit == "robust", int(cfg.min_sites),
                        float(cfg.max_rms_px), float(cfg.sample_step_px), float(cfg.margin_steps), float(K[0, 2]),
                        float(K[1, 2]), TUKEY_C, MAD_TO_SIGMA, SIMPLER_FLOOR_PX, MIN_SCALE_PX, MIN_INLIERS,
                        MIN_EIG_RATIO, DEGENERATE_NZ, MAX_FILL, BREAK_STEPS)
