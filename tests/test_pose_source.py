"""``control.pose_source: lines``: the models at the current pose (current, mean, estimated) and
the sphere set's first orientation take the pose of the lines from the measured normals
(:mod:`catavs.pose_lines`) instead of the simulator: the same in ``catavs sim`` and in
controller-arm (which then needs no ``sim/view``: a real robot), and a real-robot deployment whose
model needs a pose from ``view`` is refused at check time."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from catavs.errors import ScenarioError
from catavs.pipeline.arm import ArmController, arm_task, camera_from_base
from catavs.pipeline.streams import model_rng
from catavs.runner import simulate
from catavs.scenario import load_scenario, scenario_to_json
from catavs.schemas import ArmStateMessage, FeatureEstimate, Timestamp, View
from catavs.services.controller import ArmControllerService, ControllerParams
from tests.distributed_runs import assert_same_run, run_services, scenario_file


def test_pose_source_defaults_to_view_and_refuses_other_values(tmp_path):
    assert load_scenario("arm-eye-in-hand").control.pose_source == "view"
    with pytest.raises(ScenarioError, match="pose_source"):
        load_scenario(str(scenario_file(tmp_path, "arm-eye-in-hand", pose_source="odometry")))


def _controller(tmp_path, base, **control):
    sc = load_scenario(str(scenario_file(tmp_path, base, **control)))
    task = arm_task(sc)
    lines_star = task.lines_o.transformed(task.T_c_o_star)
    sphere = sc.control.features == "sphere"
    s_star = lines_star.n if sphere else (lines_star.canonical().n[:, :2] / lines_star.canonical().n[:, 2:])
    return task, ArmController(task, s_star, camera_from_base(task), model_rng(0), "exact")


@pytest.mark.parametrize("base,features,interaction", [("arm-eye-in-hand", "paper", "current"),
                                                       ("arm-eye-to-hand", "sphere", "mean"),
                                                       ("arm-eye-to-hand", "sphere", "desired"),
                                                       ("arm-eye-to-hand", "paper", "estimated")])
def test_the_controller_with_lines_ignores_the_given_pose_and_commands_as_with_the_true_one(
        tmp_path, base, features, interaction):
    """Exact normals at the initial pose (the sphere set's of the opposite sign: oriented from the
    pose): the controller with ``pose_source: lines`` (given no pose, or a wrong one) gives the
    command of the controller given the true pose, to 1e-9."""
    task, ref = _controller(tmp_path / "v", base, features=features, interaction=interaction)
    _, est = _controller(tmp_path / "l", base, features=features, interaction=interaction, pose_source="lines")
    _, est2 = _controller(tmp_path / "l2", base, features=features, interaction=interaction, pose_source="lines")
    T0 = np.linalg.inv(task.T_w_c0) @ task.T_w_o0
    lines0 = task.lines_o.transformed(T0)
    s0 = -lines0.n if features == "sphere" else lines0.canonical().n[:, :2] / lines0.canonical().n[:, 2:]
    valid = np.ones(len(lines0), bool)
    a = ref.step(0, s0, valid, T0)
    b = est.step(0, s0, valid, None)
    c = est2.step(0, s0, valid, np.eye(4))  # a wrong pose, ignored
    np.testing.assert_allclose(b.command.twist_vw, a.command.twist_vw, rtol=0, atol=1e-9)
    np.testing.assert_allclose(c.command.twist_vw, a.command.twist_vw, rtol=0, atol=1e-9)
    np.testing.assert_allclose(est.pose_tracker.last.T_c_o, T0, rtol=0, atol=1e-9)
    if interaction != "desired":  # the sphere set's first orientation only, with desired
        with pytest.raises(ScenarioError, match="needs the current pose"):  # pose_source view: the pose is required
            ref.step(1, s0, valid, None)


def test_the_controller_stops_when_the_lines_give_no_pose(tmp_path):
    """Normals that no pose fits: the run stops with the reason (no command)."""
    _, est = _controller(tmp_path, "arm-eye-in-hand", interaction="current", pose_source="lines")
    rng = np.random.default_rng(0)
    s = rng.normal(size=(4, 2)) * 3.0
    r = est.step(0, s, np.ones(4, bool), None)
    assert r.command is None and not r.converged
    assert r.status.startswith("step 0: no pose from the lines: pose from lines: no start of 64 fits"), r.status


# --- runs: converged in every mode, the same as with the simulator's pose ---------------------------
CASES = [("arm-eye-in-hand", "sphere", "mean"), ("arm-eye-in-hand", "paper", "estimated"),
         ("arm-eye-in-hand", "sphere", "estimated"), ("arm-eye-to-hand", "sphere", "mean"),
         ("arm-eye-to-hand", "paper", "estimated"), ("arm-eye-to-hand", "sphere", "estimated")]


#: Every case within 2x of the view run since the depth filter takes the executed motion from the
#: joint states (issue #14, s21joint: arm-eye-to-hand paper / estimated sampled 0.365 mm against
#: 0.347 mm, was 1.87 mm with the commanded twist).
RUN_CASES = [(*c, m) for c in CASES for m in ("exact", "sampled")]


@pytest.mark.slow
@pytest.mark.parametrize("base,features,interaction,mode", RUN_CASES)
def test_runs_with_the_pose_from_lines_converge_like_with_the_view(tmp_path, base, features, interaction, mode):
    """Every arm scenario, sphere + mean and estimated (paper and sphere), exact and sampled: the
    run with ``pose_source: lines`` converges; exact, it is the run with the simulator's pose (the
    estimate is exact to 1e-9: same iterations, errors within 1e-9 m / deg of each other), with
    ``estimated`` too (its depth filter takes the executed motion from the joint states with
    ``lines``, from the simulator's poses with ``view``); sampled, its final errors within 2x of
    the view run's (plus the mode's noise floor 1 mm / 0.1 deg)."""
    control = {"features": features, "interaction": interaction}
    ref = simulate(load_scenario(str(scenario_file(tmp_path / "v", base, **control))), mode).summary()
    got = simulate(load_scenario(str(scenario_file(tmp_path / "l", base, **control, pose_source="lines"))),
                   mode).summary()
    assert ref["converged"] and got["converged"], (ref["status"], got["status"])
    te, re = got["final_translation_error_m"], got["final_rotation_error_deg"]
    if mode == "exact":
        assert got["iterations"] == ref["iterations"]
        assert abs(te - ref["final_translation_error_m"]) < 1e-9 and abs(re - ref["final_rotation_error_deg"]) < 1e-9
    else:
        assert te < 2 * ref["final_translation_error_m"] + 1e-3 and re < 2 * ref["final_rotation_error_deg"] + 0.1


def test_catavs_sim_runs_sphere_mean_with_the_pose_from_lines(tmp_path):
    """The command line: ``catavs sim`` with ``pose_source: lines`` (exact) converges."""
    path = scenario_file(tmp_path, "arm-eye-in-hand", features="sphere", interaction="mean", pose_source="lines")
    r = subprocess.run([sys.executable, "-m", "catavs.cli", "sim", str(path), "--features", "exact", "--json"],
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    summary = json.loads(r.stdout)
    assert summary["converged"] and summary["final_translation_error_m"] < 1e-5, summary


# --- controller-arm: no sim/view, the in-process controller's commands ------------------------------
@pytest.mark.parametrize("base,control", [("arm-eye-to-hand", {"features": "sphere", "interaction": "estimated"}),
                                          ("arm-eye-in-hand", {"interaction": "mean"})])
def test_controller_service_with_lines_needs_no_view_and_steps_like_in_process(tmp_path, base, control):
    """controller-arm with ``pose_source: lines`` subscribes to no ``sim/view``; fed the in-process
    sampled run's features alone (and, with ``estimated``, the joint states of each step, as the
    simulator's ``sim/state`` carries them) it gives that run's commands (1e-9)."""
    path = scenario_file(tmp_path, base, **control, pose_source="lines")
    sc = load_scenario(str(path))
    res = simulate(sc, "sampled")
    assert res.converged, res.status
    spath = tmp_path / "sc.json"
    spath.write_text(scenario_to_json(sc))
    c = ArmControllerService(ControllerParams(scenario=str(spath)))
    assert all(t is not View for _, t in c.inputs) and not c.needs_view
    k = len(c.task.lines_o)
    sphere = control.get("features") == "sphere"

    def message(i, s, phase):
        if sphere:
            return FeatureEstimate(timestamp=Timestamp.from_ns(i), step=i, phase=phase, s=[0.0] * 2 * k,
                                   valid=[False] * k, n=np.asarray(s, float).tolist(), n_valid=[True] * k)
        return FeatureEstimate(timestamp=Timestamp.from_ns(i), step=i, phase=phase, s=np.asarray(s).tolist(),
                               valid=[True] * k)

    assert c.needs_joints == (control["interaction"] == "estimated")
    assert any(t is ArmStateMessage for _, t in c.inputs) == c.needs_joints
    dt = sc.control.dt_s
    c.handle("", message(0, res.s_star, "teach"))
    twists = []
    for i, s in enumerate(res.s):
        out = [o for _, o in c.handle("", message(i, -s if sphere else s, "run"))]
        twists.append([o for o in out if hasattr(o, "twist_vw")][0].twist_vw())
        if c.needs_joints:  # the simulator's state of step i: the joints before it, their velocities over it
            q0, q1 = res.joints_rad[i], res.joints_rad[i + 1]
            state = ArmStateMessage(timestamp=Timestamp.from_ns(i), step=i, joint_positions=q0.tolist(),
                                    joint_velocities=((q1 - q0) / dt).tolist(), translation_error_m=0.0,
                                    rotation_error_deg=0.0)
            assert c.handle(c.keys.state, state) == []
    np.testing.assert_allclose(twists, res.twist_commanded, rtol=0, atol=1e-9)
    fig = c.figures()  # catavs status: the pose estimate's misfit and searches (one: the first estimate)
    assert fig["pose_searches"] == 1.0 and 0 < fig["pose_rms_rad"] < 0.02, fig


# --- deployments on a real robot --------------------------------------------------------------------
def _ros2_problems(tmp_path: Path, scenario: str) -> list[str]:
    import catavs.deploy
    from catavs.deploy.certs import make_certs
    from catavs.deploy.manifest import check_manifest, load_manifest
    from catavs.deploy.users import make_users
    from catavs.services import REGISTRY

    example = Path(catavs.deploy.__file__).parent / "examples" / "arm-ros2-robot.yaml"
    m = yaml.safe_load(example.read_text(encoding="utf-8"))
    m["params"]["scenario"] = scenario
    tmp_path.mkdir(parents=True, exist_ok=True)
    path = tmp_path / "manifest.yaml"
    path.write_text(yaml.safe_dump(m), encoding="utf-8")
    mf, base = load_manifest(path)
    make_certs(base / mf.link.certs, {h: s.address for h, s in mf.hosts.items()})
    make_users(base / mf.link.certs, mf)
    return check_manifest(mf, base, REGISTRY)


@pytest.mark.parametrize("control,refused", [
    ({"interaction": "mean"}, "control interaction mean needs the current pose"),
    ({"features": "sphere"}, "control features sphere needs the current pose"),
    ({"features": "invariant"}, "control features invariant needs the current pose"),
    ({"features": "sphere", "interaction": "hybrid"}, "control interaction hybrid and features sphere"),
    ({"features": "invariant", "pose_source": "lines"}, None),
    ({"features": "sphere", "interaction": "estimated"}, "control interaction estimated and features sphere"),
    ({"interaction": "current", "pose_source": "lines"}, None),
    ({"features": "sphere", "interaction": "estimated", "pose_source": "lines"}, None),
    ({"interaction": "desired"}, None),
])
def test_a_real_robot_deployment_needs_the_pose_from_lines(tmp_path, control, refused):
    """``catavs deploy check`` of a ROS 2 robot: a model needing the current pose with
    ``pose_source: view`` is one problem (a sentence naming the fix); with ``lines`` it checks."""
    scenario = scenario_file(tmp_path / "sc", "arm-eye-in-hand", **control)
    problems = _ros2_problems(tmp_path / "m", str(scenario))
    if refused is None:
        assert problems == []
    else:
        (p,) = problems
        assert refused in p and p.endswith("set control.pose_source: lines") and "\n" not in p


def test_scenarios_without_a_pose_source_need_none():
    """The Pioneer's control has no pose source (its law needs no pose); an arm with the paper's
    defaults needs none either."""
    from catavs.deploy.manifest import pose_source_problems

    assert pose_source_problems(load_scenario("pioneer-experiment")) == []
    assert pose_source_problems(load_scenario("arm-eye-to-hand")) == []


def test_deploy_check_refuses_it_on_one_line(tmp_path):
    """The command line: exit 2, one line naming the fix, no traceback."""
    import catavs.deploy

    scenario = scenario_file(tmp_path / "sc", "arm-eye-in-hand", interaction="mean")
    m = yaml.safe_load((Path(catavs.deploy.__file__).parent / "examples" / "arm-ros2-robot.yaml").read_text())
    m["params"]["scenario"] = str(scenario)
    path = tmp_path / "manifest.yaml"
    path.write_text(yaml.safe_dump(m))
    assert subprocess.run([sys.executable, "-m", "catavs.cli", "certs", "make", str(path)],
                          capture_output=True, text=True, timeout=120).returncode == 0
    r = subprocess.run([sys.executable, "-m", "catavs.cli", "deploy", "check", str(path)],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr
    assert "set control.pose_source: lines" in r.stderr


# --- distributed: the lock-step run through the services equals the in-process one -----------------
@pytest.mark.slow
def test_distributed_run_with_the_pose_from_lines_equals_in_process(tmp_path):
    """arm-eye-to-hand, ``features: sphere``, ``interaction: estimated``, ``pose_source: lines``
    through the services (camera, tracker, features, controller-arm, simulator, recorder):
    controller-arm takes no sim/view, and the run is ``catavs sim --features image``'s, step for
    step (1e-9), the depth estimates included."""
    from catavs.depth import depth_topic
    from catavs.recording.runs import result_from_recording
    from catavs.recording.typed import recorded_messages

    path = scenario_file(tmp_path, "arm-eye-to-hand", features="sphere", interaction="estimated",
                          pose_source="lines")
    run, rec = run_services(tmp_path, path)
    assert run.end is not None and run.end.converged, run.end
    ref = simulate(load_scenario(str(path)), "image")
    assert ref.converged, ref.status
    assert_same_run(result_from_recording(rec), ref)
    depth = {m.step: m for topic, _, m in recorded_messages(rec) if topic == depth_topic("arm")}
    assert sorted(depth) == list(range(ref.t_s.size))
    np.testing.assert_allclose([depth[i].h_hat_m for i in sorted(depth)], ref.h_hat, rtol=0, atol=1e-9)
    assert all(depth[i].h_true_m == () for i in depth)  # no view: the controller knows no true h
