"""Tests for catavs.control.ibvs (eqs. (18)-(20)) and catavs.control.gains."""

from __future__ import annotations

import numpy as np
import pytest

from catavs.control.gains import AdaptiveGain, ConstantGain
from catavs.control.ibvs import (
    IBVSConfig,
    InteractionModel,
    ModelInfo,
    ibvs_step,
    prepare_model,
    saturate_twist,
)
from catavs.errors import DegenerateConfigurationError, ShapeError
from catavs.features import features_from_normal, interaction_matrix_from_lines, stack_rows
from catavs.geometry import pose_error, pose_inverse, se3_exp
from catavs.lines import PluckerLine

SEED = 1820


def _scene(rng: np.random.Generator, k: int = 4) -> PluckerLine:
    """k lines in the world frame = the desired camera frame, well seen (|n_z| > 0.3)."""
    lines = []
    while len(lines) < k:
        ln = PluckerLine.from_point_direction(rng.uniform(-1.5, 1.5, 3) + [0, 0, 1.0], rng.normal(size=3))
        if abs(ln.n[2]) > 0.3 and 0.3 < ln.h < 3.0:
            lines.append(ln)
    return PluckerLine(np.stack([ln.n for ln in lines]), np.stack([ln.u for ln in lines]),
                       np.stack([ln.h for ln in lines]))


def _features(lines_c: PluckerLine) -> np.ndarray:
    s, valid = features_from_normal(lines_c.n)
    assert valid.all()
    return s.ravel()


def _task_matrix(lines_c: PluckerLine) -> np.ndarray:
    return stack_rows(interaction_matrix_from_lines(lines_c))


# ------------------------------------------------------------------------------------ prepare_model
def test_prepare_model_full_rank():
    rng = np.random.default_rng(SEED)
    for k in (3, 4, 6):
        L = _task_matrix(_scene(rng, k))
        info = prepare_model(L)
        assert isinstance(info, ModelInfo)
        assert info.rank == 6
        np.testing.assert_allclose(info.L_pinv, np.linalg.pinv(L), atol=1e-10 * np.abs(info.L_pinv).max())
        assert info.condition_number == pytest.approx(np.linalg.cond(L), rel=1e-10)
        np.testing.assert_allclose(info.L_pinv @ L, np.eye(6), atol=1e-9)


def test_prepare_model_two_lines_rank_deficient():
    rng = np.random.default_rng(SEED + 1)
    with pytest.raises(DegenerateConfigurationError, match="rank 4"):
        prepare_model(_task_matrix(_scene(rng, 2)))


def test_prepare_model_three_lines_in_one_interpretation_plane():
    """Three lines of the same plane through the centre share n: rank 3 < 6."""
    n = np.array([0.2, -0.3, 0.9])
    n /= np.linalg.norm(n)
    e1 = np.cross(n, [1.0, 0.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(n, e1)
    P = [0.8 * e1, 1.5 * e2, -0.5 * e1 + 0.7 * e2]
    u = [e2, e1, e1 + e2]
    lines = [PluckerLine.from_point_direction(p, d) for p, d in zip(P, u, strict=True)]
    stacked = PluckerLine(np.stack([ln.n for ln in lines]), np.stack([ln.u for ln in lines]),
                          np.stack([ln.h for ln in lines]))
    np.testing.assert_allclose(np.abs(stacked.n @ n), 1.0, atol=1e-12)
    L = _task_matrix(stacked)
    assert np.linalg.matrix_rank(L) == 3
    with pytest.raises(DegenerateConfigurationError):
        prepare_model(L)


def test_prepare_model_bad_inputs():
    with pytest.raises(ShapeError):
        prepare_model(np.zeros(6))
    with pytest.raises(ShapeError):
        prepare_model(np.zeros((8, 5)))
    L = np.eye(6)
    L[0, 0] = np.nan
    with pytest.raises(DegenerateConfigurationError):
        prepare_model(L)
    with pytest.raises(DegenerateConfigurationError):
        prepare_model(np.zeros((8, 6)))


def _with_singular_values(rng: np.random.Generator, sv: np.ndarray, m: int = 8):
    """(L (m, 6), U (m, 6), V (6, 6)): a random model with singular values ``sv`` (6,)."""
    U = np.linalg.qr(rng.normal(size=(m, 6)))[0]
    V = np.linalg.qr(rng.normal(size=(6, 6)))[0]
    return (U * sv) @ V.T, U, V


def test_weak_mode_gain_one_is_the_plain_pseudo_inverse_and_bad_gains_are_refused():
    rng = np.random.default_rng(SEED + 20)
    L = _task_matrix(_scene(rng, 4))
    assert np.array_equal(prepare_model(L, weak_mode_gain=1.0).L_pinv, prepare_model(L).L_pinv)
    for bad in (0.5, 0.0, -2.0, np.nan, np.inf):
        with pytest.raises(ValueError, match="weak_mode_gain"):
            prepare_model(L, weak_mode_gain=bad)


def test_weak_mode_gain_known_answer():
    """L = U diag(sigma) V^T: L_pinv L = V diag(min(sigma_1 / sigma_i, G)) V^T, rank and
    condition number unchanged."""
    rng = np.random.default_rng(SEED + 21)
    sv = np.array([10.0, 5.0, 2.0, 1.0, 0.5, 0.25])
    L, U, V = _with_singular_values(rng, sv)
    for G, g in ((4.0, [1, 2, 4, 4, 4, 4]), (30.0, [1, 2, 5, 10, 20, 30]), (1.5, [1, 1.5, 1.5, 1.5, 1.5, 1.5])):
        info = prepare_model(L, weak_mode_gain=G)
        np.testing.assert_allclose(info.L_pinv @ L, (V * np.array(g, float)) @ V.T, atol=1e-12 * G)
        np.testing.assert_allclose(info.L_pinv, (V * (np.array(g, float) / sv)) @ U.T, atol=1e-12 * G)
        assert info.rank == 6 and info.condition_number == pytest.approx(40.0, rel=1e-12)


def test_weak_mode_gain_leaves_the_residual_along_the_best_seen_direction():
    """The linear loop delta <- delta - lambda dt L_pinv L delta (L_hat = L) run until |L delta|
    is 1e-6 of its start: with G = 1 every mode decays alike, so |delta| / |L delta| keeps its
    start value (between 1 / sigma_1 and 1 / sigma_6); with G = sigma_1 / sigma_6 the residual lies
    along the first singular direction: |delta| / |L delta| = 1 / sigma_1 to 1 %."""
    rng = np.random.default_rng(SEED + 22)
    sv = np.array([10.0, 5.0, 2.0, 1.0, 0.5, 0.25])
    L, _, _ = _with_singular_values(rng, sv)
    for _ in range(20):
        d0 = rng.normal(size=6)
        for G in (1.0, 40.0):
            P = prepare_model(L, weak_mode_gain=G).L_pinv
            d = d0.copy()
            while np.linalg.norm(L @ d) > 1e-6 * np.linalg.norm(L @ d0):
                d = d - 0.02 * (P @ (L @ d))
            ratio = np.linalg.norm(d) / np.linalg.norm(L @ d)
            if G == 1.0:
                assert ratio == pytest.approx(np.linalg.norm(d0) / np.linalg.norm(L @ d0), rel=1e-9)
            else:
                assert ratio == pytest.approx(1.0 / sv[0], rel=0.01)


def test_ibvs_step_prepares_the_current_and_mean_models_with_the_configured_weak_mode_gain():
    rng = np.random.default_rng(SEED + 23)
    lines = _scene(rng, 4)
    L, L2 = _task_matrix(lines), _task_matrix(_scene(rng, 4))
    s, s_star = _features(lines), _features(_scene(rng, 4))
    cases = ((InteractionModel.CURRENT, L), (InteractionModel.ESTIMATED, L), (InteractionModel.MEAN, 0.5 * (L + L2)))
    for model, M in cases:
        cmd = ibvs_step(s, s_star, IBVSConfig(ConstantGain(0.5), model, weak_mode_gain=6.0), L_current=L, L_desired=L2)
        np.testing.assert_allclose(cmd.twist_vw, -0.5 * prepare_model(M, weak_mode_gain=6.0).L_pinv @ (s - s_star),
                                   rtol=1e-12, atol=1e-15)
        plain = ibvs_step(s, s_star, IBVSConfig(ConstantGain(0.5), model), L_current=L, L_desired=L2)
        assert not np.allclose(cmd.twist_vw, plain.twist_vw)


# ------------------------------------------------------------------------------------ ibvs_step
def test_ibvs_step_desired_model_is_minus_lambda_pinv_error():
    rng = np.random.default_rng(SEED + 2)
    lines = _scene(rng, 4)
    L = _task_matrix(lines)
    s_star = _features(lines)
    info = prepare_model(L)
    lam = 0.7
    config = IBVSConfig(gain=ConstantGain(lam), model=InteractionModel.DESIRED)
    for _ in range(20):
        s = s_star + rng.normal(scale=0.05, size=s_star.shape)
        cmd = ibvs_step(s, s_star, config, desired=info)
        e = s - s_star
        np.testing.assert_allclose(cmd.error, e, atol=0)
        np.testing.assert_allclose(cmd.task_error, np.linalg.pinv(L) @ e, atol=1e-12)
        np.testing.assert_allclose(cmd.twist_vw, -lam * np.linalg.pinv(L) @ e, atol=1e-12)
        assert cmd.gain == lam and not cmd.saturated
        assert cmd.rank == 6 and cmd.condition_number == info.condition_number
    # at the desired pose the command vanishes
    cmd0 = ibvs_step(s_star, s_star, config, desired=info)
    np.testing.assert_array_equal(cmd0.twist_vw, np.zeros(6))


def test_ibvs_step_current_and_mean_models():
    rng = np.random.default_rng(SEED + 3)
    lines = _scene(rng, 4)
    L_d = _task_matrix(lines)
    moved = lines.transformed(se3_exp(np.array([0.05, -0.02, 0.03, 0.02, 0.01, -0.03])))
    L_c = _task_matrix(moved)
    s, s_star = _features(moved), _features(lines)
    cur = ibvs_step(s, s_star, IBVSConfig(ConstantGain(1.0), InteractionModel.CURRENT), L_current=L_c)
    np.testing.assert_allclose(cur.twist_vw, -np.linalg.pinv(L_c) @ (s - s_star), atol=1e-12)
    mean = ibvs_step(s, s_star, IBVSConfig(ConstantGain(1.0), InteractionModel.MEAN), L_current=L_c,
                     L_desired=L_d)
    np.testing.assert_allclose(mean.twist_vw, -np.linalg.pinv(0.5 * (L_c + L_d)) @ (s - s_star), atol=1e-12)
    with pytest.raises(ValueError):
        ibvs_step(s, s_star, IBVSConfig(model=InteractionModel.DESIRED))
    with pytest.raises(DegenerateConfigurationError):
        ibvs_step(s[:4], s_star[:4], IBVSConfig(model=InteractionModel.CURRENT), L_current=L_c[:4])


def test_ibvs_step_adaptive_gain_uses_task_inf_norm():
    rng = np.random.default_rng(SEED + 4)
    lines = _scene(rng, 3)
    info = prepare_model(_task_matrix(lines))
    s_star = _features(lines)
    s = s_star + rng.normal(scale=0.1, size=s_star.shape)
    gain = AdaptiveGain(4.0, 0.4, 30.0)
    cmd = ibvs_step(s, s_star, IBVSConfig(gain=gain), desired=info)
    task = info.L_pinv @ (s - s_star)
    assert cmd.gain == pytest.approx(gain(float(np.max(np.abs(task)))))
    np.testing.assert_allclose(cmd.twist_vw, -cmd.gain * task, atol=1e-12)


# ------------------------------------------------------------------------------------ saturation
def test_saturate_twist_keeps_direction_and_bounds():
    rng = np.random.default_rng(SEED + 5)
    for _ in range(200):
        tw = rng.normal(size=6) * rng.uniform(0.01, 3.0)
        vmax, wmax = rng.uniform(0.05, 1.0, 2)
        out, sat = saturate_twist(tw, vmax, wmax)
        assert np.linalg.norm(out[:3]) <= vmax * (1 + 1e-12)
        assert np.linalg.norm(out[3:]) <= wmax * (1 + 1e-12)
        # the whole twist is scaled by one positive factor
        scale = np.linalg.norm(out) / np.linalg.norm(tw)
        np.testing.assert_allclose(out, scale * tw, atol=1e-15)
        assert 0 < scale <= 1
        within = np.linalg.norm(tw[:3]) <= vmax and np.linalg.norm(tw[3:]) <= wmax
        assert sat == (not within)
        if within:
            np.testing.assert_array_equal(out, tw)
        else:  # the binding limit is reached exactly
            assert max(np.linalg.norm(out[:3]) / vmax, np.linalg.norm(out[3:]) / wmax) == pytest.approx(1.0)


def test_ibvs_step_saturates():
    rng = np.random.default_rng(SEED + 6)
    lines = _scene(rng, 4)
    info = prepare_model(_task_matrix(lines))
    s_star = _features(lines)
    s = s_star + 0.5
    free = ibvs_step(s, s_star, IBVSConfig(ConstantGain(1.0)), desired=info)
    cfg = IBVSConfig(ConstantGain(1.0), max_linear_mps=0.05, max_angular_radps=0.1)
    cmd = ibvs_step(s, s_star, cfg, desired=info)
    assert cmd.saturated
    assert np.linalg.norm(cmd.twist_vw[:3]) <= 0.05 + 1e-15
    assert np.linalg.norm(cmd.twist_vw[3:]) <= 0.1 + 1e-15
    cos = cmd.twist_vw @ free.twist_vw / (np.linalg.norm(cmd.twist_vw) * np.linalg.norm(free.twist_vw))
    assert cos == pytest.approx(1.0, abs=1e-14)


# ------------------------------------------------------------------------------------ gains
def test_constant_gain():
    g = ConstantGain(0.3)
    assert g(0.0) == g(1e9) == 0.3


def test_adaptive_gain_limits_and_slope():
    g = AdaptiveGain(at_zero=4.0, at_infinity=0.4, slope_at_zero=30.0)
    assert g(0.0) == pytest.approx(4.0, abs=1e-15)
    assert g(np.inf) == pytest.approx(0.4, abs=1e-15)
    assert g(1e3) == pytest.approx(0.4, abs=1e-12)
    h = 1e-7
    assert (g(h) - g(0.0)) / h == pytest.approx(-30.0, rel=1e-5)
    xs = np.linspace(0, 2, 50)
    vals = np.array([g(x) for x in xs])
    assert np.all(np.diff(vals) < 0) and np.all(vals > 0.4)
    # no adaptation range: the gain is constant
    flat = AdaptiveGain(at_zero=0.5, at_infinity=0.5, slope_at_zero=10.0)
    assert flat(0.0) == flat(3.0) == 0.5
    assert AdaptiveGain(0.2, 0.5, 1.0)(0.0) == 0.5


# ------------------------------------------------------------------------------------ closed loop
@pytest.mark.parametrize("model", [InteractionModel.DESIRED, InteractionModel.CURRENT, InteractionModel.MEAN])
def test_closed_loop_free_flying_camera_converges_exponentially(model):
    """Four random lines, a free-flying camera integrated exactly with se3_exp, a small initial
    displacement (5 mm, 0.3 deg): |s - s*| decays as (1 - lambda dt)^N within 5 %."""
    rng = np.random.default_rng(SEED + 7)
    lines_w = _scene(rng, 4)  # the desired camera frame is the world frame
    s_star = _features(lines_w)
    L_star = _task_matrix(lines_w)
    info = prepare_model(L_star)
    lam, dt, steps = 1.0, 0.04, 60
    config = IBVSConfig(gain=ConstantGain(lam), model=model)
    d = rng.normal(size=6)
    d[:3] *= 0.005 / np.linalg.norm(d[:3])
    d[3:] *= np.radians(0.3) / np.linalg.norm(d[3:])
    T_w_c = se3_exp(d)
    errors = []
    for _ in range(steps + 1):
        lines_c = lines_w.transformed(pose_inverse(T_w_c))
        s = _features(lines_c)
        errors.append(np.linalg.norm(s - s_star))
        cmd = ibvs_step(s, s_star, config, desired=info, L_current=_task_matrix(lines_c), L_desired=L_star)
        T_w_c = T_w_c @ se3_exp(dt * cmd.twist_vw)
    errors = np.array(errors)
    expected = (1 - lam * dt) ** steps
    assert errors[-1] / errors[0] == pytest.approx(expected, rel=0.05)
    # exponential at every step, not only on average
    np.testing.assert_allclose(errors[1:] / errors[:-1], 1 - lam * dt, rtol=0.01)
    trans, rot = pose_error(np.eye(4), T_w_c)
    assert trans < 0.005 * 3 * expected and rot < 0.3 * 3 * expected
