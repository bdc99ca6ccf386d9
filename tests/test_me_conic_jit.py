"""The compiled pixel-conic kernels (catavs.image.me_conic_jit) against the numpy reference
(catavs.image.me_conic), kernel by kernel on random seeded cases to 1e-9: the IRLS curve fit
(conics, circles, straight lines, forced straight lines, outliers, prediction offsets), the
great-circle fit of s and its covariance (least squares and robust, warm and cold starts, too few
sites), the resampling along the curves (open and closed, gaps, lines leaving the image), three
mirrors. The whole tracker on every built-in scenario is compared by tests/test_me_jit.py."""

from __future__ import annotations

import numpy as np
import pytest

from catavs.camera import CentralCamera
from catavs.image import me_conic, me_conic_jit
from catavs.lines import conic_pixels

TOL = 1e-9


def _cameras():
    yield CentralCamera.from_generalized_focal(1.0, 161.0, 161.0, 320.0, 240.0, 640, 480)
    yield CentralCamera.from_generalized_focal(0.8, 250.0, 240.0, 330.0, 235.0, 640, 480)
    yield CentralCamera.from_generalized_focal(0.0, 400.0, 400.0, 320.0, 240.0, 640, 480)  # perspective


def _close(a, b):
    a, b = np.asarray(a), np.asarray(b)
    assert a.shape == b.shape
    assert np.array_equal(np.isnan(a), np.isnan(b))
    np.testing.assert_allclose(np.nan_to_num(a), np.nan_to_num(b), rtol=0, atol=TOL)


def _case(rng, cam: CentralCamera, k: int, m: int, noise: float, outliers: float):
    """k image curves of random planes (their pixel conics) and sites on visible arcs of them, padded
    to (k, m): (P, mask, n, O, l)."""
    n = rng.normal(size=(k, 3))
    n[:, 2] = np.abs(n[:, 2]) + 0.3
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    from catavs.image.me_core import plane_basis, sample_arcs

    a, b = plane_basis(n)
    lo = rng.uniform(0, 2 * np.pi, k)
    arcs = np.stack([lo, lo + rng.uniform(0.3, 2 * np.pi, k)], axis=1)
    p, _, line, _, _ = sample_arcs(cam, a, b, arcs, 10.0, 1024)
    P, mask = np.zeros((k, m, 2)), np.zeros((k, m), bool)
    for i in range(k):
        q = p[line == i][:m]
        P[i, : len(q)], mask[i, : len(q)] = q, True
    P[mask] += rng.normal(0, noise, (int(mask.sum()), 2))
    out = mask & (rng.random(mask.shape) < outliers)
    P[out] += rng.normal(0, 15, (int(out.sum()), 2))
    O = conic_pixels(n, cam.xi, cam.K)
    lg = n @ cam.K_inv
    lg /= np.maximum(np.hypot(lg[:, 0], lg[:, 1]), 1e-300)[:, None]
    return P, mask, n, O, lg


def _fits_equal(ref, jit):
    O, l, st, w, rms = ref
    Oj, lj, stj, wj, rmsj = jit
    np.testing.assert_array_equal(st, stj)
    _close(O, Oj)
    _close(w, wj)
    _close(rms, rmsj)
    # the line's sign is LAPACK's eigenvector sign (the same routine): compared as is
    _close(l, lj)


@pytest.mark.parametrize("seed", range(8))
def test_robust_fit_matches_the_reference(seed):
    rng = np.random.default_rng(seed)
    for cam in _cameras():
        k = int(rng.integers(1, 6))
        P, mask, n, O, lg = _case(rng, cam, k, 60, rng.choice([0.0, 0.3, 1.0]), rng.choice([0.0, 0.1]))
        force = cam.xi == 0
        st0 = np.full(k, force)
        O0 = np.where(st0[:, None, None], me_conic.line_conic(lg), O)
        centred = rng.random(k) < 0.5
        O0 = O0 + rng.normal(0, 1e-4, O0.shape) * np.abs(O0).max()
        O0 = 0.5 * (O0 + np.swapaxes(O0, 1, 2))
        for iters in (0, 1, 2, 3):
            for simpler_f in (4.0, 0.0):
                args = (P, mask, O0, lg, st0, centred, force, iters, 0.1, simpler_f)
                _fits_equal(me_conic.robust_fit(*args), me_conic_jit.robust_fit(*args))


def test_robust_fit_straight_lines_and_empty_lines():
    """Straight image curves (a perspective camera, or a plane through the mirror's axis: the F test
    picks the line), a line without sites (all weights 0) and one with five sites."""
    rng = np.random.default_rng(11)
    u = np.linspace(100, 500, 40)
    P = np.zeros((3, 40, 2))
    P[0] = np.stack([u, 0.5 * u + 30], axis=1) + rng.normal(0, 0.3, (40, 2))
    P[2, :5] = P[0, :5]
    mask = np.zeros((3, 40), bool)
    mask[0], mask[2, :5] = True, True
    l0 = np.tile([[0.5, -1.0, 30.0]], (3, 1)) / np.hypot(0.5, 1.0)
    O0 = me_conic.line_conic(l0)
    for force in (False, True):
        args = (P, mask, O0, l0, np.ones(3, bool), np.array([True, False, True]), force, 2, 0.1, 4.0)
        with np.errstate(all="ignore"):
            ref = me_conic.robust_fit(*args)
        jit = me_conic_jit.robust_fit(*args)
        assert ref[2][0] and jit[2][0]
        _fits_equal(ref, jit)


@pytest.mark.parametrize("seed", range(8))
def test_fit_spheres_matches_the_reference(seed):
    rng = np.random.default_rng(100 + seed)
    for cam in _cameras():
        k = int(rng.integers(1, 6))
        P, mask, n, _, _ = _case(rng, cam, k, 50, rng.choice([0.0, 0.5, 2.0]), rng.choice([0.0, 0.1]))
        mask &= rng.random(mask.shape) < 0.95
        mask[0, 4:] = mask[0, 4:] & (rng.random() < 0.3)  # sometimes too few sites: invalid
        n0 = n + rng.normal(0, 1e-2, n.shape)
        n0 /= np.linalg.norm(n0, axis=1, keepdims=True)
        for start in (np.zeros(k, bool), np.ones(k, bool), rng.random(k) < 0.5):
            for iters in (0, 2, 8):
                for robust in (False, True):
                    args = (cam, P, mask, n0, start, iters, robust)
                    ref, jit = me_conic.fit_spheres(*args), me_conic_jit.fit_spheres(*args)
                    # A short line (< 12 sites) with outliers, fitted robustly from the total-least-
                    # squares plane, can keep a single weighted site: the 3x3 normal matrix has rank
                    # one and its smallest eigenvector is any vector of a 2-D null space (rounding
                    # noise, in both). Those lines are left out of that comparison only.
                    keep = ~(robust & start & (mask.sum(axis=1) < 12))
                    np.testing.assert_array_equal(ref[2][keep], jit[2][keep])
                    _close(ref[0][keep], jit[0][keep])
                    _close(ref[1][keep], jit[1][keep])


@pytest.mark.parametrize("seed", range(8))
def test_resample_matches_the_reference(seed):
    """Open arcs, closed ellipses (the whole visible curve), arcs with gaps (dropped inliers: filled by
    walks along the curve), curves running out of the image, straight lines."""
    rng = np.random.default_rng(200 + seed)
    for cam in _cameras():
        k = int(rng.integers(1, 6))
        P, mask, n, O, lg = _case(rng, cam, k, 80, 0.5, 0.0)
        st = np.full(k, cam.xi == 0) | (rng.random(k) < 0.2)
        Ou = np.where(st[:, None, None], me_conic.line_conic(lg), O)
        inl = mask & (rng.random(mask.shape) < rng.choice([1.0, 0.8, 0.5]))
        gap = rng.integers(0, 60)
        inl[:, gap:gap + int(rng.integers(0, 20))] = False
        for step, margin in ((10.0, 2.0), (7.0, 1.5), (10.0, 0.0)):
            ref = me_conic.resample(Ou, lg, st, P, inl, step, margin, cam)
            jit = me_conic_jit.resample(Ou, lg, st, P, inl, step, margin, cam)
            np.testing.assert_array_equal(ref[2], jit[2])
            _close(ref[0], jit[0])
            _close(ref[1], jit[1])
    empty = me_conic_jit.resample(O[:0], lg[:0], st[:0], P[:0], inl[:0], 10.0, 2.0, cam)
    assert all(x.shape[0] == 0 for x in empty)


def test_a_distorted_camera_takes_the_reference():
    cam = next(_cameras())
    cam = cam.with_intrinsics(cam.K, distortion=(0.05, 0.0, 0.0, 0.0))
    rng = np.random.default_rng(5)
    P, mask, n, O, lg = _case(rng, cam.undistorted, 2, 40, 0.3, 0.0)
    ref = me_conic.fit_spheres(cam, P, mask, n, np.zeros(2, bool), 2)
    jit = me_conic_jit.fit_spheres(cam, P, mask, n, np.zeros(2, bool), 2)
    for x, y in zip(ref, jit, strict=True):
        np.testing.assert_array_equal(x, y)
    st = np.zeros(2, bool)
    for x, y in zip(me_conic.resample(O, lg, st, P, mask, 10.0, 2.0, cam),
                    me_conic_jit.resample(O, lg, st, P, mask, 10.0, 2.0, cam), strict=True):
        np.testing.assert_array_equal(x, y)


# --- whole frames: the fused compiled frame (me_conic_jit.track_conic_frame) against the reference -------
def _frames(seed, opts, camera, jump):
    from catavs.bench.tracker import _scene
    from catavs.features import features_from_normal
    from catavs.geometry import pose_from_translation_rotvec
    from catavs.image.render import render

    rng = np.random.default_rng(seed)
    scene, lines = _scene(4, rng)
    out = []
    for i in range(14):
        step = 0.03 if (jump and 5 <= i < 8) else 0.003  # a fast move for three frames: lines are lost
        T = pose_from_translation_rotvec(np.array([step * i, 0.5 * step * i, 0.0]), np.array([0.0, 0.0, step * i]))
        out.append(render(scene, camera, T, opts, rng).image)
    return out, features_from_normal(lines.n)[0]


def _conic_cases():
    from catavs.image.me import MEConfig
    from catavs.image.render import RenderOptions

    yield 0, RenderOptions(), MEConfig(model="pixel-conic"), False
    yield 1, RenderOptions(0.8, 3.0), MEConfig(model="pixel-conic", range_px=8), True
    yield 2, RenderOptions(0.8, 6.0), MEConfig(model="pixel-conic", mask="edge", threshold=10.0), False
    yield 3, RenderOptions(0.8, 3.0), MEConfig(model="pixel-conic", feature_fit="robust", simpler_f=0.0), True


@pytest.mark.parametrize("seed, opts, cfg, jump", list(_conic_cases()))
def test_fused_conic_frames_match_the_numpy_reference(seed, opts, cfg, jump, monkeypatch):
    """VGA, four lines, clean and blurred/noisy frames, ridge and edge masks, least-squares and robust
    s, a fast move that loses lines and re-initialises them: every field of every frame and the state
    carried to the next one; the compiled tracker takes the fused frame whenever no line is lost."""
    from catavs.bench.tracker import _camera
    from catavs.image.me import MEConfig, MultiLineTracker

    camera = _camera(640, 480)
    frames, s0 = _frames(seed, opts, camera, jump)
    calls = []
    fused = MultiLineTracker._track_conic_fused
    monkeypatch.setattr(MultiLineTracker, "_track_conic_fused", lambda self, im: calls.append(1) or fused(self, im))

    def run(c):
        tracker = MultiLineTracker(camera, c)
        res = [tracker.init_from_features(frames[0], s0)] + [tracker.track(f) for f in frames[1:]]
        return res, tracker

    jit, tj = run(cfg)
    assert len(calls) > len(frames) // 2
    n_fused = len(calls)
    ref, tr = run(MEConfig(**{**cfg.__dict__, "kernels": "numpy"}))
    assert len(calls) == n_fused  # the reference does not
    statuses = set()
    for a, b in zip(ref, jit, strict=True):
        np.testing.assert_array_equal(a.valid, b.valid)
        np.testing.assert_array_equal(a.status, b.status)
        for f in ("n_searched", "n_found", "n_inliers"):
            np.testing.assert_array_equal(getattr(a, f), getattr(b, f))
        for f in ("s", "cov_s", "n", "mean_response", "rms_px", "Omega_px"):
            _close(getattr(a, f), getattr(b, f))
        for p, q in zip(a.sites, b.sites, strict=True):
            _close(p, q)
        statuses |= set(a.status)
    for f in ("n", "ref", "lost", "Omega_px", "straight"):  # the state carried to the next frame
        _close(getattr(tr, f), getattr(tj, f))
    for x, y in zip(tr._flat, tj._flat, strict=True):
        _close(x, y)
    if jump:
        assert "lost" in statuses or "recovered" in statuses
