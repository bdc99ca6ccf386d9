"""The fused compiled frame of the sphere model (MultiLineTracker._track_fused: me_jit.track_sphere_frame
and update_sphere_state) against the numpy reference, every field of every frame to 1e-9: VGA,
four lines, clean and blurred/noisy frames, ridge and edge masks, the batched and the robust fit,
a motion that loses lines (re-initialisation) and gets them back, and cameras with lens
distortion (compiled in the sampling and the lifting)."""

from __future__ import annotations

import numpy as np
import pytest

from catavs.bench.tracker import _camera, _scene
from catavs.camera import CentralCamera
from catavs.features import features_from_normal
from catavs.geometry import pose_from_translation_rotvec
from catavs.image import me_core, me_jit
from catavs.image.me import MEConfig, MultiLineTracker
from catavs.image.render import RenderOptions, render

TOL = 1e-9


def _close(a, b):
    a, b = np.asarray(a, float), np.asarray(b, float)
    assert a.shape == b.shape
    assert np.array_equal(np.isnan(a), np.isnan(b))
    np.testing.assert_allclose(np.nan_to_num(a), np.nan_to_num(b), rtol=0, atol=TOL)


def _frames(seed: int, opts: RenderOptions, camera: CentralCamera, jump: bool):
    rng = np.random.default_rng(seed)
    scene, lines = _scene(4, rng)
    out = []
    for i in range(14):
        step = 0.03 if (jump and 5 <= i < 8) else 0.003  # a fast move for three frames: lines are lost
        T = pose_from_translation_rotvec(np.array([step * i, 0.5 * step * i, 0.0]), np.array([0.0, 0.0, step * i]))
        out.append(render(scene, camera, T, opts, rng).image)
    return out, features_from_normal(lines.n)[0]


def _run(frames, s0, camera, cfg):
    tracker = MultiLineTracker(camera, cfg)
    res = [tracker.init_from_features(frames[0], s0)]
    res += [tracker.track(f) for f in frames[1:]]
    return res, tracker


CASES = [
    (0, RenderOptions(), MEConfig(), False),
    (1, RenderOptions(0.8, 3.0), MEConfig(), True),
    (2, RenderOptions(0.8, 6.0), MEConfig(mask="edge", threshold=10.0), False),
    (3, RenderOptions(0.8, 3.0), MEConfig(fit="robust"), True),
]


@pytest.mark.parametrize("seed, opts, cfg, jump", CASES)
def test_fused_frames_match_the_numpy_reference(seed, opts, cfg, jump, monkeypatch):
    camera = _camera(640, 480)
    frames, s0 = _frames(seed, opts, camera, jump)
    calls = []
    fused = MultiLineTracker._track_fused
    monkeypatch.setattr(MultiLineTracker, "_track_fused", lambda self, im: calls.append(1) or fused(self, im))
    jit, tj = _run(frames, s0, camera, cfg)
    assert len(calls) == len(frames) + cfg.init_refine  # the compiled config takes the fused path
    ref, tr = _run(frames, s0, camera, MEConfig(**{**cfg.__dict__, "kernels": "numpy"}))
    assert len(calls) == len(frames) + cfg.init_refine  # the reference does not
    statuses = set()
    for a, b in zip(ref, jit, strict=True):
        np.testing.assert_array_equal(a.valid, b.valid)
        np.testing.assert_array_equal(a.status, b.status)
        for f in ("n_searched", "n_found", "n_inliers"):
            np.testing.assert_array_equal(getattr(a, f), getattr(b, f))
        for f in ("s", "cov_s", "n", "mean_response", "rms_px"):
            _close(getattr(a, f), getattr(b, f))
        for p, q in zip(a.sites, b.sites, strict=True):
            _close(p, q)
        statuses |= set(a.status)
    for f in ("n", "a", "b", "arcs", "ref", "lost"):  # the state carried to the next frame
        _close(getattr(tr, f), getattr(tj, f))
    for p, q in zip(tr.sites, tj.sites, strict=True):
        _close(p, q)
    assert "tracked" in statuses
    if jump:  # the degenerate branch: lost lines, re-initialised from their last good normal
        assert "lost" in statuses or "recovered" in statuses


def _distorted(xi=1.0, dist=(-0.05, 0.01, 0.002, -0.001)):
    base = _camera(640, 480)
    return CentralCamera(xi, base.K, 640, 480, base.max_view_angle_rad, dist)


@pytest.mark.parametrize("dist", [(-0.05, 0.01, 0.002, -0.001), (0.08, 0.0, 0.0, 0.0), (-0.2, 0.05, 0.0, 0.0)])
def test_distorted_sampling_and_lifting_match_the_reference(dist):
    """Lens distortion inside the compiled kernels: the projection (distorted where invertible,
    r^2 < r2_max) and the lifting (Newton undistortion as CentralCamera.undistort, its failures
    marked not ok, the gradient through the inverse Jacobian), to 1e-9, on random planes and on
    sites far outside the image (beyond r_max: no preimage) and NaN sites."""
    rng = np.random.default_rng(11)
    for xi in (1.0, 0.8):
        cam = _distorted(xi, dist)
        n = rng.normal(size=(5, 3))
        n[:, 2] = np.abs(n[:, 2]) + 0.2
        n /= np.linalg.norm(n, axis=1, keepdims=True)
        a, b = me_core.plane_basis(n)
        arcs = np.tile([[0.0, 2 * np.pi]], (5, 1))
        ref = me_core.sample_arcs(cam, a, b, arcs, 10.0, 1024)
        jit = me_jit.sample_arcs(cam, a, b, arcs, 10.0, 1024)
        for x, y in zip(ref, jit, strict=True):
            _close(x, y)
        assert ref[0].shape[0] > 50
        P = rng.uniform(-400, 1100, (5, 40, 2))  # inside and far outside the image
        P[0, :3] = np.nan
        X, g, ok = me_core.lift_with_gradient(cam, P, n)
        Xj, gj, okj = me_jit.lift_with_gradient(cam, P, n)
        np.testing.assert_array_equal(ok, okj)
        assert ok.any() and not ok.all()  # both branches: undistorted, and no preimage / NaN
        _close(np.where(ok[..., None], X, 0.0), np.where(okj[..., None], Xj, 0.0))
        _close(np.where(ok, g, 0.0), np.where(okj, gj, 0.0))


def test_a_distorted_camera_takes_the_fused_path(monkeypatch):
    """Lens distortion: the fused frame (distortion compiled in its sampling and lifting) equals
    the numpy reference."""
    camera = _distorted()
    frames, s0 = _frames(4, RenderOptions(0.8, 3.0), camera, True)
    calls = []
    fused = MultiLineTracker._track_fused
    monkeypatch.setattr(MultiLineTracker, "_track_fused", lambda self, im: calls.append(1) or fused(self, im))
    jit, _ = _run(frames, s0, camera, MEConfig())
    assert calls
    ref, _ = _run(frames, s0, camera, MEConfig(kernels="numpy"))
    assert any(r.valid.any() for r in jit)
    for a, b in zip(ref, jit, strict=True):
        np.testing.assert_array_equal(a.valid, b.valid)
        np.testing.assert_array_equal(a.n_inliers, b.n_inliers)
        _close(a.s, b.s)
        _close(a.cov_s, b.cov_s)
        for p, q in zip(a.sites, b.sites, strict=True):
            _close(p, q)


def test_an_empty_tracker_and_warm_up():
    assert me_jit.warm_up() >= 0.0
    tracker = MultiLineTracker(_camera(640, 480))
    res = tracker.track(np.zeros((480, 640), np.uint8))
    assert res.s.shape == (0, 2) and res.valid.shape == (0,)
