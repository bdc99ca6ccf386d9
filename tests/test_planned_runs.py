"""``control.interaction: planned`` in closed loop (``catavs sim``: catavs.pipeline.arm +
catavs.pipeline.planned; ``controller-arm``): the built-in arm scenarios converge with it in
every measurement mode, the plan is the study's, the services give the in-process commands, the
deploy check asks for the pose from the lines, the scenario refuses it with the invariant set."""

from __future__ import annotations

import numpy as np
import pytest

from catavs import planning
from catavs.deploy.manifest import pose_source_problems
from catavs.errors import ScenarioError
from catavs.runner import simulate
from catavs.scenario import load_scenario, scenario_to_json
from catavs.schemas import FeatureEstimate, Timestamp, View
from catavs.services.controller import ArmControllerService, ControllerParams
from tests.distributed_runs import assert_same_run, run_services, scenario_file
from tests.test_cli import _assert_one_line_error, run

ARMS = ["arm-eye-in-hand", "arm-eye-to-hand", "arm-eye-to-hand-miscalibrated"]



def _planned(base: str, features: str, **control):
    sc = load_scenario(base)
    return sc.model_copy(update={"control": sc.control.model_copy(
        update={"interaction": "planned", "features": features, **control})})


@pytest.mark.parametrize("features", ["sphere", "paper"])
@pytest.mark.parametrize("base", ARMS)
@pytest.mark.parametrize("mode", ["exact", "sampled"])
def test_built_in_arm_scenarios_converge_with_the_planned_reference(base, features, mode):
    sc = _planned(base, features)
    res = simulate(sc, mode)
    assert res.converged, res.status
    assert res.limits_hit["position"] == 0
    if mode == "exact":
        assert res.translation_error_m[-1] < 1e-5 and res.rotation_error_deg[-1] < 1e-3
    else:  # the sampled tolerance is loose (the run stops 10 steps after meeting it, past the path's
        # end): measured, planned ends 1-4.3 cm / 0.2-2.1 deg off; desired and mean, where they
        # converge, 0.5-2.1 cm / 0.2-1.2 deg (docs/features.md)
        assert res.translation_error_m[-1] < 0.05 and res.rotation_error_deg[-1] < 2.5
    # converged only past the path's end: the duration of the study's plan from the initial pose
    T0 = res.T_world_camera[0] if base == "arm-eye-in-hand" else None
    if T0 is not None:  # eye-in-hand: the world is the desired camera frame
        D = planning.plan_duration_s(T0[None], sc.control.max_linear_mps, sc.control.max_angular_radps)[0]
        assert res.t_s[-1] >= D > 1.0


@pytest.mark.parametrize("features", ["sphere", "paper"])
def test_the_reference_starts_at_the_first_measurement_and_the_feedforward_moves_the_camera(features):
    """Exact features through a wrong calibration and wrong line directions: the first error (to
    the reference) is 0 to rounding, the first command is the planned twist's (nonzero: the
    quintic law starts at rest, so after a few steps), and with the desired model the first error
    is large."""
    from catavs.measurement import FeatureMode
    from catavs.pipeline.arm import ArmController, arm_task
    from catavs.pipeline.streams import model_rng
    from catavs.runner.arm import ArmLoop

    sc = _planned("arm-eye-to-hand-miscalibrated", features, max_steps=20)

    loop = ArmLoop(sc, FeatureMode.EXACT, 0)
    res = simulate(sc, "exact")
    ctrl = ArmController(arm_task(sc), res.s_star, loop.plant.T_c_b, model_rng(0), "exact")
    T_c_o = loop.plant.T_camera_target()
    k = len(loop.lines_scene)
    s0 = res.s[0].reshape(k, -1)
    out = ctrl.step(0, s0, np.ones(k, bool), T_c_o)
    assert np.linalg.norm(out.command.error) < 1e-12
    assert ctrl.planned.duration_s > 1.0 and not ctrl.planned.past_end(0)
    assert np.linalg.norm(res.twist_commanded[10]) > 1e-3
    desired = simulate(_planned("arm-eye-to-hand-miscalibrated", features, max_steps=20, interaction="desired"),
                       "exact")
    assert np.linalg.norm(desired.s[0] - desired.s_star) > 0.1


@pytest.mark.slow
@pytest.mark.parametrize("base,features", [("arm-eye-in-hand", "sphere"), ("arm-eye-to-hand", "paper")])
def test_planned_converges_from_images(base, features):
    res = simulate(_planned(base, features), "image")
    assert res.converged, res.status
    assert res.translation_error_m[-1] < 0.05 and res.rotation_error_deg[-1] < 1.0


def test_planned_is_refused_with_the_invariant_set_on_one_line(tmp_path):
    path = scenario_file(tmp_path, "arm-eye-in-hand", features="invariant", interaction="planned")
    with pytest.raises(ScenarioError, match="planned"):
        load_scenario(str(path))
    _assert_one_line_error(run("sim", str(path)), "planned")


def test_deploy_check_treats_planned_like_the_models_that_need_a_pose(tmp_path):
    """A real robot gives no sim/view: planned (its plan starts from the pose of the lines at the
    first step) needs ``pose_source: lines`` like the current/mean/hybrid/estimated models."""
    sc = load_scenario(str(scenario_file(tmp_path / "a", "arm-eye-in-hand", interaction="planned")))
    (p,) = pose_source_problems(sc)
    assert "control interaction planned needs the current pose" in p and p.endswith("set control.pose_source: lines")
    sc = load_scenario(str(scenario_file(tmp_path / "b", "arm-eye-in-hand", interaction="planned",
                                          features="sphere", pose_source="lines")))
    assert pose_source_problems(sc) == []


@pytest.mark.parametrize("base,features,pose_source", [("arm-eye-in-hand", "sphere", "view"),
                                                       ("arm-eye-to-hand", "paper", "view"),
                                                       ("arm-eye-in-hand", "sphere", "lines")])
def test_controller_service_steps_like_in_process(tmp_path, base, features, pose_source):
    """controller-arm with ``interaction: planned`` fed the in-process sampled run's features (and
    its views, with ``pose_source: view``) gives that run's commands to 1e-9: the plan made at the
    first run step, the feedforward per step."""
    from catavs.schemas.sim import pose_from_matrix

    path = scenario_file(tmp_path, base, features=features, interaction="planned", pose_source=pose_source)
    sc = load_scenario(str(path))
    res = simulate(sc, "sampled")
    assert res.converged, res.status
    spath = tmp_path / "sc.json"
    spath.write_text(scenario_to_json(sc))
    c = ArmControllerService(ControllerParams(scenario=str(spath)))
    assert c.needs_view == (pose_source == "view")
    k = len(c.task.lines_o)
    sphere = features == "sphere"

    def message(i, s, phase):
        if sphere:
            return FeatureEstimate(timestamp=Timestamp.from_ns(i), step=i, phase=phase, s=[0.0] * 2 * k,
                                   valid=[False] * k, n=np.asarray(s, float).tolist(), n_valid=[True] * k)
        return FeatureEstimate(timestamp=Timestamp.from_ns(i), step=i, phase=phase, s=np.asarray(s).tolist(),
                               valid=[True] * k)

    def view(i):  # the pose of the target in the camera at step i, from the in-process run
        T_c_w = np.linalg.inv(res.T_world_camera[i])
        return View(timestamp=Timestamp.from_ns(i), step=i, phase="run",
                    T_camera_scene=pose_from_matrix(T_c_w @ res.T_world_target[i]))

    c.handle("", message(0, res.s_star, "teach"))
    twists = []
    for i, s in enumerate(res.s):
        if pose_source == "view":
            c.handle("", view(i))
        out = [o for _, o in c.handle("", message(i, -s if sphere else s, "run"))]
        twists.append([o for o in out if hasattr(o, "twist_vw")][0].twist_vw())
    np.testing.assert_allclose(twists, res.twist_commanded, rtol=0, atol=1e-9)


@pytest.mark.slow
def test_distributed_planned_run_equals_in_process(tmp_path):
    """arm-eye-in-hand, ``features: sphere``, ``interaction: planned`` through the services
    (camera, tracker, features, controller-arm, simulator, recorder, lock-step): the run is
    ``catavs sim --features image``'s, step for step (1e-9)."""
    from catavs.recording.runs import result_from_recording

    path = scenario_file(tmp_path, "arm-eye-in-hand", features="sphere", interaction="planned")
    run_, rec = run_services(tmp_path, path)
    assert run_.end is not None and run_.end.converged, run_.end
    ref = simulate(load_scenario(str(path)), "image")
    assert ref.converged, ref.status
    assert_same_run(result_from_recording(rec), ref)
