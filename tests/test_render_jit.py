"""The renderer's compiled geometry (catavs.image.render_jit) gives the very polygons of the numpy
reference: the same int32 vertices, runs and order on random scenes, poses and cameras."""

from __future__ import annotations

import numpy as np
import pytest

from catavs.bench.tracker import _camera, _scene
from catavs.camera import CentralCamera
from catavs.geometry import pose_from_translation_rotvec
from catavs.image import render as rn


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
