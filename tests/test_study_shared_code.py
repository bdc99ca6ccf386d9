"""The batched study calls the library's gain, conic-to-feature and lifting code (#10): the batched
forms equal the scalar ones they replace."""

from __future__ import annotations

import numpy as np

from catavs.camera import CentralCamera, lift_normalized
from catavs.conics import features_from_pixel_conic, features_from_pixel_conics
from catavs.control.gains import AdaptiveGain, ConstantGain
from catavs.lines import conic_pixels
from catavs.study import features_from_pixel_conics_batch


def test_batched_gains_equal_the_scalar_calls():
    x = np.concatenate([[0.0, 1e-9, 1e3, np.inf], np.random.default_rng(0).exponential(0.3, 200)])
    for g in (AdaptiveGain(4.0, 0.4, 30.0), AdaptiveGain(1.0, 1.0, 5.0), AdaptiveGain(0.5, 2.0, 1.0),
              ConstantGain(0.7)):
        assert np.array_equal(g.values(x), np.array([g(v) for v in x]))
        assert g.values(x.reshape(4, 51)).shape == (4, 51)


def test_batched_conic_features_equal_the_scalar_reader():
    rng = np.random.default_rng(1)
    cam = CentralCamera.from_generalized_focal(1.0, 200.0, 200.0, 512.0, 384.0, 1024, 768)
    n = rng.normal(size=(6, 5, 3))
    n[:, 0, 2] = 0.0  # n_z = 0: not valid in both
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    Om = conic_pixels(n.reshape(-1, 3), cam.xi, cam.K).reshape(6, 5, 3, 3)
    K_est = np.broadcast_to(cam.K, (6, 3, 3)).copy()
    K_est[:, 0, 2] += rng.uniform(-20, 20, 6)
    s, valid = features_from_pixel_conics(Om, K_est)
    assert not valid[:, 0].any() and valid[:, 1:].all()
    for r in range(6):
        for i in range(5):
            s_i, ok = features_from_pixel_conic(Om[r, i], K_est[r])
            assert ok == valid[r, i]
            if ok:
                assert np.allclose(s[r, i], s_i, rtol=1e-12, atol=1e-12)
    s2, v2 = features_from_pixel_conics_batch(Om, K_est)
    assert np.array_equal(v2, valid) and np.array_equal(s2[valid], s[valid])


def test_lift_normalized_is_the_cameras_lift():
    rng = np.random.default_rng(2)
    for xi in (0.0, 0.6, 1.0, 1.3):
        cam = CentralCamera.from_generalized_focal(xi, 200.0, 210.0, 320.0, 240.0)
        uv = rng.uniform(-200, 900, (500, 2))
        X, valid = cam.lift(uv)
        Xn, ok = lift_normalized(cam.pixels_to_normalized(uv), xi)
        assert np.array_equal(X[valid], Xn[valid]) and np.all(ok[valid])
        assert np.allclose(np.linalg.norm(Xn[ok], axis=-1), 1.0)
        if xi > 1.0:
            assert not ok.all()  # outside the elliptical mirror's image: not ok
