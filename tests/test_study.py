"""Tests for catavs.study (batched convergence study) and a smoke test of catavs.bench."""

from __future__ import annotations

import math

import numpy as np
import pytest

from catavs.bench.control import bench_control
from catavs.conics import features_from_pixel_conic
from catavs.control.gains import ConstantGain
from catavs.control.ibvs import IBVSConfig, InteractionModel, ibvs_step, prepare_model
from catavs.errors import CatavsError
from catavs.features import features_from_normal, stack_rows
from catavs.geometry import pose, pose_inverse, se3_exp
from catavs.lines import conic_pixels
from catavs.runner.arm import build_lines, model_lines
from catavs.scenario import GainSpec, load_scenario
from catavs.study import (
    FACTORS,
    features_from_pixel_conics_batch,
    run_convergence_study,
    simulate_runs,
    study_table,
    write_study_plot,
)

SC = load_scenario("arm-eye-in-hand")
NO_ERRORS = dict(focal_error=0.0, center_error_px=0.0, direction_error=0.0, h_error=0.0)


def _with_gain(sc, value: float):
    return sc.model_copy(update={"control": sc.control.model_copy(update={"gain": GainSpec(value=value)})})


def _scalar_run(sc, T0, K_hat, u_hat, h_hat, steps, through_pixels: bool):
    """The same run, one step at a time: exact features, ibvs_step, se3_exp."""
    cam = sc.camera.build()
    lines_o = build_lines(sc)
    canon = lines_o.canonical()

    def measure(lines):
        if not through_pixels:
            return features_from_normal(lines.n)[0]
        return np.array([features_from_pixel_conic(conic_pixels(lines.n[j], cam.xi, cam.K), K_hat)[0]
                         for j in range(len(lines))])

    s_star = measure(canon)
    desired = prepare_model(stack_rows(model_lines(s_star, u_hat, h_hat, canon.u)))
    ctrl = sc.control
    config = IBVSConfig(ConstantGain(ctrl.gain.value), InteractionModel.DESIRED,
                        ctrl.max_linear_mps, ctrl.max_angular_radps)
    T = T0.copy()
    for _ in range(steps):
        s = measure(lines_o.transformed(pose_inverse(T)))
        cmd = ibvs_step(s.reshape(-1), s_star.reshape(-1), config, desired)
        T = T @ se3_exp(ctrl.dt_s * cmd.twist_vw)
    s = measure(lines_o.transformed(pose_inverse(T)))
    return T, float(np.linalg.norm(s - s_star))


def test_zero_errors_small_displacements_all_converge():
    res = run_convergence_study(_with_gain(SC, 2.0), 64, 1, max_scale=0.1, steps=300, **NO_ERRORS)
    assert res.converged.all()
    assert not res.lost.any() and not res.local_minimum.any()
    assert np.all(res.final_translation_error_m < 1e-3)


def test_huge_displacements_some_do_not_converge():
    res = run_convergence_study(SC, 64, 2, max_scale=5.0, steps=300, **NO_ERRORS)
    assert (~res.converged).any()
    assert res.converged.size == 64


def test_result_shapes_and_table():
    R, k = 24, len(SC.lines)
    res = run_convergence_study(SC, R, 3, steps=40, chunk=10)
    for name in ("initial_translation_m", "initial_rotation_deg", "focal_error", "direction_error_deg",
                 "converged", "local_minimum", "lost", "lost_step", "final_feature_error",
                 "final_translation_error_m", "final_rotation_error_deg", "condition_number"):
        assert getattr(res, name).shape == (R,), name
    assert res.center_error_px.shape == (R,) and res.center_error_px_uv.shape == (R, 2)
    assert res.h_error_per_line.shape == (R, k) and res.h_hat.shape == (R, k)
    assert res.T_initial.shape == res.T_final.shape == (R, 4, 4)
    assert res.K_hat.shape == (R, 3, 3) and res.u_hat.shape == (R, k, 3)
    assert res.s_star.shape == (R, 2 * k)
    assert not np.any(res.converged & res.lost)
    assert not np.any(res.local_minimum & (res.lost | res.converged))
    rows = study_table(res)
    assert {r["factor"] for r in rows} == set(FACTORS)
    assert all(set(r) == set(rows[0]) for r in rows)
    summary = res.summary()
    assert summary["samples"] == R
    assert summary["converged"] + summary["local_minima"] + summary["lost"] + summary["unfinished"] == R


def test_chunking_does_not_change_results():
    a = run_convergence_study(SC, 20, 4, steps=30, chunk=7)
    b = run_convergence_study(SC, 20, 4, steps=30, chunk=20, workers=2)
    np.testing.assert_array_equal(a.T_final, b.T_final)
    np.testing.assert_array_equal(a.converged, b.converged)


@pytest.mark.parametrize("calibration_error", [False, True])
def test_batched_run_equals_scalar_loop(calibration_error):
    steps = 150
    errors = dict(direction_error=0.1, h_error=0.2,
                  focal_error=0.1 if calibration_error else 0.0,
                  center_error_px=10.0 if calibration_error else 0.0)
    res = run_convergence_study(SC, 8, 5, max_scale=0.6, steps=steps, **errors)
    ok = np.flatnonzero(~res.lost)
    assert ok.size > 0
    i = int(ok[0])
    T, err = _scalar_run(SC, res.T_initial[i], res.K_hat[i], res.u_hat[i], res.h_hat[i], steps,
                         through_pixels=calibration_error)
    np.testing.assert_allclose(res.T_final[i], T, atol=1e-9, rtol=0)
    assert abs(res.final_feature_error[i] - err) < 1e-9


def test_batched_pixel_conic_features_match_scalar():
    rng = np.random.default_rng(0)
    cam = SC.camera.build()
    n = build_lines(SC).n
    K_hat = np.broadcast_to(cam.K, (3, 3, 3)).copy()
    K_hat[:, :2, 2] += rng.uniform(-20, 20, (3, 2))
    K_hat[:, 0, 0] *= 1.1
    Om = np.broadcast_to(conic_pixels(n, cam.xi, cam.K), (3, len(n), 3, 3))
    s, valid = features_from_pixel_conics_batch(Om, K_hat)
    assert valid.all()
    for r in range(3):
        for j in range(len(n)):
            np.testing.assert_allclose(s[r, j], features_from_pixel_conic(Om[r, j], K_hat[r])[0], atol=1e-12)


def test_lost_runs_are_marked_and_frozen_not_crashed():
    k = len(SC.lines)
    # camera looking along line 0's direction: its interpretation plane contains the mirror axis
    u0 = build_lines(SC).u[0]
    e1 = np.array([0.0, 1.0, 0.0])
    R_bad = np.stack([e1, np.cross(u0, e1), u0], axis=1)
    T0 = np.stack([pose(np.eye(3), np.array([0.02, -0.01, 0.01])), pose(R_bad, np.zeros(3))])
    cam = SC.camera.build()
    K_hat = np.broadcast_to(cam.K, (2, 3, 3)).copy()
    canon = build_lines(SC).canonical()
    out = simulate_runs(SC, T0, K_hat, np.broadcast_to(canon.u, (2, k, 3)),
                        np.broadcast_to(canon.h, (2, k)), steps=50)
    assert out["lost_reason"][0] == 0 and out["lost_step"][0] == -1
    assert out["lost_reason"][1] == 1 and out["lost_step"][1] == 0
    np.testing.assert_array_equal(out["T_final"][1], T0[1])  # frozen
    assert np.isfinite(out["T_final"]).all() and math.isfinite(out["final_feature_error"][0])
    # a study with huge displacements loses runs without crashing
    res = run_convergence_study(SC, 64, 6, max_scale=6.0, steps=100, **NO_ERRORS)
    assert res.lost.any()
    assert np.all(res.lost_step[res.lost] >= 0) and np.all(res.lost_step[~res.lost] == -1)
    assert np.isfinite(res.T_final).all()


def test_eye_to_hand_is_refused():
    with pytest.raises(CatavsError, match="eye-in-hand"):
        run_convergence_study(load_scenario("arm-eye-to-hand"), 4, 0, steps=5)


def test_write_study_plot(tmp_path):
    res = run_convergence_study(SC, 40, 7, steps=30)
    path = write_study_plot(res, tmp_path / "study.png")
    assert path.exists() and path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_bench_control_smoke():
    out = bench_control(repeats=200)
    for key in ("ibvs_step_median_us", "ibvs_step_p90_us", "full_step_median_us", "full_step_p90_us"):
        assert math.isfinite(out[key]) and out[key] > 0, key
