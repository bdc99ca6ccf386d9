"""StateDepthEstimator's consistency (issue #14, h unknown with a miscalibrated camera): the NIS
of a consistent filter, the direction error in its noise model, and why the arm runs without a
random walk on rho (weakly excited, biased steps must not overwrite a well-excited estimate)."""

from __future__ import annotations

import numpy as np
import pytest

from catavs.depth import StateDepthEstimator
from catavs.geometry import se3_exp
from tests.test_depth_state import _lines
from tests.test_feature_sets import _trajectory

TWIST = np.array([0.1, -0.08, 0.1, 0.05, -0.04, 0.03])
#: A wrong calibration's reading of the normals (about the miscalibrated scenario's 12 % / 13 %).
WRONG = np.array([[1.12, 0.0, 0.05], [0.0, 0.88, 0.0], [0.0, 0.0, 1.0]])


def _unit(a: np.ndarray) -> np.ndarray:
    return a / np.linalg.norm(a, axis=-1, keepdims=True)


def _noisy_runs(read=None, u_error: float = 0.0, sigma_u: float = 0.0, seeds: int = 40, steps: int = 150):
    """40 seeds x 4 lines, noisy normals (sigma 1e-3, optionally read through ``read``), the model's
    directions off by a fixed U(-u_error, u_error) per component: (mean NIS, within 3 sigma, error)."""
    nis, within, err = [], [], []
    for seed in range(seeds):
        ns, hs, us = _trajectory(_lines(100 + seed), TWIST, 0.04, steps)
        rng = np.random.default_rng(seed)
        seen = ns if read is None else _unit(ns @ read.T)
        seen = _unit(seen + 1e-3 * rng.normal(size=ns.shape))
        u_model = _unit(us + rng.uniform(-u_error, u_error, size=(1,) + us.shape[1:])) if u_error else us
        est = StateDepthEstimator(1.5 * hs[0], sigma_n=1e-3, q=0.0, sigma_u=sigma_u)
        for t in range(steps):
            est.step(seen[t], seen[t + 1], u_model[t], TWIST, 0.04)
        nis.append(est.mean_nis())
        within.append(np.abs(est.h_hat - hs[-1]) < 3 * est.h_sigma)
        err.append(est.h_hat / hs[-1] - 1)
    return np.concatenate(nis), np.concatenate(within), np.concatenate(err)


def test_mean_nis_is_nan_before_any_update_and_counts_only_valid_lines():
    est = StateDepthEstimator(np.array([1.0, 2.0]), sigma_n=1e-3)
    assert np.isnan(est.mean_nis()).all()
    n0 = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0]])
    n1 = _unit(np.array([[0.0, 0.01, 1.0], [np.nan, np.nan, np.nan]]))
    est.step(n0, n1, np.array([[1.0, 0.0, 0.0]] * 2), np.array([0, 0.1, 0, 0, 0, 0.0]), 0.04)
    assert np.isfinite(est.mean_nis()[0]) and np.isnan(est.mean_nis()[1])
    assert est.nis_count.tolist() == [1, 0]


@pytest.mark.slow  # statistical, 7-15 s each (make test: 13 min before)
def test_a_consistent_filter_has_a_mean_nis_of_two():
    """Calibrated noisy normals, exact model: the innovation of a unit normal has two degrees of
    freedom, so each line's mean NIS over 150 steps is chi-square(2) / 150 around 2 (sd 0.16)."""
    nis, within, _ = _noisy_runs()
    assert 1.8 < np.median(nis) < 2.25
    assert np.mean(within) > 0.9


@pytest.mark.slow  # statistical, 7-15 s each (make test: 13 min before)
def test_nis_flags_normals_read_through_a_wrong_calibration():
    """The same motion read through a 12 % wrong calibration: the innovations are far larger than
    the filter's covariance says (median NIS > 10), the inconsistency the summary reports."""
    nis, _, _ = _noisy_runs(read=WRONG)
    assert np.median(nis) > 10


@pytest.mark.slow  # statistical, 7-15 s each (make test: 13 min before)
def test_the_model_direction_error_in_the_noise_model_keeps_the_filter_consistent():
    """u off by U(-0.05, 0.05) per component (arm-eye-in-hand's line_direction_error): without it
    in the noise model the filter is overconfident (NIS >> 2, half its errors beyond 3 sigma);
    with sigma_u = 0.05 / sqrt(3) its NIS is near 2 and its sigma honest."""
    nis0, within0, err0 = _noisy_runs(u_error=0.05)
    nis1, within1, err1 = _noisy_runs(u_error=0.05, sigma_u=0.05 / np.sqrt(3.0))
    assert np.median(nis0) > 5 and np.mean(within0) < 0.65
    assert np.median(nis1) < 3 and np.mean(within1) > 0.75
    assert np.sqrt(np.mean(err1**2)) <= np.sqrt(np.mean(err0**2))


def _two_phases(read, q_per_rho2: float):
    """A well-excited translation (60 steps), then 300 steps of rotation with little translation:
    h error (k,) after each phase, normals read through ``read`` (None: exact)."""
    lines = _lines(7)
    tw1 = np.array([0.1, -0.08, 0.1, 0.0, 0.0, 0.0])
    tw2 = np.array([0.004, 0.003, -0.004, 0.15, -0.1, 0.12])
    ns1, hs1, us1 = _trajectory(lines, tw1, 0.04, 60)
    T1 = np.eye(4)
    for _ in range(60):
        T1 = T1 @ se3_exp(0.04 * tw1)
    ns2, hs2, us2 = _trajectory(lines.transformed(np.linalg.inv(T1)), tw2, 0.04, 300)
    f = (lambda n: n) if read is None else (lambda n: _unit(n @ read.T))
    est = StateDepthEstimator(1.5 * hs1[0], sigma_n=1e-6, q=q_per_rho2 * float(np.mean(1 / hs1[0])) ** 2)
    for t in range(60):
        est.step(f(ns1[t]), f(ns1[t + 1]), us1[t], tw1, 0.04)
    e1 = est.h_hat / hs1[-1] - 1
    for t in range(300):
        est.step(f(ns2[t]), f(ns2[t + 1]), us2[t], tw2, 0.04)
    return e1, est.h_hat / hs2[-1] - 1


def test_without_a_random_walk_exact_normals_keep_the_true_distance():
    """Known answer: exact normals, q = 0 (the arm's setting): h to 1e-3 after both phases."""
    e1, e2 = _two_phases(None, 0.0)
    assert np.abs(e1).max() < 1e-3 and np.abs(e2).max() < 1e-3


def test_weakly_excited_biased_steps_do_not_overwrite_a_well_excited_estimate():
    """Normals read through a wrong calibration: the rotation-dominated phase fits a wrong rho
    (the rotation's image through the wrong calibration leaks into the translation's signature).
    A random walk on rho (q = 1e-6 rho^2 / s, the arm's former setting) forgets the excited phase
    and follows it (~ -90 %); without it the estimate moves less than half as far on every line."""
    a1, a2 = _two_phases(WRONG, 0.0)
    b1, b2 = _two_phases(WRONG, 1e-6)
    assert np.all(np.abs(a2 - a1) < 0.5 * np.abs(b2 - b1))
    assert np.abs(b2).min() > 0.5  # the former setting: every line's h more than 50 % off


@pytest.fixture(scope="module")
def miscalibrated_exact_runs():
    """arm-eye-to-hand-miscalibrated, exact features: the known-h run (interaction current) and the
    estimated runs from h started 50 % below and above."""
    from catavs.runner.arm import simulate_arm
    from catavs.scenario import load_scenario

    sc = load_scenario("arm-eye-to-hand-miscalibrated")

    def run(**ctrl):
        return simulate_arm(sc.model_copy(update={"control": sc.control.model_copy(update=ctrl)}), "exact")

    return run(interaction="current"), [run(interaction="estimated", h_guess_factor=g) for g in (0.5, 1.5)]


@pytest.mark.slow
def test_miscalibrated_exact_with_estimated_h_converges_and_forgets_the_guess(miscalibrated_exact_runs):
    """The case s20depth fixed: arm-eye-to-hand-miscalibrated, exact features, h started 50 % above
    and below: both converge and the final estimates no longer depend on the guess (before: line 1
    -7 % from +50 %, -72 % from -50 %)."""
    _, runs = miscalibrated_exact_runs
    finals = []
    for est in runs:
        assert est.converged, est.status
        sm = est.summary()
        assert len(sm["h_mean_nis"]) == 4
        finals.append(np.array(sm["final_h_hat_m"]))
    assert np.all(np.abs(finals[0] / finals[1] - 1) < 0.03)


@pytest.mark.slow
@pytest.mark.xfail(strict=True, reason=(
    "issue 14's 2x target with the paper's law (eq. 20), NOT met: 0.46 / 0.70 um against 0.17 um with "
    "known h (2.8x / 4.1x), rotation 1.6x / 2.04x. Why (s22calib, docs/features.md; "
    "test_the_residual_decays_along_the_slowest_mode_that_h_sets): the pose error at the stop is the "
    "residual's direction times the tolerance, the residual lies along the slowest modes of L_hat(h)^+ L, "
    "and with the known h the three slowest are within 0.4 % of one another (the direction the run "
    "arrives with is kept: a favourable one), while the filter's h (no constant h explains normals read "
    "through a 12 % wrong calibration) makes a separated slow pair; forced h off by U(-3 %, 3 %) already "
    "fails the 2x in 5 of 12 draws. Met with control.weak_mode_gain (test below). strict: this fails the "
    "suite if the target is reached with the paper's law, so the docs get updated"))
def test_miscalibrated_exact_with_estimated_h_within_twice_known_h(miscalibrated_exact_runs):
    """Final pose errors within 2x of the known-h run from h started +-50 % (issue 14's target)."""
    known, runs = miscalibrated_exact_runs
    for est in runs:
        assert est.translation_error_m[-1] <= 2 * known.translation_error_m[-1]
        assert est.rotation_error_deg[-1] <= 2 * known.rotation_error_deg[-1]


def _goal_models(sc):
    """At the goal of ``sc`` (exact features): the true Jacobian J (2k, 6) of the features the
    controller measures (the true camera's image read through the estimated calibration) with
    respect to the camera's body twist relative to the target (T_c_o = exp(-delta) T_c_o*), by
    central differences, and L_hat(h) (2k, 6), the controller's model at s* for distances h (k,)
    (the same twist; eye-to-hand's eq. (21) is a similarity of L_hat^+ J, its modes the same)."""
    from catavs.features import stack_rows
    from catavs.measurement import FeatureMeasurer, FeatureMode
    from catavs.pipeline.arm import arm_task, model_lines

    task = arm_task(sc)
    meas = FeatureMeasurer(task.camera_true, task.camera_est, FeatureMode.EXACT)
    Ts = task.T_c_o_star

    def s_of(delta):
        T = se3_exp(-delta) @ Ts
        return meas.measure(task.lines_o.transformed(T), T)[0].reshape(-1)

    eps = 1e-6
    J = np.stack([(s_of(eps * d) - s_of(-eps * d)) / (2 * eps) for d in np.eye(6)], axis=1)
    lines = task.lines_o.transformed(Ts).canonical()
    u = (Ts[:3, :3] @ task.lines_o.u.T).T
    s_star = s_of(np.zeros(6)).reshape(-1, 2)
    return J, (lambda h: stack_rows(model_lines(s_star, u, h, lines.u))), lines.h


@pytest.mark.slow
def test_the_residual_decays_along_the_slowest_mode_that_h_sets(miscalibrated_exact_runs):
    """Why the miscalibrated exact runs are 3-4x (issue 14). Near the goal the loop is linear,
    delta <- (I - lambda dt L_hat(h)^+ J) delta: each run's last 300 steps decay at lambda dt times
    the slowest real part of eig(L_hat(h)^+ J) (to 5 %), with h the run's (known; the filter's final
    estimate, relative to the true h). With the known h the three slowest modes lie within 1 % of
    one another (they do not separate in a run: the residual keeps the direction it arrives
    with); the filter's h makes a slow pair at least 15 % below the next mode, whose direction the
    residual takes (the pose error per unit feature error 0.54-0.80 m against 0.20 m)."""
    known, runs = miscalibrated_exact_runs
    J, L_hat, h_goal = _goal_models(known.scenario)
    lam_dt = 0.5 * known.scenario.control.dt_s  # constant gain 0.5
    slowest = []
    for run, h in [(known, h_goal)] + [(r, h_goal * r.h_hat[-1] / r.h_true[-1]) for r in runs]:
        e = run.error_norm
        measured = (np.log(e[-301]) - np.log(e[-1])) / 300
        re = np.sort(np.linalg.eigvals(np.linalg.pinv(L_hat(h)) @ J).real)
        assert measured == pytest.approx(lam_dt * re[0], rel=0.05)
        slowest.append(re)
    assert slowest[0][2] / slowest[0][0] - 1 < 0.01
    for re in slowest[1:]:
        assert re[2] / re[0] - 1 > 0.15


@pytest.mark.slow
def test_miscalibrated_exact_with_a_weak_mode_gain_is_within_twice_known_h(miscalibrated_exact_runs):
    """The remedy (issue 14): control.weak_mode_gain 8 inverts the model's weakly seen directions
    up to 8x harder near the goal, so the residual at the stop lies along the best-seen direction
    whatever h: from h +-50 % the final pose errors are within 2x of the known-h run with the same
    law and of the paper's law's known-h run (0.17 um)."""
    from catavs.runner.arm import simulate_arm

    paper_known, _ = miscalibrated_exact_runs
    sc = paper_known.scenario

    def run(**ctrl):
        return simulate_arm(sc.model_copy(update={"control": sc.control.model_copy(
            update={"weak_mode_gain": 8.0, **ctrl})}), "exact")

    known = run(interaction="current")
    assert known.converged
    for g in (0.5, 1.5):
        est = run(interaction="estimated", h_guess_factor=g)
        assert est.converged, est.status
        for ref in (known, paper_known):
            assert est.translation_error_m[-1] <= 2 * ref.translation_error_m[-1]
            assert est.rotation_error_deg[-1] <= 2 * ref.rotation_error_deg[-1]


def test_the_weak_mode_gain_defaults_to_one_and_acts_only_near_the_goal(tmp_path):
    """Default 1 in every built-in arm scenario; bad values and the planned / invariant laws
    refused; with G = 8 the controller's command is the paper's law's far from the goal and the
    weak-mode law's once the previous |s - s*| is within WEAK_MODE_NEAR tolerances."""
    from catavs.control.ibvs import prepare_model
    from catavs.errors import ScenarioError
    from catavs.features import features_from_normal
    from catavs.pipeline.arm import WEAK_MODE_NEAR, ArmController, arm_task, camera_from_base
    from catavs.pipeline.streams import model_rng
    from catavs.scenario import load_scenario
    from tests.test_depth_calibration import _scenario

    for name in ("arm-eye-in-hand", "arm-eye-to-hand", "arm-eye-to-hand-miscalibrated"):
        assert load_scenario(name).control.weak_mode_gain == 1.0
    for bad in ({"weak_mode_gain": 0.5}, {"weak_mode_gain": 1e4},
                {"weak_mode_gain": 8.0, "interaction": "planned"},
                {"weak_mode_gain": 8.0, "features": "invariant"}):
        with pytest.raises(ScenarioError, match="weak_mode_gain"):
            _scenario(tmp_path, **bad)

    def controllers():
        out = []
        for G in (1.0, 8.0):
            task = arm_task(_scenario(tmp_path, weak_mode_gain=G))
            s_star = features_from_normal(task.lines_o.transformed(task.T_c_o_star).canonical().n)[0]
            out.append((ArmController(task, s_star, camera_from_base(task), model_rng(0), "exact"), task, s_star))
        return out

    (plain, task, s_star), (weak, _, _) = controllers()
    assert weak.config.weak_mode_gain == 1.0 and weak.config_near.weak_mode_gain == 8.0
    np.testing.assert_array_equal(weak.desired_near.L_pinv, prepare_model(weak.L_star, weak_mode_gain=8.0).L_pinv)
    T0 = np.linalg.inv(task.T_w_c0) @ task.T_w_o0
    s0 = features_from_normal(task.lines_o.transformed(T0).canonical().n)[0]
    ok = np.ones(len(s0), bool)
    a, b = plain.step(0, s0, ok).command, weak.step(0, s0, ok).command
    np.testing.assert_array_equal(a.twist_vw, b.twist_vw)  # far: the paper's law
    # near: s* + a small offset, after a step whose |s - s*| was below the threshold
    s1 = s_star + 1e-3 * weak.tolerance * np.arange(s_star.size).reshape(s_star.shape)
    for c in (plain, weak):
        c._error_norm = 0.5 * WEAK_MODE_NEAR * c.tolerance
    a, b = plain.step(1, s1, ok).command, weak.step(1, s1, ok).command
    e = (s1 - s_star).reshape(-1)
    np.testing.assert_allclose(a.twist_vw, -0.5 * plain.desired.L_pinv @ e, rtol=1e-12, atol=1e-18)
    np.testing.assert_allclose(b.twist_vw, -0.5 * weak.desired_near.L_pinv @ e, rtol=1e-12, atol=1e-18)
    assert not np.allclose(a.twist_vw, b.twist_vw, rtol=1e-3, atol=0)


def test_a_weak_mode_gain_that_would_overshoot_is_refused_on_one_line(tmp_path):
    """lambda dt G >= 1 (the weakest direction would overshoot each step near the goal; the review
    found G = 1000 with gain 1/s cycling to the step limit): refused, naming the bound; the same
    G with a smaller gain, and the issue's G = 8 with the default gain, are accepted."""
    from catavs.errors import ScenarioError
    from tests.distributed_runs import scenario_file
    from tests.test_cli import _assert_one_line_error, run
    from tests.test_depth_calibration import _scenario

    with pytest.raises(ScenarioError, match=r"weak_mode_gain < 25"):  # 1 / (1.0 /s x 0.04 s)
        _scenario(tmp_path, weak_mode_gain=1000.0, gain={"kind": "constant", "value": 1.0})
    with pytest.raises(ScenarioError, match="overshoot"):  # adaptive: lambda at its largest, at_zero 2 /s
        _scenario(tmp_path, weak_mode_gain=16.0, gain={"kind": "adaptive"})
    ok = _scenario(tmp_path, weak_mode_gain=20.0, gain={"kind": "constant", "value": 1.0})
    assert ok.control.weak_mode_gain == 20
    assert _scenario(tmp_path, weak_mode_gain=8.0).control.weak_mode_gain == 8.0
    path = scenario_file(tmp_path / "cli", "arm-eye-in-hand", weak_mode_gain=1000.0, gain={"value": 1.0})
    _assert_one_line_error(run("sim", str(path)), "overshoot")


@pytest.mark.slow
def test_distributed_run_with_a_weak_mode_gain_equals_in_process(tmp_path):
    """arm-eye-to-hand-miscalibrated, ``interaction: estimated``, h from +50 %, weak_mode_gain 8
    through the services (controller-arm switches to the weak-mode law near the goal as
    ``catavs sim`` does): the run is ``catavs sim --features image``'s, step for step (1e-9)."""
    from catavs.recording.runs import result_from_recording
    from catavs.runner import simulate
    from catavs.scenario import load_scenario
    from tests.distributed_runs import assert_same_run, run_services, scenario_file

    path = scenario_file(tmp_path, "arm-eye-to-hand-miscalibrated", interaction="estimated", h_guess_factor=1.5,
                         weak_mode_gain=8.0)
    run_, rec = run_services(tmp_path, path)
    assert run_.end is not None and run_.end.converged, run_.end
    ref = simulate(load_scenario(str(path)), "image")
    assert ref.converged, ref.status
    assert_same_run(result_from_recording(rec), ref)
