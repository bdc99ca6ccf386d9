"""Issue #14: the depth filter with ``control.pose_source: lines`` takes the motion the robot
executed from its joint states (forward kinematics of the scenario's UR10), not the command:
:func:`catavs.pipeline.arm.executed_twist_from_joints`, the controller's use of it (a missing
joint state holds the filter, counted), and controller-arm's wait for ``sim/state``."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml

from catavs.depth import executed_body_twist
from catavs.errors import ScenarioError
from catavs.pipeline.arm import (
    ArmController,
    ArmPlant,
    arm_task,
    camera_from_base,
    camera_scene_from_joints,
    executed_twist_from_joints,
    needs_joint_states,
)
from catavs.pipeline.streams import model_rng
from catavs.scenario import load_scenario, scenario_to_json
from catavs.schemas import ArmStateMessage, FeatureEstimate, Timestamp
from catavs.services.controller import ArmControllerService, ControllerParams
from catavs.sim.arm import body_jacobian, ur10

ROOT = Path(__file__).resolve().parent.parent


def _scenario(tmp_path: Path, base: str, robot: dict | None = None, **control):
    data = yaml.safe_load((ROOT / f"catavs/scenarios/{base}.yaml").read_text())
    data["name"] = f"{base}-joint-{'-'.join(str(v) for v in control.values())}"
    data["control"] = {**(data.get("control") or {}), **control}
    if robot is not None:
        data["robot"] = {**data["robot"], **robot}
    tmp_path.mkdir(parents=True, exist_ok=True)
    path = tmp_path / f"{data['name']}.yaml"
    path.write_text(yaml.safe_dump(data))
    return load_scenario(str(path))


@pytest.mark.parametrize("base", ["arm-eye-in-hand", "arm-eye-to-hand", "arm-eye-to-hand-miscalibrated"])
def test_joint_poses_and_twists_are_the_plants(tmp_path, base):
    """Forward kinematics gives the plant's T_c_o (1e-12) at the joints of 300 random steps of
    random twists (limits acting, and the zero twist: the small-angle branch of the log), and the
    twist from the joints of each step is the one differenced from the plant's poses."""
    task = arm_task(_scenario(tmp_path, base))
    plant = ArmPlant(task)
    rng = np.random.default_rng(14)
    dt = task.scenario.control.dt_s
    zero_steps = 0
    for i in range(300):
        q0, T0 = plant.joint_state(), plant.T_camera_target()
        np.testing.assert_allclose(camera_scene_from_joints(task, q0), T0, rtol=0, atol=1e-12)
        scale = 0.0 if i % 50 == 0 else 10.0 ** rng.uniform(-4, 0)  # up to the velocity limits
        plant.apply(scale * rng.normal(size=6) * np.array([0.1, 0.1, 0.1, 0.3, 0.3, 0.3]), dt)
        q1, T1 = plant.joint_state(), plant.T_camera_target()
        tw = executed_twist_from_joints(task, q0, q1, dt)
        np.testing.assert_allclose(tw, executed_body_twist(T0, T1, dt), rtol=0, atol=1e-9)
        if scale == 0.0:
            zero_steps += 1
            np.testing.assert_array_equal(q0, q1)
            np.testing.assert_allclose(tw, np.zeros(6), rtol=0, atol=1e-13)  # a few ulp of ~1 m, / dt
    assert zero_steps == 6


@pytest.mark.parametrize("base", ["arm-eye-in-hand", "arm-eye-to-hand"])
def test_the_joint_twist_is_to_first_order_the_jacobians(tmp_path, base):
    """Over a short step (1e-6 s) the twist from the joints is the instantaneous one: eye-in-hand
    the tool's body Jacobian times q_dot; eye-to-hand the controller's camera twist (-cVb tau, eq. (21))
    of the plant's applied twist J q_dot; 200 random joint configurations and velocities each,
    relative error below 1e-4 (the O(dt) term of a twist held in joint space)."""
    task = arm_task(_scenario(tmp_path, base))
    plant = ArmPlant(task)
    ctrl = ArmController(task, _s_star(task), camera_from_base(task), model_rng(0), "exact")
    rng = np.random.default_rng(3)
    q_start = plant.joint_state()
    spec = task.scenario.robot
    dt = 1e-6
    worst = 0.0
    for _ in range(200):
        q = q_start + rng.uniform(-0.3, 0.3, size=6)
        plant.robot._q = q.copy()  # a random configuration near the scenario's
        if task.eye_in_hand:
            qd = rng.normal(size=6) * 0.2
            expected = body_jacobian(ur10(), q, spec.tool_in_flange.matrix()) @ qd
            q1 = q + qd * dt
        else:
            rep = plant.apply(rng.normal(size=6) * np.array([0.02, 0.02, 0.02, 0.1, 0.1, 0.1]), dt)
            expected = ctrl.camera_twist(rep.twist_vw)
            q1 = plant.joint_state()
        got = executed_twist_from_joints(task, q, q1, dt)
        worst = max(worst, float(np.linalg.norm(got - expected) / np.linalg.norm(expected)))
    assert worst < 1e-4, worst


def test_joints_are_refused_for_a_free_flyer_and_when_malformed(tmp_path):
    """A free flyer has no joints (its filter keeps the commanded twist); a wrong shape or a NaN
    angle is a ScenarioError naming what was expected."""
    ff = arm_task(_scenario(tmp_path / "ff", "arm-eye-in-hand", robot={"kind": "free-flyer"}))
    with pytest.raises(ScenarioError, match="free-flyer has no joint states"):
        camera_scene_from_joints(ff, np.zeros(6))
    task = arm_task(_scenario(tmp_path / "ur", "arm-eye-in-hand"))
    with pytest.raises(ScenarioError, match="expected 6 finite angles"):
        camera_scene_from_joints(task, np.zeros(5))
    with pytest.raises(ScenarioError, match="expected 6 finite angles"):
        camera_scene_from_joints(task, np.array([0, 0, np.nan, 0, 0, 0.0]))


def test_which_runs_take_the_joint_states(tmp_path):
    """Only ``interaction: estimated`` with ``pose_source: lines`` on a UR10."""
    assert needs_joint_states(_scenario(tmp_path / "a", "arm-eye-to-hand", interaction="estimated",
                                        pose_source="lines"))
    assert not needs_joint_states(_scenario(tmp_path / "b", "arm-eye-to-hand", interaction="estimated"))
    assert not needs_joint_states(_scenario(tmp_path / "c", "arm-eye-to-hand", interaction="current",
                                            pose_source="lines"))
    assert not needs_joint_states(_scenario(tmp_path / "d", "arm-eye-in-hand", robot={"kind": "free-flyer"},
                                            interaction="estimated", pose_source="lines"))


def _s_star(task):
    lines = task.lines_o.transformed(task.T_c_o_star).canonical()
    return lines.n[:, :2] / lines.n[:, 2:]


def _features(task, T_c_o):
    lines = task.lines_o.transformed(T_c_o).canonical()
    return lines.n[:, :2] / lines.n[:, 2:]


def _run_controller(task, plant, ctrl, steps: int, drop: set[int] = frozenset()):
    """Exact features of the plant for ``steps`` steps, the joint motion of each step given except
    at the steps in ``drop``; returns h-hat per step."""
    dt, out, joints = task.scenario.control.dt_s, [], [plant.joint_state()]
    valid = np.ones(len(task.lines_o), bool)
    for i in range(steps):
        motion = (joints[i - 1], joints[i]) if i >= 1 and i not in drop else None
        r = ctrl.step(i, _features(task, plant.T_camera_target()), valid, None, motion)
        out.append(r.h_hat)
        plant.apply(r.command.twist_vw, dt)
        joints.append(plant.joint_state())
    return np.array(out)


def test_the_filter_learns_h_from_the_joints_and_holds_without_them(tmp_path):
    """Eye-to-hand, exact, h started 50 % off: with the joint states the filter (q = 0) moves h
    towards the truth over 60 steps; a step whose joint states are missing holds it (h unchanged,
    counted in ``joint_gaps``) and the next step updates again; without any joint states at all it
    never moves from the guess."""
    sc = _scenario(tmp_path, "arm-eye-to-hand", interaction="estimated", pose_source="lines")
    task = arm_task(sc)
    ctrl = ArmController(task, _s_star(task), camera_from_base(task), model_rng(0), "exact")
    assert ctrl.uses_joint_states
    h = _run_controller(task, ArmPlant(task), ctrl, 60, drop={20})
    assert ctrl.depth.q == 0.0 and ctrl.joint_gaps == 1
    np.testing.assert_array_equal(h[20], h[19])
    assert np.all(h[21] != h[20])
    h_true = task.lines_o.transformed(ArmPlant(task).T_camera_target()).h
    err0 = np.abs(h[0] / h_true - 1.0)
    np.testing.assert_allclose(err0, sc.control.h_guess_factor - 1.0, rtol=1e-6)
    # the run moved the target: compare with the truth where it is now
    plant2 = ArmPlant(task)
    ctrl2 = ArmController(task, _s_star(task), camera_from_base(task), model_rng(0), "exact")
    h2 = _run_controller(task, plant2, ctrl2, 60)
    h_now = task.lines_o.transformed(plant2.T_camera_target()).h
    assert np.all(np.abs(h2[-1] / h_now - 1.0) < 0.5 * err0), (h2[-1], h_now)
    ctrl3 = ArmController(task, _s_star(task), camera_from_base(task), model_rng(0), "exact")
    h3 = _run_controller(task, ArmPlant(task), ctrl3, 10, drop=set(range(10)))
    assert ctrl3.joint_gaps == 9
    np.testing.assert_array_equal(h3[-1], h3[0])


# --- controller-arm: features wait for the joint states of the step before ---------------------------
def _service(tmp_path, sc):
    path = tmp_path / "sc.json"
    path.write_text(scenario_to_json(sc))
    return ArmControllerService(ControllerParams(scenario=str(path)))


def _fe(i, s, phase="run"):
    return FeatureEstimate(timestamp=Timestamp.from_ns(i), step=i, phase=phase, s=np.asarray(s).reshape(-1).tolist(),
                           valid=[True] * (np.asarray(s).size // 2))


def _state(i, q0, q1, dt):
    return ArmStateMessage(timestamp=Timestamp.from_ns(i), step=i, joint_positions=np.asarray(q0).tolist(),
                           joint_velocities=((np.asarray(q1) - q0) / dt).tolist(), translation_error_m=0.0,
                           rotation_error_deg=0.0)


def _commands(out):
    return [o for _, o in out if hasattr(o, "twist_vw")]


def test_controller_service_waits_for_the_joint_state_and_counts_those_that_never_came(tmp_path):
    """Features of step i wait for ``sim/state`` of step i - 1 (step 0 waits for none) and go on,
    in step order, when it comes; a state that never came drops the features waiting for it
    (``features_without_state``), the controller keeps running; a malformed state is refused."""
    sc = _scenario(tmp_path, "arm-eye-to-hand", interaction="estimated", pose_source="lines")
    task = arm_task(sc)
    c = _service(tmp_path, sc)
    assert c.needs_joints and not c.needs_view
    plant, dt = ArmPlant(task), sc.control.dt_s
    c.handle("", _fe(0, _s_star(task), "teach"))
    q = [plant.joint_state()]
    s = [_features(task, plant.T_camera_target())]
    (cmd0,) = _commands(c.handle("", _fe(0, s[0])))  # step 0: no state needed
    plant.apply(cmd0.twist_vw(), dt)
    q.append(plant.joint_state())
    s.append(_features(task, plant.T_camera_target()))
    assert c.handle("", _fe(1, s[1])) == []  # waits for the state of step 0
    assert 1 in c.waiting
    (cmd1,) = _commands(c.handle(c.keys.state, _state(0, q[0], q[1], dt)))  # released
    assert c.waiting == {}
    # the in-process controller given the same features and joint motion commands the same
    ref = ArmController(task, _s_star(task), camera_from_base(task), model_rng(0), "image")
    valid = np.ones(len(task.lines_o), bool)
    ref.step(0, s[0], valid)
    np.testing.assert_allclose(cmd1.twist_vw(), ref.step(1, s[1], valid, None, (q[0], q[1])).command.twist_vw,
                               rtol=0, atol=1e-12)
    # step 2's features arrive, the state of step 1 is lost; the state of step 2 shows it never came
    assert c.handle("", _fe(2, s[1])) == []
    assert c.handle(c.keys.state, _state(2, q[1], q[1], dt)) == []
    assert c.features_without_state == 1 and c.waiting == {}
    assert c.figures()["features_without_state"] == 1.0
    assert len(_commands(c.handle("", _fe(3, s[1])))) == 1  # step 3 has the state of step 2: runs
    with pytest.raises(ValueError, match="expected 6 finite joint positions"):
        c.handle(c.keys.state, ArmStateMessage(timestamp=Timestamp.from_ns(4), step=4, joint_positions=[0.0] * 5,
                                     joint_velocities=[0.0] * 5, translation_error_m=0.0, rotation_error_deg=0.0))


def test_features_waiting_for_a_state_that_never_comes_stay_bounded_and_counted(tmp_path):
    """A driver that publishes no sim/state: the features wait, but never more than VIEWS_KEPT
    steps of them; the older ones are dropped and counted, not kept for ever."""
    from catavs.services.controller import VIEWS_KEPT

    sc = _scenario(tmp_path, "arm-eye-to-hand", interaction="estimated", pose_source="lines")
    task = arm_task(sc)
    c = _service(tmp_path, sc)
    c.handle("", _fe(0, _s_star(task), "teach"))
    plant = ArmPlant(task)
    s = _features(task, plant.T_camera_target())
    assert len(_commands(c.handle("", _fe(0, s)))) == 1
    n = VIEWS_KEPT + 30
    for i in range(1, n + 1):
        assert c.handle("", _fe(i, s)) == []
    assert len(c.waiting) == VIEWS_KEPT + 1 and min(c.waiting) == n - VIEWS_KEPT
    assert c.features_without_state == n - VIEWS_KEPT - 1
    assert c.figures()["features_without_state"] == float(n - VIEWS_KEPT - 1)
