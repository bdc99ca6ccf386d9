"""Moving-edge tracking of line images (circles, ellipses, parabolas, hyperbolas, straight lines).

Modelled on ViSP's vpMe / vpMeEllipse (the paper's Section IV-B-2), with two models of a line
(:class:`MEConfig` ``model``):

* ``"sphere"`` (the default): the state of a line is its interpretation-plane normal n (3,) in
  the ESTIMATED camera's mirror frame: the image curve is the image of the great circle
  ``n . X = 0``, ``X(psi) = cos psi a + sin psi b`` ((a, b) an orthonormal basis of the plane), one
  model for every mirror (xi in [0, 1]), plus the arc ``[psi0, psi1]`` where edges were found and
  the sites (M, 2) px to search next. Two parameters, but only as good as the calibration: with a
  wrong one the true curve is not the image of any great circle (px of systematic residuals).
* ``"pixel-conic"``: calibration-free, as vpMeEllipse: the state is the image curve in pixels, a
  conic Omega_px (3x3, Frobenius-normalised; a circle or a double line when those suffice) plus
  the sites, kept in their order along the curve (:mod:`catavs.image.me_conic`). The estimated
  camera only turns the inliers into the reported s.

Per frame, for all lines at once: (1) one ``cv2.remap`` (bilinear) samples every candidate of every
site: offsets ``-range..+range`` px (1 px steps) along the site's normal, each a profile across the
curve averaged over tangent offsets and correlated with a zero-mean mask, "ridge" (Mexican hat
matched to a bright tape of width ``mask_width_px``) or "edge" (derivative of Gaussian,
``|response|`` as vpMe); the best candidate (sub-pixel by a parabola) is kept if its response
(contrast, grey levels) reaches ``threshold`` and ``likelihood_ratio`` x the line's median response
of the previous frame.

Sphere model: (2) robust great-circle fit (lift with the estimated camera, IRLS Tukey on
pixel residuals): low-weight sites are outliers; (3) new sites every ``sample_step_px`` of image arc
along the arc spanned by the inliers, extended by ``margin_steps`` steps at both ends (so the arc
grows and shrinks with the motion), normals from the tangent (finite difference in psi).
A line with fewer than ``min_sites`` inliers, an invalid fit (``n_z ~ 0``, too short an arc) or
``rms > max_rms_px`` is LOST: its s is NaN and valid False; next frame its whole visible great
circle (from its last good n) is searched with ``init_range_px`` (re-initialisation), and fitted
with the reference :func:`catavs.image.fit.fit_great_circle_robust` (robust start, no prediction).

Pixel-conic model: (2) IRLS Tukey fit of the pixel curve on the Sampson distances, warm-started
from the last one (a least-median start when (re)initialising), batched over lines
(:func:`catavs.image.me_conic.robust_fit`); (3) s from a least-squares great-circle fit of the
inliers lifted with the estimated camera (:func:`catavs.image.me_conic.fit_spheres`: what the
estimated camera says about the tracked curve); (4) the inliers projected onto the curve, gaps
filled and both ends extended by ``margin_steps`` steps walking along the curve, sites every
``sample_step_px`` along that polyline, normals the conic's gradient
(:func:`catavs.image.me_conic.resample`). LOST as above, with the rms against the pixel curve; a
(re)initialisation samples the great circle of the expected (the last good) s as the sphere model,
and its first fit switches the line to its pixel curve.
The vectorised kernels are in :mod:`catavs.image.me_core` and :mod:`catavs.image.me_conic`; the
sphere model's search, likelihood test, fit and resampling (and the pixel-conic model's search and
re-initialisation sampling) run compiled (:mod:`catavs.image.me_jit`, numba) unless
``MEConfig(kernels="numpy")`` asks for the numpy reference; both give the same results (to 1e-9,
``tests/test_me_jit.py``).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from scipy.optimize import linear_sum_assignment

from catavs.camera import CentralCamera
from catavs.errors import ShapeError
from catavs.features import features_from_normal, normal_from_features
from catavs.image import me_conic, me_conic_jit, me_core, me_jit
from catavs.image.me_conic import robust_start, usable
from catavs.image.me_core import (
    TWO_PI,
    cross,
    fit_each,
    mask_kernel,
    masked_median,
    plane_basis,
)
from catavs.lines import conic_pixels

FULL = (0.0, TWO_PI)
STATUS = np.array(["lost", "tracked", "recovered"])


@dataclass(frozen=True)
class MEConfig:
    """Tracker settings (pixels, grey levels).

    sample_step_px: site spacing along the curve; range_px / init_range_px: search half-range along
    the normal when tracking / (re)initialising; mask: "ridge" (bright tape on a darker background)
    or "edge" (step, sign-insensitive); mask_width_px: expected tape width (edge: blur scale), the
    mask being a Mexican hat / derivative of Gaussian of sigma ``mask_width_px / 2``, half-width
    ``ceil(2.5 sigma)``, averaged over ``tangent_offsets_px`` along the curve and scaled to the
    contrast of an ideal tape (step) of that width; threshold: minimum contrast of a found edge;
    likelihood_ratio: minimum response relative to the line's previous median (0 disables);
    min_sites: fewest inliers of a tracked line; margin_steps: arc extension at both ends (steps);
    max_rms_px: largest inlier rms of a tracked line; fit: "batched" (IRLS Tukey on the Sampson
    pixel residuals of :mod:`catavs.image.fit`, vectorised over lines, warm-started from the
    prediction, ``irls_iter`` Gauss-Newton steps, scale floor ``min_scale_px``) or "robust"
    (:func:`catavs.image.fit.fit_great_circle_robust` line by line, ~20x slower) -- (re)initialising
    lines always use the latter; init_refine: tracking passes on the first image after an init.
    model: "sphere" (great circles of the estimated camera) or "pixel-conic" (calibration-free pixel
    curves, module doc); pixel-conic only: conic_iter, IRLS steps of the curve fit; simpler_f, the F
    test threshold below which a circle or a straight line replaces the general conic
    (:func:`catavs.image.me_conic.robust_fit`); feature_iter, steps of the great-circle fit of s
    (x 4 when (re)initialising); feature_fit: "ls" (least squares on the inliers) or "robust"
    (Tukey, as :func:`catavs.image.fit.fit_great_circle_robust`: with a wrong calibration its
    residuals are systematic and it rejects parts of the curve, so s jumps by ~1e-2).
    """

    sample_step_px: float = 10.0
    range_px: int = 4
    init_range_px: int = 15
    mask: str = "ridge"
    mask_width_px: float = 4.0
    tangent_offsets_px: tuple = (-2.0, 0.0, 2.0)
    threshold: float = 20.0
    likelihood_ratio: float = 0.3
    min_sites: int = 8
    margin_steps: float = 2.0
    max_rms_px: float = 3.0
    fit: str = "batched"
    irls_iter: int = 2
    min_scale_px: float = 0.1
    init_refine: int = 2
    model: str = "sphere"
    conic_iter: int = 2
    simpler_f: float = 4.0
    feature_iter: int = 2
    feature_fit: str = "ls"
    kernels: str = "compiled"

    def __post_init__(self) -> None:
        if self.kernels not in ("compiled", "numpy"):
            raise ValueError(f"kernels must be 'compiled' or 'numpy' (got {self.kernels!r})")
        if self.mask not in ("ridge", "edge") or self.fit not in ("batched", "robust"):
            raise ValueError(f"mask must be 'ridge' or 'edge' and fit 'batched' or 'robust' (got {self.mask!r}, "
                             f"{self.fit!r})")
        if self.model not in ("sphere", "pixel-conic") or self.feature_fit not in ("ls", "robust"):
            raise ValueError(f"model must be 'sphere' or 'pixel-conic' and feature_fit 'ls' or 'robust' (got "
                             f"{self.model!r}, {self.feature_fit!r})")
        if self.sample_step_px <= 0 or self.range_px < 1 or self.init_range_px < self.range_px or self.min_sites < 5:
            raise ValueError("need sample_step_px > 0, 1 <= range_px <= init_range_px and min_sites >= 5")


@dataclass(frozen=True, eq=False)
class TrackResult:
    """One frame, k lines. s (k, 2) and n (k, 3): NaN where not valid; cov_s (k, 2, 2) (s units^2);
    valid (k,); status (k,) "tracked" / "recovered" / "lost"; n_searched, n_found, n_inliers (k,)
    site counts; mean_response (k,) grey levels; rms_px (k,) px; sites: k arrays (M_i, 2) px, the
    inlier edge points found this frame; Omega_px (k, 3, 3): the pixel curves (pixel-conic model;
    NaN where not valid), None with the sphere model."""

    s: np.ndarray
    cov_s: np.ndarray
    valid: np.ndarray
    n: np.ndarray
    status: np.ndarray
    n_searched: np.ndarray
    n_found: np.ndarray
    n_inliers: np.ndarray
    mean_response: np.ndarray
    rms_px: np.ndarray
    sites: list
    Omega_px: np.ndarray | None = None


class MultiLineTracker:
    """k lines tracked together: one remap for all their sites, one batched fit, one resampling.

    State (read-only attributes): ``n`` (k, 3) last good normals (estimated camera's mirror frame),
    ``lost`` (k,), ``arcs`` (k, 2) rad on the basis ``a``, ``b`` (k, 3) of each plane (carried from
    frame to frame by minimal rotation), ``sites`` (list of (M_i, 2) px, the sites to search next);
    pixel-conic model: ``Omega_px`` (k, 3, 3), ``l`` (k, 3), ``straight`` (k,) the last good pixel
    curves (:mod:`catavs.image.me_conic`), and ``n`` the normals of the last good s.
    Deterministic: the same images give the same results.
    """

    def __init__(self, camera_est: CentralCamera, config: MEConfig = MEConfig()):
        self.camera, self.config, self._kern = camera_est, config, mask_kernel(config.mask, config.mask_width_px)
        self._k = me_jit if config.kernels == "compiled" else me_core  # the kernels (module doc)
        self._c = me_conic_jit if config.kernels == "compiled" else me_conic  # the pixel-conic model's
        self._plan = me_jit.SearchPlan(self._kern, config.tangent_offsets_px) if config.kernels == "compiled" else None
        self._set(np.zeros((0, 3)))

    def _set(self, n: np.ndarray) -> None:
        k = n.shape[0]
        self.n, self.lost, self.arcs, self.ref = n, np.ones(k, bool), np.tile(FULL, (k, 1)), np.zeros(k)
        self.a, self.b = plane_basis(n) if k else (n, n)
        self.status = STATUS[np.zeros(k, int)]
        if self.config.model == "pixel-conic":  # the pixel curves (set by the first fit)
            self.Omega_px, self.l, self.straight = np.zeros((k, 3, 3)), np.zeros((k, 3)), np.zeros(k, bool)
        self._resample()

    def _resample(self) -> None:
        cfg = self.config
        arcs = np.where(self.lost[:, None], [FULL], self.arcs)
        self._flat = self._k.sample_arcs(self.camera, self.a, self.b, arcs, cfg.sample_step_px,
                                         1024 if self.lost.any() else 128)

    @property
    def sites(self) -> list:
        p, _, line, _, _ = self._flat
        return np.split(p, np.searchsorted(line, np.arange(1, self.n.shape[0])))

    def init_from_features(self, image: np.ndarray, s_expected: np.ndarray) -> TrackResult:
        """(Re)initialise from expected features s (k, 2) (estimated camera): the whole visible
        great circle of each is searched with ``init_range_px``, then ``init_refine`` passes."""
        self._set(normal_from_features(np.asarray(s_expected, dtype=float).reshape(-1, 2)))
        res = self.track(image)
        for _ in range(self.config.init_refine):
            res = self.track(image)
        return res

    def init_by_detection(self, image: np.ndarray, k: int, s_hint: np.ndarray | None = None) -> TrackResult:
        """Detect k line images in a paracatadioptric image (xi = 1, equal focal lengths).

        cv2.HoughCircles candidates (centre, radius px) are kept when consistent with a line's
        image, the circle of centre (B3, B4) and radius sqrt(1 + B3^2 + B4^2) (normalised units);
        up to 3k are refined by tracking and de-duplicated; the k with most inliers are kept, or
        with s_hint (k, 2) those matching the hints (minimum total |s - s_hint|), in hint order.
        Fewer than k lines when fewer are found.
        """
        cam = self.camera
        gamma = abs(cam.K[0, 0])
        if cam.xi != 1.0 or not np.isclose(gamma, abs(cam.K[1, 1]), rtol=1e-6) or cam.K[0, 1] != 0:
            raise ValueError("init_by_detection needs a paracatadioptric camera (xi = 1, equal focals)")
        circles = cv2.HoughCircles(cv2.GaussianBlur(image, (5, 5), 1.0), cv2.HOUGH_GRADIENT, dp=2,
                                   minDist=0.05 * gamma, param1=120, param2=40, minRadius=int(0.9 * gamma),
                                   maxRadius=int(np.hypot(gamma, np.hypot(cam.width_px, cam.height_px))))
        cands = []
        for cx, cy, r in (circles[0] if circles is not None else np.zeros((0, 3))):
            s = cam.pixels_to_normalized(np.array([cx, cy], dtype=float))
            rho = np.sqrt(1.0 + s @ s)
            if abs(r / gamma - rho) < 0.1 * rho and all(np.linalg.norm(s - c) > 0.05 for c in cands):
                cands.append(s)
        res = self.init_from_features(image, np.array(cands[: 3 * k]).reshape(-1, 2))
        keep = []
        for i in np.argsort(-res.n_inliers, kind="stable"):
            if res.valid[i] and all(np.linalg.norm(res.s[i] - res.s[j]) > 0.02 * (1 + np.linalg.norm(res.s[i]))
                                    for j in keep):
                keep.append(i)
        if s_hint is not None and keep:
            cost = np.linalg.norm(res.s[keep][:, None] - np.asarray(s_hint, float)[None], axis=2)
            rows, cols = linear_sum_assignment(cost)
            keep = [keep[r] for r in rows[np.argsort(cols)]]
        return self.init_from_features(image, res.s[keep[:k]])

    def track(self, image: np.ndarray) -> TrackResult:
        """One frame (H, W) uint8: search, fit, update and resample every line (module doc)."""
        cfg, cam, k = self.config, self.camera, self.n.shape[0]
        if image.ndim != 2 or image.dtype != np.uint8:
            raise ShapeError(f"image: expected a (H, W) uint8 array, got {image.shape} {image.dtype}")
        if cfg.model == "pixel-conic":
            return self._track_conic(image)
        if self._plan is not None:
            return self._track_fused(image)
        P, Nr, line, psi, speed = self._flat
        off, resp = self._k.search_sites(image, P, Nr, np.where(self.lost, cfg.init_range_px, cfg.range_px)[line],
                                         self._kern, cfg.tangent_offsets_px)
        found = (resp >= cfg.threshold) & (resp >= cfg.likelihood_ratio * self.ref[line])
        D, count = self._k.scatter_sites(P, off, Nr, resp, found, psi, speed, line, k)  # u, v, resp, found, psi, speed
        Pf, R = D[..., :2], D[..., 2]
        X, g, F = self._k.lift_with_gradient(cam, Pf, self.n)
        F &= D[..., 3] > 0
        ab = np.stack([self.a, self.b], axis=2)
        n, cov, inl, rms, ok = self._k.fit_batched(X, g, F, self.n, ab, cfg.irls_iter, cfg.min_scale_px)
        ref = self.lost if cfg.fit == "batched" else np.ones(k, bool)
        if ref.any():  # (re)initialisation: the reference fit (robust start, no prediction needed)
            n[ref], cov[ref], inl[ref], rms[ref], ok[ref] = fit_each(Pf[ref], F[ref], cam)
        n = np.where(np.sum(n * self.n, axis=1, keepdims=True) < 0, -n, n)  # continuity of n, hence of (a, b)
        n_in = inl.sum(axis=1)
        ok &= (n_in >= cfg.min_sites) & (rms <= cfg.max_rms_px)
        o1 = ok[:, None]
        self.status = STATUS[ok * (1 + self.lost)]
        self.n = np.where(o1, n, self.n)
        a = self.a - self.n * np.sum(self.n * self.a, axis=1, keepdims=True)  # (a, b): minimal rotation
        self.a = a / np.sqrt(np.sum(a * a, axis=1, keepdims=True))
        self.b = cross(self.n, self.a)
        self.arcs = np.where(o1, self._k.inlier_arcs(D[..., 4], D[..., 5], inl | ~o1,
                                                     cfg.margin_steps * cfg.sample_step_px), [FULL])
        self.ref = np.where(ok, masked_median(inl)(R), 0.0)
        self.lost = ~ok
        self._resample()
        n_out = np.where(o1, np.where(n[:, 2:] < 0, -n, n), np.nan)  # reported with n_z >= 0
        return TrackResult(features_from_normal(n_out)[0], np.where(o1[..., None], cov, np.nan), ok, n_out,
                           self.status, count, F.sum(axis=1), n_in,
                           np.where(ok, np.sum(inl * R, axis=1) / np.maximum(n_in, 1), np.nan),
                           np.where(ok, rms, np.nan), [Pf[i][inl[i]] for i in range(k)])

    def _track_fused(self, image: np.ndarray) -> TrackResult:
        """:meth:`track` (sphere model, compiled kernels, with or without lens distortion) in two fused
        compiled calls (:func:`catavs.image.me_jit.track_sphere_frame`,
        :func:`~catavs.image.me_jit.update_sphere_state`) instead of ~60 numpy operations between the
        kernels: the same steps and arithmetic."""
        cfg, cam, k = self.config, self.camera, self.n.shape[0]
        ranges = np.where(self.lost, cfg.init_range_px, cfg.range_px)[self._flat[2]]
        D, count, Pf, F, n, cov, inl, rms, ok = me_jit.track_sphere_frame(
            image, self._plan, self._flat, ranges, k, cam, self.ref, self.n, self.a, self.b, cfg.threshold,
            cfg.likelihood_ratio, cfg.irls_iter, cfg.min_scale_px)
        ref = self.lost if cfg.fit == "batched" else np.ones(k, bool)
        if ref.any():  # (re)initialisation: the reference fit (robust start, no prediction needed)
            n[ref], cov[ref], inl[ref], rms[ref], ok[ref] = fit_each(Pf[ref], F[ref], cam)
        (self.n, self.a, self.b, self.arcs, self.ref, ok, status, n_out, s, cov_s, n_found, n_in, mean_resp,
         rms_px) = me_jit.update_sphere_state(D, F, n, cov, inl, rms, ok, self.n, self.a, self.lost, cfg.min_sites,
                                              cfg.max_rms_px, cfg.margin_steps * cfg.sample_step_px)
        self.status, self.lost = STATUS[status], ~ok
        self._resample()
        return TrackResult(s, cov_s, ok, n_out, self.status, count, n_found, n_in, mean_resp, rms_px,
                           [Pf[i][inl[i]] for i in range(k)])

    def _track_conic(self, image: np.ndarray) -> TrackResult:
        """:meth:`track` in the calibration-free mode (module doc): pixel conics, s from the inliers."""
        cfg, cam, k, lost = self.config, self.camera, self.n.shape[0], self.lost
        if self._plan is not None and not lost.any() and not cam.has_distortion:
            return self._track_conic_fused(image)
        P, Nr, line, _, _ = self._flat
        count = np.bincount(line, minlength=k)
        pos = np.arange(line.size) - (np.cumsum(count) - count)[line]
        off, resp = self._k.search_sites(image, P, Nr, np.where(lost, cfg.init_range_px, cfg.range_px)[line],
                                 self._kern, cfg.tangent_offsets_px)
        found = (resp >= cfg.threshold) & (resp >= cfg.likelihood_ratio * self.ref[line])
        D = np.zeros((k, int(count.max(initial=1)), 4))  # per line: u, v, response, found
        D[line, pos] = np.column_stack([P + off[:, None] * Nr, resp, found])
        Pf, R = D[..., :2], D[..., 2]
        F = (D[..., 3] > 0) & usable(cam, Pf)
        force = cam.xi == 0  # a perspective model: straight images
        O0, l0, st0 = self.Omega_px.copy(), self.l.copy(), self.straight.copy()
        with np.errstate(over="ignore", invalid="ignore", divide="ignore"):  # lines without sites: lost below
            if lost.any():  # (re)initialisation: robust start, among others from the expected great circle's image
                lg = self.n[lost] @ cam.K_inv
                lg /= np.maximum(np.hypot(lg[:, 0], lg[:, 1]), 1e-300)[:, None]
                O0[lost], l0[lost], st0[lost] = robust_start(Pf[lost], F[lost],
                                                             conic_pixels(self.n[lost], cam.xi, cam.K), lg, force)
            O, l, st, w, rms = self._c.robust_fit(Pf, F, O0, l0, st0, ~lost, force, cfg.conic_iter,
                                                  cfg.min_scale_px, cfg.simpler_f)
        inl = w > 0
        n_in = inl.sum(axis=1)
        n, cov, ok = self._c.fit_spheres(cam, Pf, inl, self.n, lost,
                                         4 * cfg.feature_iter if lost.any() else cfg.feature_iter,
                                         cfg.feature_fit == "robust")
        ok &= (n_in >= cfg.min_sites) & (rms <= cfg.max_rms_px) & np.isfinite(O).all(axis=(1, 2))
        o1 = ok[:, None]
        self.status = STATUS[ok * (1 + lost)]
        self.n = np.where(o1, n, self.n)
        self.Omega_px = np.where(o1[..., None], O, self.Omega_px)
        self.l, self.straight = np.where(o1, l, self.l), np.where(ok, st, self.straight)
        self.ref = np.where(ok, masked_median(inl)(R), 0.0)
        self.lost = ~ok
        self._resample_conic(Pf, inl)
        n_out = np.where(o1, np.where(n[:, 2:] < 0, -n, n), np.nan)  # reported with n_z >= 0
        return TrackResult(features_from_normal(n_out)[0], np.where(o1[..., None], cov, np.nan), ok, n_out,
                           self.status, count, F.sum(axis=1), n_in,
                           np.where(ok, np.sum(inl * R, axis=1) / np.maximum(n_in, 1), np.nan),
                           np.where(ok, rms, np.nan), [Pf[i][inl[i]] for i in range(k)],
                           np.where(o1[..., None], O, np.nan))

    def _track_conic_fused(self, image: np.ndarray) -> TrackResult:
        """:meth:`_track_conic` (compiled kernels, no line (re)initialising, no lens distortion) in one
        compiled call after OpenCV's ``remap``/``filter2D`` (:func:`catavs.image.me_conic_jit.track_conic_frame`):
        the same steps and arithmetic."""
        cfg, k = self.config, self.n.shape[0]
        ranges = np.full(self._flat[2].shape[0], cfg.range_px, np.int64)
        c = np.ascontiguousarray
        P, Nr, line = c(self._flat[0], float), c(self._flat[1], float), c(self._flat[2], np.int64)
        flat = (P, Nr, line) + tuple(self._flat[3:])  # the types warm_up compiled: no compile in a running loop
        (count, Pf, inl, ok, self.n, self.Omega_px, self.l, self.straight, self.ref, n_out, s, cov_s, n_found, n_in,
         mean_resp, rms_px, O_out, p1, n1, i1) = me_conic_jit.track_conic_frame(
            image, self._plan, flat, ranges, k, self.camera, c(self.ref, float), self.Omega_px,
            self.l, self.straight, self.n, cfg)
        self.status, self.lost = STATUS[ok * 1], ~ok
        if ok.all():
            z = np.zeros(i1.size)
            self._flat = (p1, n1, i1, z, z)
        else:
            self._resample_conic(Pf, inl, (p1, n1, i1))
        return TrackResult(s, cov_s, ok, n_out, self.status, count, n_found, n_in, mean_resp, rms_px,
                           [Pf[i][inl[i]] for i in range(k)], O_out)

    def _resample_conic(self, Pf: np.ndarray, inl: np.ndarray, tracked: tuple | None = None) -> None:
        """Sites of the tracked lines along their pixel curves, of the lost ones on their last good
        great circle (re-initialisation, as the sphere model). ``tracked``: the tracked lines' sites,
        normals and line indices when already resampled (the fused frame)."""
        cfg, ok = self.config, ~self.lost
        tr, ls = np.flatnonzero(ok), np.flatnonzero(self.lost)
        if tracked is None:
            p1, n1, i1 = self._c.resample(self.Omega_px[ok], self.l[ok], self.straight[ok], Pf[ok], inl[ok],
                                          cfg.sample_step_px, cfg.margin_steps, self.camera)
            i1 = tr[i1]
        else:
            p1, n1, i1 = tracked
        if ls.size:
            a, b = plane_basis(self.n[ls])
            p2, n2, i2, _, _ = self._k.sample_arcs(self.camera, a, b, np.tile(FULL, (ls.size, 1)),
                                                   cfg.sample_step_px, 1024)
        else:
            p2, n2, i2 = np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0, int)
        line = np.concatenate([i1, ls[i2]])
        o = np.argsort(line, kind="stable")
        z = np.zeros(line.size)
        self._flat = (np.concatenate([p1, p2])[o], np.concatenate([n1, n2])[o], line[o], z, z)


class LineTracker(MultiLineTracker):
    """One line: :class:`MultiLineTracker` with k = 1 (s (2,) in, results with k = 1)."""

    def init_from_features(self, image: np.ndarray, s_expected: np.ndarray) -> TrackResult:
        """Initialise from expected features s (2,)."""
        return super().init_from_features(image, np.asarray(s_expected, dtype=float).reshape(1, 2))

    def init_by_detection(self, image: np.ndarray, k: int = 1, s_hint: np.ndarray | None = None) -> TrackResult:
        """Detect one line image (paracatadioptric), see :meth:`MultiLineTracker.init_by_detection`."""
        return super().init_by_detection(image, 1, None if s_hint is None else np.reshape(s_hint, (1, 2)))
