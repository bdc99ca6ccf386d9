"""Issue #14, calibrated exact mode: the arm's depth filter consistent (mean NIS O(1), not ~1e6).

Two causes, each with its test: the filter propagated n with the model direction u held fixed
over the step (u' = -w x u was missing; the midpoint rule then left O((|twist| dt)^2) per step,
far above exact mode's sigma_n = 1e-6), and the arm fed it the command held over the step while
the UR10 holds joint velocities (the executed camera motion up to 25 % off the command). The arm
now propagates with the executed motion (``executed_body_twist`` of the poses the controller
reads) and the filter rotates u over the step and integrates with RK4.
"""

from __future__ import annotations

import numpy as np
import pytest

from catavs.depth import StateDepthEstimator, executed_body_twist
from catavs.geometry import pose_inverse, se3_exp
from catavs.lines import PluckerLine
from tests.test_feature_sets import _trajectory


def _lines(seed: int, k: int = 6) -> PluckerLine:
    rng = np.random.default_rng(seed)
    return PluckerLine.from_point_direction(rng.uniform(-1, 1, (k, 3)) + [0, 0, 1.5], rng.normal(size=(k, 3)))


def test_executed_body_twist_inverts_the_exponential():
    """log of the camera's displacement: se3_exp(dt tau) recovered on 300 random twists (a third
    with w = 0, the small-angle branch; a third with |w dt| ~ 1e-7), and the scene-in-camera
    poses read the right way round (T_c_o_1 = se3_exp(dt tau)^-1 T_c_o_0)."""
    rng = np.random.default_rng(4)
    for i in range(300):
        tau = rng.normal(size=6) * [0.5, 0.5, 0.5, 1.0, 1.0, 1.0]
        if i % 3 == 0:
            tau[3:] = 0.0
        elif i % 3 == 1:
            tau[3:] *= 1e-6
        dt = rng.uniform(0.01, 0.5)
        T_c_o_0 = se3_exp(rng.normal(size=6))
        T_c_o_1 = pose_inverse(se3_exp(dt * tau)) @ T_c_o_0
        np.testing.assert_allclose(executed_body_twist(T_c_o_0, T_c_o_1, dt), tau, rtol=1e-9, atol=1e-9)
    assert np.array_equal(executed_body_twist(np.eye(4), np.eye(4), 0.04), np.zeros(6))


@pytest.mark.parametrize("w_scale", [1.0, 10.0])
def test_exact_normals_at_a_constant_twist_give_no_innovation(w_scale):
    """Exact normals, constant twist with rotation (|w| up to 0.37 rad/s), 6 lines, 200 steps from
    the true rho: every innovation is model error only, so the mean NIS (sigma_n = 1e-6) must stay
    far below the consistent 2, and h stays within 1e-6 relative. With u held fixed over the step
    (before issue #14) these cases gave NIS 15-2e4 and 6e2-1.4e6 per line, h up to 2e-3 off."""
    twist = np.array([0.05, -0.04, 0.06, 0.02 * w_scale, -0.03 * w_scale, 0.01 * w_scale])
    ns, hs, us = _trajectory(_lines(8), twist, 0.04, 200)
    est = StateDepthEstimator(hs[0], sigma_n=1e-6, q=0.0)
    for t in range(200):
        est.step(ns[t], ns[t + 1], us[t], twist, 0.04)
    assert np.all(est.mean_nis() < 0.2), est.mean_nis()
    assert np.abs(est.h_hat / hs[-1] - 1).max() < 1e-6


def _calibrated(features: str):
    from catavs.runner.arm import simulate_arm
    from catavs.scenario import load_scenario

    sc = load_scenario("arm-eye-to-hand")
    return simulate_arm(sc.model_copy(update={"control": sc.control.model_copy(
        update={"features": features, "interaction": "estimated"})}), "exact")


@pytest.mark.parametrize("features", ["sphere", "invariant"])
def test_calibrated_eye_to_hand_exact_filter_is_consistent(features):
    """arm-eye-to-hand, exact, h started 50 % high: mean NIS per line below 5 (a consistent filter
    gives ~2 with noisy normals; exact normals carry no noise, so only model error can raise it;
    measured 0.01-1.8; before: 1.3e6-3.9e6), h to 0.1 % (before: sphere up to -1.8 %, invariant
    -7.9 %), and the UR10 did damp steps (the executed motion is not the command)."""
    res = _calibrated(features)
    assert res.converged, res.status
    sm = res.summary()
    nis = np.array(sm["h_mean_nis"])
    assert nis.shape == (4,) and np.all(nis < 5.0), nis
    assert np.abs(sm["final_h_relative_error"]).max() < 1e-3, sm["final_h_relative_error"]
    if features == "sphere":
        assert res.limits_hit["damped"] > 0
