"""The ``invariant`` feature set and the sphere set's ``hybrid`` model in closed loop (``catavs sim``:
catavs.pipeline.arm + catavs.pipeline.invariant), eye-in-hand and eye-to-hand: convergence of the
built-in arm scenarios, the eye-to-hand mapping of the camera task against finite differences
(the object moved in the base frame), hybrid against mean, and the scenario's one-line errors."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml

from catavs.control.gains import ConstantGain
from catavs.control.ibvs import IBVSConfig, InteractionModel
from catavs.errors import ScenarioError
from catavs.feature_sets import interaction_matrix_invariant, invariant_features
from catavs.features import eye_to_hand_interaction_matrix
from catavs.geometry import pose, se3_exp, so3_exp, twist_transform
from catavs.pipeline.invariant import InvariantLaw
from catavs.runner.arm import simulate_arm
from catavs.scenario import load_scenario
from tests.test_cli import _assert_one_line_error, run
from tests.test_feature_sets import _n_of_pose, _random_lines

K = 4  # lines per group


def _arm(name: str, free: bool = False, displacement: dict | None = None, **control):
    sc = load_scenario(name)
    update = {"control": sc.control.model_copy(update=control)}
    if free:  # the UR10 of arm-eye-in-hand reaches a joint limit with the normal sets (docs/features.md)
        update["robot"] = sc.robot.model_copy(update={"kind": "free-flyer"})
    if displacement:
        update["displacement"] = sc.displacement.model_copy(update=displacement)
    return sc.model_copy(update=update)


# ------------------------------------------------------------------------------ closed loop
@pytest.mark.parametrize("mode", ["exact", "sampled"])
@pytest.mark.parametrize("name,free", [("arm-eye-in-hand", True), ("arm-eye-to-hand", False),
                                       ("arm-eye-to-hand-miscalibrated", False)])
def test_invariant_set_converges(name, free, mode):
    sc = _arm(name, free, features="invariant")
    if name.endswith("miscalibrated") and mode == "exact":
        # exact normals through a wrong calibration are fitted to image points whose sampling jumps
        # with the pose (steps of ~3e-4 in n): the normal sets (sphere too) stall near the goal,
        # ~3e-5 m / 0.05 deg, above the exact threshold (docs/features.md); that accuracy is checked
        res = simulate_arm(sc.model_copy(update={"control": sc.control.model_copy(update={"max_steps": 1000})}),
                           mode)
        assert res.translation_error_m[-1] < 1e-4 and res.rotation_error_deg[-1] < 0.1, res.status
        return
    res = simulate_arm(sc, mode)
    assert res.converged, res.status
    assert res.feature_set == "invariant" and res.s.shape[1] == 3 * len(res.lines_target)
    assert res.rank == 6 and res.limits_hit["position"] == 0
    if mode == "exact":
        assert res.translation_error_m[-1] < 1e-5 and res.rotation_error_deg[-1] < 1e-3
    else:
        assert res.translation_error_m[-1] < 0.02 and res.rotation_error_deg[-1] < 1.0
    # the decoupled rotation: w = -lambda theta u(R_hat), R_hat the rotation fitted to the normals
    w0 = res.twist_commanded[0, 3:]
    assert np.linalg.norm(w0) > 0


@pytest.mark.parametrize("model", ["current", "mean", "estimated"])
def test_invariant_set_with_the_models_at_the_current_pose(model):
    res = simulate_arm(_arm("arm-eye-to-hand", features="invariant", interaction=model), "exact")
    assert res.converged, res.status
    assert res.translation_error_m[-1] < 1e-5 and res.rotation_error_deg[-1] < 1e-3
    if model == "estimated":
        assert np.abs(res.summary()["final_h_relative_error"]).max() < 0.05


@pytest.mark.slow
def test_invariant_set_converges_from_images():
    res = simulate_arm(_arm("arm-eye-to-hand", features="invariant"), "image")
    assert res.converged, res.status
    assert res.translation_error_m[-1] < 0.02 and res.rotation_error_deg[-1] < 1.0


# ------------------------------------------------------------------------------ eye-to-hand
def _groups(seed: int, groups: int):
    lines = _random_lines(np.random.default_rng(seed), K * groups, 0.5)
    return lines, lines.n.reshape(groups, K, 3), lines.u.reshape(groups, K, 3), lines.h.reshape(groups, K)


def _object_moved(lines_c, T_c_b: np.ndarray, tau: np.ndarray):
    """The lines after the object moved by exp(tau) in the base frame (tau: its spatial twist
    there): lines_c -> T_c_b exp(tau) T_b_c lines_c."""
    return lines_c.transformed(T_c_b @ se3_exp(tau) @ np.linalg.inv(T_c_b))


def test_eye_to_hand_invariant_rows_match_finite_differences():
    """d(n_i . n_j)/dt = -L_I cVb tau (eq. (21)'s form) when the object moves with tau in the base
    frame: central differences on 200 groups of 4 random lines (a third with n_z = 0)."""
    lines, n, u, h = _groups(21, 200)
    T_c_b = pose(so3_exp(np.array([0.3, -0.2, 0.5])), np.array([0.2, -0.1, 0.7]))
    Le = eye_to_hand_interaction_matrix(interaction_matrix_invariant(n, u, h), T_c_b)
    eps = 1e-6
    for j in range(6):
        d = np.zeros(6)
        d[j] = eps
        plus = invariant_features(_object_moved(lines, T_c_b, d).n.reshape(n.shape))
        minus = invariant_features(_object_moved(lines, T_c_b, -d).n.reshape(n.shape))
        fd = (plus - minus) / (2 * eps)
        scale = np.maximum(np.abs(Le[..., j]), 1.0)
        assert np.max(np.abs(fd - Le[..., j]) / scale) < 1e-6


@pytest.mark.parametrize("model", ["desired", "mean"])
def test_eye_to_hand_command_moves_the_object_as_the_camera_command_moves_the_camera(model):
    """The eye-to-hand command tau (the target's twist in the base frame) is the camera's task
    turned by -bVc: moving the object by it changes every normal as moving the camera by the
    eye-in-hand command does (finite differences: the difference is O(eps^2)); and -cVb tau is
    that camera twist."""
    rng = np.random.default_rng(8)
    T_c_b = pose(so3_exp(np.array([-0.4, 0.7, 0.1])), np.array([-0.3, 0.5, 0.9]))
    config = IBVSConfig(ConstantGain(0.5), InteractionModel(model))
    checked = 0
    for _ in range(40):
        lines_star = _random_lines(rng, K, 0.5)
        law_c = InvariantLaw(lines_star.n, lines_star.u, lines_star.h, lines_star.n, lines_star.u, None)
        law_b = InvariantLaw(lines_star.n, lines_star.u, lines_star.h, lines_star.n, lines_star.u, T_c_b)
        T_now = se3_exp(rng.normal(scale=0.15, size=6))  # the camera displaced from the goal
        lines_now = lines_star.transformed(np.linalg.inv(T_now))
        now = (lines_now.u, lines_now.n, lines_now.h) if model != "desired" else None
        cmd_c = law_c.command(lines_now.n, config, now)
        cmd_b = law_b.command(lines_now.n, config, now)
        np.testing.assert_allclose(-twist_transform(T_c_b) @ cmd_b.twist_vw, cmd_c.twist_vw, atol=1e-12)
        np.testing.assert_allclose(cmd_b.error, cmd_c.error, atol=0)
        eps = 1e-6
        by_object = _object_moved(lines_now, T_c_b, eps * cmd_b.twist_vw).n
        by_camera = _n_of_pose(lines_now, eps * cmd_c.twist_vw)
        step = np.abs(by_camera - lines_now.n).max()
        assert step > 1e-9  # the command moves the normals
        assert np.abs(by_object - by_camera).max() < 1e-3 * step
        checked += 1
    assert checked == 40


def test_invariant_law_refuses_planes_sharing_an_axis():
    """Degenerate: four lines whose interpretation planes all contain one axis (here Z) leave the
    pair products' translation rows rank-deficient: refused (the run's lines error)."""
    from catavs.errors import DegenerateConfigurationError
    from catavs.lines import PluckerLine

    a = np.radians([0.0, 40.0, 95.0, 150.0])
    P = np.stack([np.cos(a), np.sin(a), np.zeros(4)], axis=1)
    lines = PluckerLine.from_point_direction(P, np.tile([0.0, 0.0, 1.0], (4, 1)))  # vertical: planes hold Z
    with pytest.raises(DegenerateConfigurationError, match="rank < 3"):
        InvariantLaw(lines.n, lines.u, lines.h, lines.n, lines.u, None)
    # the same lines as the current model of a law taught on general ones: the step is refused
    good = _random_lines(np.random.default_rng(4), K, 0.5)
    law = InvariantLaw(good.n, good.u, good.h, good.n, good.u, None)
    with pytest.raises(DegenerateConfigurationError, match="current translation model has rank < 3"):
        law.command(lines.n, IBVSConfig(ConstantGain(0.5), InteractionModel.CURRENT), (lines.u, lines.n, lines.h))


# ------------------------------------------------------------------------------ hybrid
def test_hybrid_is_the_mean_model_while_no_line_is_past_90_degrees():
    mean = simulate_arm(_arm("arm-eye-in-hand", True, features="sphere", interaction="mean"), "exact")
    hybrid = simulate_arm(_arm("arm-eye-in-hand", True, features="sphere", interaction="hybrid"), "exact")
    k = len(mean.lines_target)
    cos = np.einsum("tki,ki->tk", hybrid.s.reshape(-1, k, 3), hybrid.s_star.reshape(k, 3))
    assert cos.min() >= 0  # no line past 90 degrees along the run
    assert hybrid.converged and mean.converged
    np.testing.assert_array_equal(hybrid.twist_commanded, mean.twist_commanded)


def test_hybrid_differs_from_mean_on_arm_eye_to_hand_and_converges():
    """arm-eye-to-hand starts with line 3 just past 90 degrees (n . n* = -0.04): its rows are the
    current model's there, so the first commands differ from the mean model's; both converge."""
    mean = simulate_arm(_arm("arm-eye-to-hand", features="sphere", interaction="mean"), "exact")
    hybrid = simulate_arm(_arm("arm-eye-to-hand", features="sphere", interaction="hybrid"), "exact")
    k = len(mean.lines_target)
    cos0 = np.sum(hybrid.s[0].reshape(k, 3) * hybrid.s_star.reshape(k, 3), axis=1)
    assert cos0[3] < 0 <= cos0[:3].min()
    assert np.abs(hybrid.twist_commanded[0] - mean.twist_commanded[0]).max() > 1e-3
    assert hybrid.converged and mean.converged, (hybrid.status, mean.status)
    assert hybrid.translation_error_m[-1] < 1e-5 and hybrid.rotation_error_deg[-1] < 1e-3


#: A start behind a line (camera beyond it as seen from the goal): a line's normal starts past 90
#: degrees from the goal's; found by a search over random displacements of arm-eye-in-hand.
BEHIND = {"translation_m": (0.141, -1.547, -0.465), "rotation_deg": (-44.0, -26.8, -46.0)}


@pytest.mark.slow  # two runs of 1500 steps (~25 s on the loaded 2-core machine)
def test_hybrid_converges_where_the_mean_model_does_not():
    mean = simulate_arm(_arm("arm-eye-in-hand", True, BEHIND, features="sphere", interaction="mean",
                             max_steps=1500), "exact")
    hybrid = simulate_arm(_arm("arm-eye-in-hand", True, BEHIND, features="sphere", interaction="hybrid",
                               max_steps=1500), "exact")
    k = len(mean.lines_target)
    cos0 = np.sum(hybrid.s[0].reshape(k, 3) * hybrid.s_star.reshape(k, 3), axis=1)
    assert cos0.min() < 0  # some line starts past 90 degrees
    assert not np.array_equal(hybrid.twist_commanded[0], mean.twist_commanded[0])
    assert hybrid.converged, hybrid.status
    assert hybrid.translation_error_m[-1] < 1e-5
    assert not mean.converged and mean.translation_error_m[-1] > 0.05


# ------------------------------------------------------------------------------ bad input
def test_hybrid_needs_the_sphere_set(tmp_path):
    root = Path(__file__).resolve().parent.parent
    data = yaml.safe_load((root / "catavs/scenarios/arm-eye-to-hand.yaml").read_text())
    data["control"] = {**(data.get("control") or {}), "features": "invariant", "interaction": "hybrid"}
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(data))
    with pytest.raises(ScenarioError, match="hybrid"):
        load_scenario(str(path))
    _assert_one_line_error(run("sim", str(path)), "hybrid")


# ------------------------------------------------------------------------------ distributed
@pytest.mark.slow
def test_distributed_invariant_equals_in_process(tmp_path):
    """arm-eye-to-hand with ``features: invariant`` through the services (camera, tracker,
    features, controller-arm, simulator, recorder), lock-step: the same run as
    ``catavs sim --features image``, step for step."""
    from catavs.recording.runs import result_from_recording
    from tests.distributed_runs import assert_same_run, run_services, scenario_file

    path = scenario_file(tmp_path, "arm-eye-to-hand", features="invariant", interaction="mean")
    run_, rec = run_services(tmp_path, path)
    assert run_.end is not None and run_.end.converged, run_.end
    ref = simulate_arm(load_scenario(str(path)), "image")
    assert ref.converged, ref.status
    assert_same_run(result_from_recording(rec), ref)
