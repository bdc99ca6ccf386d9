"""``catavs bench tracker``: per-frame cost of the image pipeline and feature accuracy, one run.

Render (true camera), track (moving edges, per line), estimate (great-circle fit of the sites), at
640 x 480 with four lines of the paracatadioptric eye-to-hand camera; how the cost grows with the
number of lines (1 to 32) and the resolution (up to 2048 x 2048); and the RMS feature error of the
great-circle fit, the paper's conic fit and Canny + ``cv2.fitEllipse`` on 90-degree arcs.
The sphere and pixel-conic rows use the compiled kernels (:mod:`catavs.image.me_jit`,
:mod:`catavs.image.me_conic_jit`), ``sphere_numpy_reference`` and ``pixel_conic_numpy_reference``
the numpy reference. Timings are medians of ``time.perf_counter``
over repeated frames (a loaded machine inflates them).
"""

from __future__ import annotations

import time

import numpy as np

from catavs.bench.stats import median
from catavs.camera import CentralCamera
from catavs.features import features_from_normal
from catavs.geometry import pose_from_translation_rotvec
from catavs.image import me_jit, render_jit
from catavs.image.evaluate import evaluate, random_line
from catavs.image.fit import fit_great_circle_robust
from catavs.image.me import MEConfig, MultiLineTracker
from catavs.image.render import RenderOptions, Scene, Strip, render
from catavs.lines import PluckerLine, stack_lines


def _scene(k: int, rng: np.random.Generator) -> tuple[Scene, PluckerLine]:
    lines = stack_lines([random_line(rng, 1.0) for _ in range(k)])
    return Scene(strips=tuple(Strip(lines[i], 0.02, 3.0) for i in range(k))), lines


def _camera(width: int, height: int) -> CentralCamera:
    g = 161.0 * min(width / 640.0, height / 480.0)
    return CentralCamera.from_generalized_focal(1.0, g, g, width / 2, height / 2, width, height)


def _frames(scene: Scene, camera: CentralCamera, n: int, opts: RenderOptions, rng) -> tuple[list, float]:
    poses = [pose_from_translation_rotvec(np.array([0.002 * i, 0.001 * i, 0.0]), np.array([0.0, 0.0, 0.002 * i]))
             for i in range(n)]
    t, frames = [], []
    for T in poses:
        t0 = time.perf_counter()
        frames.append(render(scene, camera, T, opts, rng))
        t.append(time.perf_counter() - t0)
    return frames, median(t, 1e3)


def _track(frames: list, camera: CentralCamera, lines: PluckerLine, model: str, kernels: str = "compiled") -> dict:
    tracker = MultiLineTracker(camera, MEConfig(model=model, kernels=kernels))
    tracker.init_from_features(frames[0].image, features_from_normal(lines.n)[0])
    t_track, t_est, lost = [], [], 0
    for f in frames[1:]:
        t0 = time.perf_counter()
        res = tracker.track(f.image)
        t_track.append(time.perf_counter() - t0)
        lost += int(np.count_nonzero(~res.valid))
        t0 = time.perf_counter()
        for sites in res.sites:
            if sites.shape[0] >= 5:
                fit_great_circle_robust(sites, camera)
        t_est.append(time.perf_counter() - t0)
    k = len(lines)
    track_ms = median(t_track, 1e3)
    return {"track_ms_per_frame": track_ms, "track_ms_per_line": track_ms / k,
            "robust_estimate_ms_per_frame": median(t_est, 1e3), "lost_line_frames": lost}


def bench_tracker(frames: int = 60, seed: int = 0, accuracy_trials: int = 20) -> dict:
    """All figures of the tracker benchmark, as one dict."""
    rng = np.random.default_rng(seed)
    out: dict = {"kernels_compile_or_cache_load_s": me_jit.warm_up(),
                 "render_kernels_compile_or_cache_load_s": render_jit.warm_up()}
    cam = _camera(640, 480)
    scene, lines = _scene(4, rng)
    fr, render_clean = _frames(scene, cam, frames, RenderOptions(), rng)
    _, render_noisy = _frames(scene, cam, frames, RenderOptions(0.8, 3.0), rng)
    _, render_bank = _frames(scene, cam, frames, RenderOptions(0.8, 3.0, "bank"), np.random.default_rng(seed + 1))
    out["vga_4_lines"] = {"render_ms": render_clean, "render_blur_noise_ms": render_noisy,
                          "render_blur_noise_bank_ms": render_bank,  # opt-in noise (RenderOptions)
                          "sphere": _track(fr, cam, lines, "sphere"),
                          "pixel_conic": _track(fr, cam, lines, "pixel-conic"),
                          "sphere_numpy_reference": _track(fr, cam, lines, "sphere", "numpy"),
                          "pixel_conic_numpy_reference": _track(fr, cam, lines, "pixel-conic", "numpy"),
                          "sites_per_frame": int(sum(len(p) for p in MultiLineTracker(cam).init_from_features(
                              fr[0].image, features_from_normal(lines.n)[0]).sites))}
    growth = []
    for k in (1, 2, 4, 8, 16, 32):
        sc, ln = _scene(k, rng)
        f, r_ms = _frames(sc, cam, max(frames // 3, 10), RenderOptions(), rng)
        row = {"lines": k, "render_ms": r_ms}
        row.update({f"sphere_{key}": v for key, v in _track(f, cam, ln, "sphere").items()})
        growth.append(row)
    out["lines_growth_vga"] = growth
    res_rows = []
    for w, h in ((640, 480), (1024, 768), (1280, 1024), (2048, 2048)):
        c = _camera(w, h)
        f, r_ms = _frames(scene, c, max(frames // 3, 10), RenderOptions(), rng)
        row = {"width": w, "height": h, "render_ms": r_ms}
        row.update({f"sphere_{key}": v for key, v in _track(f, c, lines, "sphere").items()})
        res_rows.append(row)
    out["resolution_growth_4_lines"] = res_rows
    acc = evaluate(xis=(1.0, 0.8), arcs_deg=(90.0,), noise_sigmas=(8.0,), trials=accuracy_trials, seed=seed)
    out["accuracy_90deg_arcs"] = acc
    return out
