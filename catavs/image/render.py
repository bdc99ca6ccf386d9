"""Synthetic 8-bit images of a scene of lines and marks through any central camera.

A scene (frame ``o``) holds *strips* — physical tapes of width ``width_m`` centred on a 3-D line,
lying in a surface with normal ``surface_normal`` (a ceiling line, a painted edge), limited to
``extent_m`` either side of the line's closest point to the scene origin — and *marks*: white
disks (the eye-to-hand target's dots). :func:`render` draws them as seen by the TRUE camera at
``T_camera_scene``: strips as anti-aliased polygons between the projections of their two edges
(OpenCV ``fillPoly`` with 1/16 px precision), marks analytically (exact coverage of a disk of the
mark's projected radius, so the centroid of a clean mark is its projected centre), then optional
Gaussian blur and sensor noise, and black outside the mirror's visible region. Lens distortion
(:class:`~catavs.camera.CentralCamera` ``distortion``) acts through ``camera.project`` and ``lift``.

Ground truth comes with each frame: the true s of every strip's line and the true mark centres.
"""

from __future__ import annotations

import os
import threading
from dataclasses import dataclass, field
from functools import lru_cache

import cv2
import numpy as np

from catavs.camera import CentralCamera
from catavs.errors import ShapeError
from catavs.features import features_from_normal
from catavs.geometry import cross3, transform_points
from catavs.image.render_jit import strip_edges_px, strip_polygon_runs
from catavs.lines import PluckerLine

#: Samples along each strip (angles on the half great circle of its line).
STRIP_SAMPLES = 160
_SHIFT = 4  # fillPoly fixed-point bits: 1/16 px
_UNIFORM = np.linspace(-1.0, 1.0, STRIP_SAMPLES)[None, :]  # samples over a strip's extent (x extent)
_NEAR = np.tan(np.linspace(-1.45, 1.45, STRIP_SAMPLES))[None, :]  # and near its closest point (x distance)


@dataclass(frozen=True)
class Strip:
    """A tape of width ``width_m`` along a line (given in the scene frame)."""

    line: PluckerLine
    width_m: float = 0.02
    extent_m: float = 3.0
    intensity: int = 230
    surface_normal: tuple[float, float, float] | None = None  # None: faces the scene origin


@dataclass(frozen=True)
class Mark:
    """A disk of radius ``radius_m`` centred at ``centre_m`` (scene frame), facing the camera."""

    centre_m: tuple[float, float, float]
    radius_m: float = 0.015
    intensity: int = 255


@dataclass(frozen=True)
class Scene:
    strips: tuple[Strip, ...] = ()
    marks: tuple[Mark, ...] = ()
    background: int = 40


@dataclass(frozen=True)
class RenderOptions:
    """Blur (Gaussian sigma, px; 0 = none) and additive Gaussian sensor noise (grey levels).

    noise_rng: "randn" (default: every frame's noise drawn afresh by ``cv2.randn``, seeded from the
    render's rng: the frames every built-in scenario and dataset was made with)
    or "bank" (opt-in, faster, OTHER pixels: a bank of two frames' worth of rounded Gaussian noise is drawn once per
    image size and sigma, and each frame adds a window of it at an offset drawn from the rng, as
    ViSP's anchor benchmark does; each pixel's noise is N(0, sigma) rounded, but successive frames'
    noise are shifted windows of one bank, not independent draws).
    """

    blur_sigma_px: float = 0.0
    noise_sigma: float = 0.0
    noise_rng: str = "randn"

    def __post_init__(self) -> None:
        if self.noise_rng not in ("randn", "bank"):
            raise ValueError(f"noise_rng must be 'randn' or 'bank' (got {self.noise_rng!r})")


@dataclass(frozen=True, eq=False)
class Frame:
    """A rendered image (H, W) uint8 and its ground truth."""

    image: np.ndarray
    s_true: np.ndarray  # (k, 2) per strip; NaN where degenerate
    marks_px: np.ndarray  # (m, 2) projected mark centres (NaN if not visible)
    marks_visible: np.ndarray  # (m,) bool
    T_camera_scene: np.ndarray = field(repr=False)


@lru_cache(maxsize=8)
def _visible_region(xi: float, K_bytes: bytes, width: int, height: int, max_angle: float,
                    distortion: tuple = (0.0, 0.0, 0.0, 0.0)) -> np.ndarray:
    cam = CentralCamera(xi, np.frombuffer(K_bytes).reshape(3, 3).copy(), width, height, max_angle, distortion)
    v, u = np.mgrid[0:height, 0:width]
    _, ok = cam.lift(np.stack([u, v], axis=-1).astype(float))
    return ok


def visible_region(camera: CentralCamera) -> np.ndarray:
    """Boolean (H, W) mask of the pixels inside the mirror's field of view (cached per camera)."""
    return _visible_region(float(camera.xi), camera.K.tobytes(), camera.width_px, camera.height_px,
                           float(camera.max_view_angle_rad), camera.distortion)


@lru_cache(maxsize=8)
def _mask_u8_cached(xi: float, K_bytes: bytes, width: int, height: int, max_angle: float,
                    distortion: tuple = (0.0, 0.0, 0.0, 0.0)) -> np.ndarray | None:
    ok = _visible_region(xi, K_bytes, width, height, max_angle, distortion)
    return None if ok.all() else np.where(ok, 255, 0).astype(np.uint8)


def _mask_u8(camera: CentralCamera) -> np.ndarray | None:
    return _mask_u8_cached(float(camera.xi), camera.K.tobytes(), camera.width_px, camera.height_px,
                           float(camera.max_view_angle_rad), camera.distortion)


class _StripArrays:
    """What :func:`_strip_polygons` and :func:`render` derive from a scene's strips alone (scene
    frame), computed once per scene (scenes are frozen): the lines stacked, the closest points
    ``p0_o = h (u x n)``, the extents, half widths, surface normals and the lines as one PluckerLine."""

    def __init__(self, strips: tuple[Strip, ...]):
        self.n_o = np.stack([st.line.n for st in strips])
        self.u_o = np.stack([st.line.u for st in strips])
        self.h_o = np.array([float(st.line.h) for st in strips])
        self.p0_o = self.h_o[:, None] * cross3(self.u_o, self.n_o)
        self.ext = np.array([st.extent_m for st in strips])
        self.half_w = (0.5 * np.array([st.width_m for st in strips]))[:, None, None]
        self.surface = [None if st.surface_normal is None else np.asarray(st.surface_normal, float) for st in strips]
        self.lines = PluckerLine(self.n_o, self.u_o, self.h_o)


_STRIPS: dict[int, tuple[tuple, _StripArrays]] = {}  # id(strips) -> (strips, arrays)
_SCRATCH = threading.local()  # per-thread noise buffers (render may run in several threads)


def _strip_arrays(strips: tuple[Strip, ...]) -> _StripArrays:
    hit = _STRIPS.get(id(strips))
    if hit is not None and hit[0] is strips:
        return hit[1]
    arrays = _StripArrays(strips)
    if len(_STRIPS) > 64:
        _STRIPS.clear()
    _STRIPS[id(strips)] = (strips, arrays)
    return arrays


@lru_cache(maxsize=4)
def _noise_bank(n: int, sigma: float) -> np.ndarray:
    """2n + 7 rounded N(0, sigma) values, float32 (RenderOptions noise_rng "bank"); a fixed seed."""
    bank = np.empty(2 * n + 7, np.float32)
    cv2.setRNGSeed(0x5EED)
    cv2.randn(bank, 0.0, float(sigma))
    return np.rint(bank, out=bank)


def _noise_f32(shape: tuple[int, int]) -> np.ndarray:
    buf = getattr(_SCRATCH, "noise", None)
    if buf is None or buf.shape != shape:
        buf = _SCRATCH.noise = np.empty(shape, np.float32)
    return buf


def _draw_noise_opencv(noise: np.ndarray, seed: int, sigma: float) -> np.ndarray:
    """The default noise: ``cv2.randn`` seeded with ``seed`` (OpenCV's RNG of the calling thread)
    into ``noise`` (H, W) float32, rounded half to even; returns ``noise``."""
    cv2.setRNGSeed(seed)
    cv2.randn(noise, 0.0, float(sigma))
    return np.rint(noise, out=noise)


def _add_noise_opencv(img: np.ndarray, seed: int, sigma: float) -> np.ndarray:
    """The default noise (:func:`_draw_noise_opencv`) into a reused float32 buffer, added to img
    (H, W) uint8, saturating (in the calling thread: the reference of :func:`render`'s overlap)."""
    noise = _draw_noise_opencv(_noise_f32(img.shape), seed, sigma)
    return cv2.add(img, noise, dtype=cv2.CV_8U)


_NOISE_POOL: list = []  # the one worker thread that draws the default noise (see _noise_worker)
_NOISE_POOL_LOCK = threading.Lock()


def _noise_worker():
    """The process's noise thread (made on first use, again in a forked child): :func:`render`
    hands it the default noise draw, which depends only on the seed, so OpenCV's generator runs
    while this thread projects, fills and blurs the strips (cv2 and numba's kernels release the
    GIL): the same pixels, 1.78 -> 1.40 ms wall per VGA blur+noise frame on two cores at low load
    (docs/performance.md section 9; under load the second core is busy and the gain goes)."""
    with _NOISE_POOL_LOCK:
        if not _NOISE_POOL:
            from concurrent.futures import ThreadPoolExecutor

            _NOISE_POOL.append(ThreadPoolExecutor(max_workers=1, thread_name_prefix="catavs-noise"))
        return _NOISE_POOL[0]


def _noise_after_fork() -> None:  # a forked child has no copy of the thread (nor of a lock's holder)
    global _NOISE_POOL_LOCK
    _NOISE_POOL.clear()
    _NOISE_POOL_LOCK = threading.Lock()


os.register_at_fork(after_in_child=_noise_after_fork)


def _strip_polygons(strips: tuple[Strip, ...], camera: CentralCamera, T_cs: np.ndarray,
                    polygons: str = "compiled") -> list[list[np.ndarray]]:
    """Fixed-point polygons (1/16 px) of every strip, batched over strips and samples (``polygons``:
    "compiled": the edges projected in a compiled kernel for a distortion-free camera, the runs in
    another; "numpy": the reference, the same int32 vertices)."""
    k = len(strips)
    R, t = T_cs[:3, :3], T_cs[:3, 3]
    sa = _strip_arrays(strips)
    u = sa.u_o @ R.T
    p0 = sa.p0_o @ R.T + t
    normals = np.stack([
        p0[i] / np.linalg.norm(p0[i]) if sn is None else R @ sn for i, sn in enumerate(sa.surface)])
    b = cross3(u, normals)
    b /= np.linalg.norm(b, axis=1, keepdims=True)
    ext = sa.ext
    lim = 4.0 * max(camera.width_px, camera.height_px)
    if polygons == "compiled" and not camera.has_distortion:  # the same doubles, compiled
        uv, vis = strip_edges_px(p0, u, b, sa.half_w[:, 0, 0], ext, _UNIFORM[0], _NEAR[0], float(camera.xi),
                                 camera.cos_view_limit + 1e-12, camera.K)
        return _runs_to_lists(*strip_polygon_runs(uv, vis, lim, _SHIFT), k)
    # uniform samples over the extent, plus samples dense near the point closest to the camera
    c = -np.sum(p0 * u, axis=1)  # abscissa of the closest point to the camera centre
    h = np.linalg.norm(p0 + c[:, None] * u, axis=1)
    uni = _UNIFORM * ext[:, None]
    near = c[:, None] + h[:, None] * _NEAR
    tt = np.sort(np.concatenate([uni, np.clip(near, -ext[:, None], ext[:, None])], axis=1), axis=1)
    centre = p0[:, None, :] + tt[..., None] * u[:, None, :]
    half = sa.half_w * b[:, None, :]
    uv, vis = camera.project(np.stack([centre + half, centre - half]))
    if polygons == "numpy":
        return _polygon_runs_numpy(uv, vis, lim, k)
    return _runs_to_lists(*strip_polygon_runs(uv, vis, lim, _SHIFT), k)  # the same polygons, compiled


def _runs_to_lists(pts: np.ndarray, runs: np.ndarray, k: int) -> list[list[np.ndarray]]:
    """strip_polygon_runs' (pts, runs) as one list of polygons (views of pts) per strip."""
    out: list[list[np.ndarray]] = [[] for _ in range(k)]
    for i, a, b in runs.tolist():
        out[i].append(pts[a:b])
    return out


def _polygon_runs_numpy(uv: np.ndarray, vis: np.ndarray, lim: float, k: int) -> list[list[np.ndarray]]:
    """The reference of :func:`catavs.image.render_jit.strip_polygon_runs` (what render did before)."""
    ok = vis[0] & vis[1] & (np.abs(uv).max(axis=(0, 3)) < lim)
    fixed = np.round(np.nan_to_num(uv) * (1 << _SHIFT)).astype(np.int32)
    out: list[list[np.ndarray]] = []
    for i in range(k):
        polys = []
        idx = np.flatnonzero(ok[i])
        for run in np.split(idx, np.flatnonzero(np.diff(idx) > 1) + 1):
            if run.size >= 2:
                polys.append(np.concatenate([fixed[0, i, run], fixed[1, i, run[::-1]]]))
        out.append(polys)
    return out


def _draw_mark(img: np.ndarray, centre_px: np.ndarray, radius_px: float, intensity: int) -> None:
    """Exact-coverage disk (supersampled 4x4), blended into a float image in place."""
    r = radius_px + 1.0
    x0, x1 = int(np.floor(centre_px[0] - r)), int(np.ceil(centre_px[0] + r)) + 1
    y0, y1 = int(np.floor(centre_px[1] - r)), int(np.ceil(centre_px[1] + r)) + 1
    x0, y0 = max(x0, 0), max(y0, 0)
    x1, y1 = min(x1, img.shape[1]), min(y1, img.shape[0])
    if x0 >= x1 or y0 >= y1:
        return
    sub = (np.arange(4) + 0.5) / 4.0 - 0.5
    ys = np.arange(y0, y1)[:, None, None, None] + sub[None, None, :, None]
    xs = np.arange(x0, x1)[None, :, None, None] + sub[None, None, None, :]
    inside = (xs - centre_px[0]) ** 2 + (ys - centre_px[1]) ** 2 <= radius_px**2
    cover = inside.mean(axis=(2, 3))
    patch = img[y0:y1, x0:x1]
    img[y0:y1, x0:x1] = patch * (1.0 - cover) + intensity * cover


def render(
    scene: Scene,
    camera: CentralCamera,
    T_camera_scene: np.ndarray,
    options: RenderOptions = RenderOptions(),
    rng: np.random.Generator | None = None,
) -> Frame:
    """Render the scene seen by ``camera`` (the true one) at ``T_camera_scene`` (4, 4)."""
    T = np.asarray(T_camera_scene, dtype=float)
    if T.shape != (4, 4):
        raise ShapeError(f"T_camera_scene: expected shape (4, 4), got {T.shape}")
    H, W = camera.height_px, camera.width_px
    noise = None  # the default noise, drawn meanwhile in the noise thread (_noise_worker)
    if options.noise_sigma > 0 and options.noise_rng == "randn":
        rng = rng or np.random.default_rng(0)  # OpenCV's generator, seeded from rng: reproducible frames
        noise = _noise_worker().submit(_draw_noise_opencv, _noise_f32((H, W)), int(rng.integers(0, 2**31 - 1)),
                                       float(options.noise_sigma))
    try:
        return _render(scene, camera, T, options, rng, noise)
    finally:
        if noise is not None:  # never leave the thread writing into a buffer the next render reuses
            noise.exception()


def _render(scene: Scene, camera: CentralCamera, T: np.ndarray, options: RenderOptions,
            rng: np.random.Generator | None, noise) -> Frame:
    """:func:`render` once its default noise is on its way (``noise``: a future, or None)."""
    H, W = camera.height_px, camera.width_px
    img = np.full((H, W), scene.background, dtype=np.uint8)
    if scene.strips:
        for strip, polys in zip(scene.strips, _strip_polygons(scene.strips, camera, T), strict=True):
            if polys:
                cv2.fillPoly(img, polys, int(strip.intensity), lineType=cv2.LINE_AA, shift=_SHIFT)
    m = len(scene.marks)
    marks_px = np.full((m, 2), np.nan)
    marks_vis = np.zeros(m, dtype=bool)
    if m:
        work = img.astype(np.float32)
        for i, mark in enumerate(scene.marks):
            c = transform_points(T, np.asarray(mark.centre_m, dtype=float))
            uv, vis = camera.project(c)
            if not vis or not camera.in_image(uv):
                continue
            # projected radius: a point on the disk's rim perpendicular to the viewing ray
            ray = c / np.linalg.norm(c)
            perp = np.cross(ray, [0.0, 0.0, 1.0] if abs(ray[2]) < 0.9 else [1.0, 0.0, 0.0])
            perp /= np.linalg.norm(perp)
            rim, _ = camera.project(c + mark.radius_m * perp)
            _draw_mark(work, uv, float(np.linalg.norm(rim - uv)), mark.intensity)
            marks_px[i], marks_vis[i] = uv, True
        img = np.clip(work + 0.5, 0, 255).astype(np.uint8)
    if options.blur_sigma_px > 0:
        img = cv2.GaussianBlur(img, (0, 0), options.blur_sigma_px)
    if options.noise_sigma > 0:
        # OpenCV's generator (fast), seeded from rng so that frames are reproducible
        rng = rng or np.random.default_rng(0)
        # drawn as float32 and rounded (cvRound, half to even: np.rint), the very integers cv2.randn
        # draws into int16 (same generator stream, same scaling), ~5x faster; adding those integers
        # in float and saturating to uint8 gives the pixels of cv2.add(img, int16 noise)
        if options.noise_rng == "bank":  # opt-in: a window of a pre-drawn bank (RenderOptions)
            n = img.size
            off = int(rng.integers(0, n + 8))
            window = _noise_bank(n, float(options.noise_sigma))[off:off + n].reshape(img.shape)
            img = cv2.add(img, window, dtype=cv2.CV_8U)  # saturating
        else:
            img = cv2.add(img, noise.result(), dtype=cv2.CV_8U)  # saturating
    mask = _mask_u8(camera)
    if mask is not None:
        cv2.bitwise_and(img, mask, dst=img)
    if scene.strips:
        lines_c = _strip_arrays(scene.strips).lines.transformed(T)
        s_true, _ = features_from_normal(lines_c.n)
    else:
        s_true = np.zeros((0, 2))
    return Frame(img, s_true, marks_px, marks_vis, T)
