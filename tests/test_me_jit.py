"""The compiled moving-edge kernels (catavs.image.me_jit) against the numpy reference (me_core):
kernel by kernel on random seeded cases, and whole runs of every built-in scenario (the sites and
features of every frame, and the run's outcome) to 1e-9."""

from __future__ import annotations

import functools

import numpy as np
import pytest

import catavs.pipeline.scene as scene_mod
from catavs.camera import CentralCamera
from catavs.image import me_core, me_jit
from catavs.image.me import MEConfig, MultiLineTracker
from catavs.runner import simulate
from catavs.scenario import ArmScenario, builtin_names, load_scenario

TOL = 1e-9


def _cameras():
    yield CentralCamera.from_generalized_focal(1.0, 161.0, 161.0, 320.0, 240.0, 640, 480)
    yield CentralCamera.from_generalized_focal(0.8, 250.0, 240.0, 330.0, 235.0, 640, 480)
    yield CentralCamera.from_generalized_focal(0.0, 400.0, 400.0, 320.0, 240.0, 640, 480)  # perspective


def _planes(rng, k):
    n = rng.normal(size=(k, 3))
    n[:, 2] = np.abs(n[:, 2]) + 0.2
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    return n


def _close(a, b):
    a, b = np.asarray(a), np.asarray(b)
    assert a.shape == b.shape
    assert np.array_equal(np.isnan(a), np.isnan(b))
    np.testing.assert_allclose(np.nan_to_num(a), np.nan_to_num(b), rtol=0, atol=TOL)


@pytest.mark.parametrize("seed", range(6))
def test_sampling_lifting_fit_and_arcs_match_the_reference(seed):
    rng = np.random.default_rng(seed)
    for cam in _cameras():
        k = int(rng.integers(1, 6))
        n = _planes(rng, k)
        a, b = me_core.plane_basis(n)
        arcs = np.where(rng.random((k, 1)) < 0.4, [[0.0, 2 * np.pi]],
                        np.sort(rng.uniform(-1, 7, (k, 2)), axis=1))
        for dense in (128, 1024):
            ref = me_core.sample_arcs(cam, a, b, arcs, 10.0, dense)
            jit = me_jit.sample_arcs(cam, a, b, arcs, 10.0, dense)
            for x, y in zip(ref, jit, strict=True):
                _close(x, y)
        P, _, line, psi, speed = ref
        if P.shape[0] == 0:
            continue
        count = np.bincount(line, minlength=k)
        m = int(count.max())
        pos = np.arange(line.size) - (np.cumsum(count) - count)[line]
        Pk, psik, spk = np.zeros((k, m, 2)), np.zeros((k, m)), np.zeros((k, m))
        Pk[line, pos] = P + rng.normal(0, 0.7, P.shape)  # noisy sites
        outl = rng.random(line.size) < 0.1
        Pk[line[outl], pos[outl]] += rng.normal(0, 20, (outl.sum(), 2))  # and outliers
        psik[line, pos], spk[line, pos] = psi, speed
        X, g, ok = me_core.lift_with_gradient(cam, Pk, n)
        for x, y in zip((X, g, ok), me_jit.lift_with_gradient(cam, Pk, n), strict=True):
            _close(x, y)
        mask = np.zeros_like(ok)
        mask[line, pos] = ok[line, pos] & (rng.random(line.size) < 0.9)  # not the padding
        ab = np.stack([a, b], axis=2)
        n0 = n + rng.normal(0, 1e-3, n.shape)
        n0 /= np.linalg.norm(n0, axis=1, keepdims=True)
        for iters in (0, 2):
            ref = me_core.fit_batched(X, g, mask, n0, ab, iters, 0.1)
            for x, y in zip(ref, me_jit.fit_batched(X, g, mask, n0, ab, iters, 0.1), strict=True):
                _close(x, y)
        inl = ref[2] | (rng.random(mask.shape) < 0.05)
        _close(me_core.inlier_arcs(psik, spk, inl, 20.0), me_jit.inlier_arcs(psik, spk, inl, 20.0))


def test_degenerate_fits_match_the_reference():
    """A plane through the optical axis (n_z = 0), sites at one pixel (no arc), three sites only:
    invalid results and NaN covariances from both. At one pixel the 2x2 normal matrix is singular
    and its determinant rounding noise, so the (invalid, unused) normals there differ: only their
    validity is compared."""
    cam = next(_cameras())
    rng = np.random.default_rng(3)
    n = np.array([[1.0, 0.0, 0.0], [0.0, 0.6, 0.8], [0.0, 0.6, 0.8], [0.3, 0.4, np.sqrt(0.75)]])
    a, b = me_core.plane_basis(n)
    P = np.tile(rng.uniform(200, 400, (1, 12, 2)), (4, 1, 1))
    P[2] = P[2, :1]  # all sites at one pixel
    X, g, ok = me_core.lift_with_gradient(cam, P, n)
    mask = ok.copy()
    mask[3, 3:] = False  # three sites only
    ab = np.stack([a, b], axis=2)
    ref, jit = me_core.fit_batched(X, g, mask, n, ab), me_jit.fit_batched(X, g, mask, n, ab)
    assert not ref[4].any() and not jit[4].any()
    keep = [0, 1, 3]
    for x, y in zip(ref, jit, strict=True):
        _close(x[keep], y[keep])
    assert np.isnan(jit[1][2]).all()
    empty = me_jit.sample_arcs(cam, a[:0], b[:0], np.zeros((0, 2)), 10.0)
    assert all(x.shape[0] == 0 for x in empty)


@pytest.mark.parametrize("mask", ["ridge", "edge"])
def test_search_matches_the_reference(mask):
    rng = np.random.default_rng(1)
    image = (rng.random((480, 640)) * 60).astype(np.uint8)
    yy, xx = np.mgrid[:480, :640]
    image[np.abs(np.hypot(xx - 320, yy - 240) - 150) < 2] = 200  # a ring: real peaks
    image[np.hypot(xx - 320, yy - 240) > 200] += 90  # and a step
    ang = rng.uniform(0, 2 * np.pi, 300)
    rad = rng.choice([150.0, 200.0], 300) + rng.normal(0, 2, 300)
    sites = np.stack([320 + rad * np.cos(ang), 240 + rad * np.sin(ang)], axis=1)
    normals = np.stack([np.cos(ang), np.sin(ang)], axis=1)
    kern = me_core.mask_kernel(mask, 4.0)
    for ranges in (np.full(300, 4), rng.integers(2, 16, 300)):
        ref = me_core.search_sites(image, sites, normals, ranges, kern, (-2.0, 0.0, 2.0))
        jit = me_jit.search_sites(image, sites, normals, ranges, kern, (-2.0, 0.0, 2.0))
        np.testing.assert_array_equal(ref[0], jit[0])  # float32 arithmetic followed exactly
        np.testing.assert_array_equal(ref[1], jit[1])


def _recorded_run(name: str, kernels: str, monkeypatch, short: bool):
    sc = load_scenario(name)
    if short:  # the first frames: initialisation, teaching, tracking under motion
        sc = (sc.model_copy(update={"control": sc.control.model_copy(update={"max_steps": 40})})
              if isinstance(sc, ArmScenario) else sc.model_copy(update={"distance_m": 0.3}))
    results = []
    track = MultiLineTracker.track

    def recording(self, image):
        res = track(self, image)
        results.append(res)
        return res

    monkeypatch.setattr(MultiLineTracker, "track", recording)
    monkeypatch.setattr(scene_mod, "MEConfig", functools.partial(MEConfig, kernels=kernels))
    run = simulate(sc, "image")
    monkeypatch.undo()
    return run, results


def _same_runs(name, monkeypatch, short):
    run_ref, ref = _recorded_run(name, "numpy", monkeypatch, short)
    run_jit, jit = _recorded_run(name, "compiled", monkeypatch, short)
    assert len(ref) == len(jit)
    for a, b in zip(ref, jit, strict=True):
        np.testing.assert_array_equal(a.valid, b.valid)
        np.testing.assert_array_equal(a.status, b.status)
        np.testing.assert_array_equal(a.n_inliers, b.n_inliers)
        _close(a.s, b.s)
        _close(a.cov_s, b.cov_s)
        for p, q in zip(a.sites, b.sites, strict=True):
            _close(p, q)
    _close(run_ref.s, run_jit.s)
    assert run_ref.converged == run_jit.converged and run_ref.status == run_jit.status
    return ref


@pytest.mark.parametrize("name", builtin_names())
def test_first_frames_of_every_builtin_scenario_match(name, monkeypatch):
    """(A scenario tracking dots does not use the moving edges: nothing is recorded, still equal.)"""
    ref = _same_runs(name, monkeypatch, short=True)
    assert len(ref) > 0 or load_scenario(name).line_marks


@pytest.mark.slow
@pytest.mark.parametrize("name", builtin_names())
def test_whole_runs_of_every_builtin_scenario_match(name, monkeypatch):
    _same_runs(name, monkeypatch, short=False)
