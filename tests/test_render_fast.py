"""The renderer's speed-ups keep its pixels: the noise drawn by cv2.randn into a reused float32
buffer and rounded gives the very frame the int16 draw gave (same generator stream and rounding),
and the per-scene arrays cached by the renderer follow the scene."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from catavs.bench.tracker import _camera, _scene
from catavs.geometry import pose_from_translation_rotvec
from catavs.image import render as rn


def _int16_noise_frame(scene, camera, T, opts, seed):
    """The frame as the renderer made it before: clean render, blur, cv2.randn into int16, cv2.add
    (a camera that sees every pixel: no mask)."""
    assert rn._mask_u8(camera) is None
    raw = rn.render(scene, camera, T, rn.RenderOptions(), None).image
    if opts.blur_sigma_px > 0:
        raw = cv2.GaussianBlur(raw, (0, 0), opts.blur_sigma_px)
    cv2.setRNGSeed(int(np.random.default_rng(seed).integers(0, 2**31 - 1)))
    noise = np.empty(raw.shape, np.int16)
    cv2.randn(noise, 0.0, float(opts.noise_sigma))
    return cv2.add(raw, noise, dtype=cv2.CV_8U)


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("opts", [rn.RenderOptions(0.0, 3.0), rn.RenderOptions(0.8, 3.0), rn.RenderOptions(1.2, 9.0)])
def test_noise_is_the_int16_draw(seed, opts):
    rng = np.random.default_rng(seed)
    camera = _camera(640, 480)
    scene, _ = _scene(1 + seed, rng)
    for i in range(3):
        T = pose_from_translation_rotvec(np.array([0.01 * i, 0.0, 0.0]), np.array([0.0, 0.0, 0.05 * i]))
        got = rn.render(scene, camera, T, opts, np.random.default_rng(seed * 10 + i)).image
        want = _int16_noise_frame(scene, camera, T, opts, seed * 10 + i)
        assert np.array_equal(got, want)
        assert (got != rn.render(scene, camera, T, rn.RenderOptions(opts.blur_sigma_px, 0.0), None).image).any()


def test_cached_strip_arrays_follow_the_scene():
    rng = np.random.default_rng(7)
    camera = _camera(640, 480)
    T = np.eye(4)
    a, _ = _scene(3, rng)
    b, _ = _scene(3, rng)
    fa, fb = rn.render(a, camera, T), rn.render(b, camera, T)
    assert not np.array_equal(fa.image, fb.image) and not np.allclose(fa.s_true, fb.s_true)
    for _ in range(3):  # alternating scenes: each render matches its own scene's first one
        assert np.array_equal(rn.render(a, camera, T).image, fa.image)
        np.testing.assert_array_equal(rn.render(b, camera, T).s_true, fb.s_true)
    c = rn.Scene(strips=tuple(rn.Strip(s.line, 0.05, s.extent_m, 120, (0.0, 0.0, 1.0)) for s in a.strips))
    fc = rn.render(c, camera, T)  # same lines, other widths, intensity and surface: other pixels
    assert not np.array_equal(fc.image, fa.image)
    np.testing.assert_array_equal(fc.s_true, fa.s_true)


def test_bank_noise_is_opt_in_gaussian_and_reproducible():
    camera = _camera(640, 480)
    scene = rn.Scene(background=128)  # no strips: the frame is the noise (no saturation at 128 +- 40)
    T = np.eye(4)
    assert rn.RenderOptions().noise_rng == "randn"
    with pytest.raises(ValueError, match="noise_rng"):
        rn.RenderOptions(0.0, 3.0, "fast")
    frames = []
    for sigma in (3.0, 8.0):
        opts = rn.RenderOptions(0.0, sigma, "bank")
        a = rn.render(scene, camera, T, opts, np.random.default_rng(1)).image
        b = rn.render(scene, camera, T, opts, np.random.default_rng(1)).image
        c = rn.render(scene, camera, T, opts, np.random.default_rng(2)).image
        assert np.array_equal(a, b) and not np.array_equal(a, c)  # reproducible from the rng, and moving
        d = a.astype(float) - 128.0
        assert abs(d.mean()) < 0.05 and abs(d.std() - sigma) < 0.02 * sigma
        assert np.array_equal(d, np.rint(d))
        fresh = rn.render(scene, camera, T, rn.RenderOptions(0.0, sigma), np.random.default_rng(1)).image
        assert not np.array_equal(a, fresh)  # other pixels than the default: hence opt-in
        frames.append(a)
    assert not np.array_equal(frames[0], frames[1])


def _frames(seeds):
    camera = _camera(640, 480)
    scene, _ = _scene(4, np.random.default_rng(11))
    T = pose_from_translation_rotvec(np.array([0.01, 0.0, 0.0]), np.array([0.0, 0.0, 0.05]))
    return [rn.render(scene, camera, T, rn.RenderOptions(0.8, 3.0), np.random.default_rng(s)).image for s in seeds]


def test_renders_from_several_threads_get_their_own_noise():
    """The noise is drawn in the process's one noise thread (render._noise_worker) into the
    calling thread's buffer: renders from four threads at once give the frames one thread gives."""
    from concurrent.futures import ThreadPoolExecutor

    seeds = list(range(16))
    want = _frames(seeds)
    assert len({w.tobytes() for w in want}) == len(seeds)  # the seeds give other noise
    with ThreadPoolExecutor(4) as pool:
        got = list(pool.map(lambda s: _frames([s])[0], seeds))
    for g, w in zip(got, want, strict=True):
        assert np.array_equal(g, w)


def _child(queue):
    queue.put(_frames([3])[0].tobytes())


def test_a_forked_child_renders_with_its_own_noise_thread():
    """A child forked after the parent's noise thread exists (a study's workers) makes its own."""
    import multiprocessing as mp

    want = _frames([3])[0]  # the parent's noise thread now exists
    ctx = mp.get_context("fork")
    queue = ctx.Queue()
    child = ctx.Process(target=_child, args=(queue,))
    child.start()
    try:
        got = queue.get(timeout=120)  # a child reusing the parent's dead thread would never answer
    finally:
        child.join(timeout=30)
        if child.is_alive():
            child.kill()
    assert got == want.tobytes()
