"""StateDepthEstimator (catavs.depth): the EKF on (n, rho) per line, on cases with a known answer,
against the difference filter it complements (DepthEstimator)."""

from __future__ import annotations

import numpy as np
import pytest

from catavs.depth import DepthEstimator, StateDepthEstimator
from catavs.lines import PluckerLine
from tests.test_feature_sets import _trajectory


def _lines(seed: int, k: int = 4) -> PluckerLine:
    rng = np.random.default_rng(seed)
    return PluckerLine.from_point_direction(rng.uniform(-1, 1, (k, 3)) + [0, 0, 1.5], rng.normal(size=(k, 3)))


@pytest.mark.parametrize("guess", [0.5, 1.5])
def test_state_filter_converges_to_the_true_distance(guess):
    """Constant twist, exact normals, started 50 % off: the moving h reached to 1e-3."""
    twist = np.array([0.05, -0.04, 0.06, 0.02, -0.03, 0.01])
    ns, hs, us = _trajectory(_lines(3), twist, 0.04, 300)
    est = StateDepthEstimator(guess * hs[0], sigma_n=1e-6, q=0.0)
    for t in range(300):
        est.step(ns[t], ns[t + 1], us[t], twist, 0.04)
    assert np.abs(est.h_hat / hs[-1] - 1).max() < 1e-3
    assert np.all(est.h_sigma < 1e-3 * hs[-1]) and np.all(est.information() > 0)


def test_state_filter_without_translation_is_not_updated():
    twist = np.array([0.0, 0.0, 0.0, 0.1, -0.2, 0.05])
    ns, hs, us = _trajectory(_lines(4, 3), twist, 0.04, 50)
    est = StateDepthEstimator(1.3 * hs[0], sigma_n=1e-6, q=0.0)
    for t in range(50):
        est.step(ns[t], ns[t + 1], us[t], twist, 0.04)
    assert np.allclose(est.h_hat, 1.3 * hs[0], rtol=1e-9)
    assert np.allclose(est.information(), 0.0)


def test_state_filter_with_noise_is_consistent_and_beats_the_difference_filter():
    """Noisy normals (sigma 1e-3), 40 seeds, 4 lines, a short excitation (100 steps): the state
    filter's errors are within 4 reported sigmas, its RMS relative error below 5 %, and smaller
    than the difference filter's (whose under-weighted data leave it pulled towards the guess)."""
    twist = np.array([0.1, -0.08, 0.1, 0.0, 0.0, 0.0])
    errs_state, errs_diff, within = [], [], []
    for seed in range(40):
        ns, hs, us = _trajectory(_lines(100 + seed), twist, 0.04, 100)
        rng = np.random.default_rng(seed)
        noisy = ns + 1e-3 * rng.normal(size=ns.shape)
        noisy /= np.linalg.norm(noisy, axis=-1, keepdims=True)
        a = StateDepthEstimator(1.5 * hs[0], sigma_n=1e-3, q=0.0)
        b = DepthEstimator(1.5 * hs[0], sigma_n=1e-3, q=0.0)
        for t in range(100):
            a.step(noisy[t], noisy[t + 1], us[t], twist, 0.04)
            b.step(noisy[t], noisy[t + 1], us[t], twist, 0.04)
        errs_state.append(a.h_hat / hs[-1] - 1)
        errs_diff.append(b.h_hat / hs[-1] - 1)
        within.append(np.abs(a.h_hat - hs[-1]) < 4 * a.h_sigma)
    es, ed = np.array(errs_state), np.array(errs_diff)
    assert np.mean(within) > 0.97
    assert np.sqrt(np.mean(es**2)) < 0.05
    assert np.sqrt(np.mean(es**2)) < np.sqrt(np.mean(ed**2))


def test_state_filter_holds_invalid_lines_and_restarts_them():
    est = StateDepthEstimator(np.array([1.0, 2.0]))
    n0 = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0]])
    n1 = np.array([[0.0, 0.01, 1.0], [np.nan, np.nan, np.nan]])
    n1 = n1 / np.linalg.norm(n1, axis=1, keepdims=True)
    u = np.array([[1.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
    tw = np.array([0, 0.1, 0, 0, 0, 0.0])
    est.step(n0, n1, u, tw, 0.04)
    assert np.isfinite(est.h_hat).all() and est.h_hat[1] == pytest.approx(2.0, rel=1e-12)
    assert np.isnan(est.n_state[1]).all()  # restarted from its next valid normal
    est.step(n1, np.array([[0.0, 0.02, 1.0], [0.0, 1.0, 0.0]]), u, tw, 0.04)
    assert np.isfinite(est.n_state).all()
    with pytest.raises(Exception, match="expected"):
        est.step(n0[:1], n1[:1], u[:1], tw, 0.04)


@pytest.mark.slow
@pytest.mark.parametrize("guess", [0.5, 1.5])
def test_arm_sampled_with_estimated_h_within_twice_known_h(guess):
    """The issue's target on arm-eye-in-hand, sampled mode (noisy normals), h started 50 % off:
    converges, final pose errors within 2x of the same model with the true h."""
    from catavs.runner.arm import simulate_arm
    from catavs.scenario import load_scenario

    sc = load_scenario("arm-eye-in-hand")
    known = simulate_arm(sc.model_copy(update={"control": sc.control.model_copy(update={"interaction": "current"})}),
                         "sampled")
    est = simulate_arm(sc.model_copy(update={"control": sc.control.model_copy(
        update={"interaction": "estimated", "h_guess_factor": guess})}), "sampled")
    assert known.converged and est.converged, (known.status, est.status)
    assert est.translation_error_m[-1] <= 2 * known.translation_error_m[-1]
    assert est.rotation_error_deg[-1] <= 2 * known.rotation_error_deg[-1]


@pytest.mark.slow
def test_pioneer_image_mode_metric_target_with_online_h():
    """pioneer-experiment, image mode (rendered, tracked), h started at 1.5 m for 1.2 m: the
    metric target is reached within 1 cm (-20 cm without the estimate)."""
    from catavs.runner.pioneer import simulate_pioneer
    from catavs.scenario import load_scenario

    sc = load_scenario("pioneer-experiment")
    sc = sc.model_copy(update={"control": sc.control.model_copy(update={"h_estimation": "online"})})
    res = simulate_pioneer(sc, "image")
    sm = res.summary()
    assert res.converged, res.status
    assert abs(sm["final_lateral_error_m"]) <= 0.01
    assert abs(sm["final_h_relative_error"]) < 0.01
