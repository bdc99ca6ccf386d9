"""The compiled noise of the renderer (catavs.image.render_jit) gives the very pixels of OpenCV's
path it replaced (cv2.randn seeded by cv2.setRNGSeed into float32, np.rint, cv2.add saturating):
byte for byte, over many seeds, sigmas, image sizes (across the 1024-sample blocks) and rendered
frames, the ziggurat's tail and wedges included (hundreds of draws beyond 3.44 sigma per VGA frame)."""

from __future__ import annotations

import numpy as np
import pytest

from catavs.bench.tracker import _camera, _scene
from catavs.camera import CentralCamera
from catavs.geometry import pose_from_translation_rotvec
from catavs.image import render as rn
from catavs.image.render_jit import add_randn_noise_u8


def _opencv(img: np.ndarray, seed: int, sigma: float) -> np.ndarray:
    return rn._add_noise_opencv(img.copy(), seed, sigma).copy()


@pytest.mark.parametrize("sigma", [0.3, 1.0, 3.0, 9.0, 40.0, 150.0])
def test_noise_equals_opencv_byte_for_byte(sigma):
    rng = np.random.default_rng(int(sigma * 10))
    seeds = [0, 1, 2**31 - 2] + [int(s) for s in rng.integers(0, 2**31 - 1, 5)]
    shapes = [(480, 640), (37, 53), (1, 1), (1, 1023), (2, 1025), (480, 640), (97, 211), (768, 1024)]
    for seed, shape in zip(seeds, shapes, strict=True):
        img = rng.integers(0, 256, shape).astype(np.uint8)
        want = _opencv(img, seed, sigma)
        got = img.copy()
        add_randn_noise_u8(got, seed, sigma)
        assert np.array_equal(got, want), (seed, shape)
        if img.size > 1000:
            assert (got != img).any()


def test_tail_draws_equal_opencv():
    """Mid-grey, sigma 1: every draw beyond the ziggurat's right tail start (3.44) is visible and
    unsaturated; the two paths agree on all of them (and there are many)."""
    img = np.full((480, 640), 128, np.uint8)
    for seed in (3, 77, 123456):
        want = _opencv(img, seed, 1.0)
        got = img.copy()
        add_randn_noise_u8(got, seed, 1.0)
        assert np.array_equal(got, want)
        assert np.count_nonzero(np.abs(got.astype(int) - 128) >= 4) > 50


def test_noise_rejects_other_images():
    with pytest.raises(ValueError, match="uint8"):
        add_randn_noise_u8(np.zeros((4, 4), np.float32), 1, 1.0)
    with pytest.raises(ValueError, match="contiguous"):
        add_randn_noise_u8(np.zeros((4, 8), np.uint8)[:, ::2], 1, 1.0)


@pytest.mark.parametrize("mirror_deg", [180.0, 100.0])
def test_rendered_frames_equal_the_opencv_noise_path(mirror_deg, monkeypatch):
    """render(blur, noise) gives the frame of the renderer with OpenCV's noise path in place of the
    compiled one (a camera that sees every pixel, and one whose mirror shows a disk: masked)."""
    rng = np.random.default_rng(11)
    base = _camera(640, 480)
    camera = CentralCamera(base.xi, base.K, 640, 480, np.radians(mirror_deg))
    assert (rn._mask_u8(camera) is None) == (mirror_deg == 180.0)
    scene, _ = _scene(4, rng)
    scene = rn.Scene(scene.strips, (rn.Mark((0.05, 0.02, 1.0)),))
    cases = []
    for i, opts in enumerate([rn.RenderOptions(0.0, 3.0), rn.RenderOptions(0.8, 3.0), rn.RenderOptions(1.5, 12.0)]):
        T = pose_from_translation_rotvec(np.array([0.01 * i, 0.0, 0.0]), np.array([0.0, 0.0, 0.05 * i]))
        cases.append((T, opts, rn.render(scene, camera, T, opts, np.random.default_rng(i)).image))

    def opencv_in_place(img, seed, sigma):
        img[...] = rn._add_noise_opencv(img, seed, sigma)

    monkeypatch.setattr(rn, "add_randn_noise_u8", opencv_in_place)
    for i, (T, opts, got) in enumerate(cases):
        want = rn.render(scene, camera, T, opts, np.random.default_rng(i)).image
        assert np.array_equal(got, want)
        assert (got != rn.render(scene, camera, T, rn.RenderOptions(opts.blur_sigma_px), None).image).any()


def _random_pose(rng):
    return pose_from_translation_rotvec(rng.normal(0.0, 0.3, 3), rng.normal(0.0, 0.6, 3))


@pytest.mark.parametrize("camera", [
    _camera(640, 480),
    CentralCamera.from_generalized_focal(0.8, 200.0, 210.0, 330.0, 250.0, 640, 480, 110.0),
    CentralCamera.from_generalized_focal(1.0, 161.0, 161.0, 300.0, 270.0, 640, 480, 120.0, k1=-0.05, p1=1e-3),
    CentralCamera.from_generalized_focal(0.0, 500.0, 500.0, 320.0, 240.0, 640, 480, 70.0),
], ids=["para", "ellipse-mirror", "distorted", "pinhole"])
def test_compiled_polygons_equal_the_numpy_reference(camera):
    """The same int32 vertices, runs and order on random scenes and poses (strips partly behind the
    camera, out of the field of view or beyond the limit: several runs per strip, empty strips)."""
    rng = np.random.default_rng(5)
    runs_seen = set()
    for _ in range(60):
        scene, _ = _scene(int(rng.integers(1, 9)), rng)
        T = _random_pose(rng)
        want = rn._strip_polygons(scene.strips, camera, T, polygons="numpy")
        got = rn._strip_polygons(scene.strips, camera, T)
        assert len(got) == len(want)
        for g, w in zip(got, want, strict=True):
            runs_seen.add(len(w))
            assert len(g) == len(w)
            for pg, pw in zip(g, w, strict=True):
                assert pg.dtype == np.int32 and pg.flags.c_contiguous
                np.testing.assert_array_equal(pg, pw)
    assert len(runs_seen) >= 2, runs_seen  # strips with 0, 1 or 2 runs (para: 1 and 2, pinhole: 0 and 1)
