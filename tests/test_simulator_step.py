"""The lock-step simulator's answer to a controller status (session s22sim): the next View first,
then the true pose, the executed command and the state, made only once the View has been taken
(the runtime puts each output as it iterates); the numbers those carry are the step's (the state's
pose error and joints from before the step). And the arm's frames, computed once per joint
configuration, are the numbers the functions give, also after q is changed in place."""

from __future__ import annotations

import numpy as np

from catavs.schemas import ArmCommandMessage, ArmStateMessage, PoseInFrame, View
from catavs.schemas.sim import pose_from_matrix
from catavs.sim.arm import body_jacobian, forward_kinematics, spatial_jacobian
from services.simulator import SimulatorParams, SimulatorService
from tests.test_forged_messages import _status
from tests.test_watchdogs import _cmd


def test_the_view_leaves_before_the_step_report_is_made_and_the_report_is_the_step_s(monkeypatch):
    sim = SimulatorService(SimulatorParams(scenario="arm-eye-in-hand", teach_frames=0))
    (view0,) = [m for _, m in sim.on_start() if isinstance(m, View)]
    assert (view0.phase, view0.step) == ("run", 0)
    te0, re0 = sim.plant.pose_error()
    q0 = sim.plant.joint_state()
    calls = []
    pose_error = sim.plant.pose_error
    monkeypatch.setattr(sim.plant, "pose_error", lambda *a: calls.append(a) or pose_error(*a))
    assert sim.handle("", _cmd(0, v=0.02)) == []
    out = iter(sim.handle("", _status(0)))
    key, view = next(out)
    assert key == sim.keys.view and isinstance(view, View) and view.step == 1
    assert view.T_camera_scene == pose_from_matrix(sim.plant.T_camera_scene())  # the pose after the step
    assert calls == []  # nothing of the report made yet
    rest = list(out)
    assert [k for k, _ in rest] == [sim.keys.pose, sim.keys.command, sim.keys.state]
    pose, executed, state = (m for _, m in rest)
    assert isinstance(pose, PoseInFrame) and pose.pose == pose_from_matrix(sim.plant.T_world_moving())
    assert isinstance(executed, ArmCommandMessage) and executed.step == 0 and executed.applied_v_x is not None
    assert isinstance(state, ArmStateMessage) and len(calls) == 1
    assert (state.translation_error_m, state.rotation_error_deg) == (te0, re0)  # before the step
    assert state.joint_positions == tuple(q0.tolist())
    assert np.any(sim.plant.joint_state() != q0)  # the robot moved
    # a resent View is the one waited on (the pending View is set before the iteration)
    assert sim._pending[0][0][1] is view


def test_the_arm_frames_computed_once_per_configuration_are_the_functions_numbers():
    sim = SimulatorService(SimulatorParams(scenario="arm-eye-in-hand"))
    robot = sim.plant.robot
    for change in (lambda q: q.__setitem__(0, q[0] + 0.1), lambda q: q.__setitem__(4, q[4] - 0.2)):
        robot.tool_pose_world(), robot.jacobian()  # cached at this q
        change(robot._q)  # in place: the cache must see it
        q, T_ft = robot._q, robot.T_flange_tool
        assert np.array_equal(robot.tool_pose_world(), robot.T_world_base @ forward_kinematics(robot.arm, q) @ T_ft)
        assert np.array_equal(robot.jacobian("tool"), body_jacobian(robot.arm, q, T_ft))
        assert np.array_equal(robot.jacobian("base"), spatial_jacobian(robot.arm, q, T_ft))
    T = robot.tool_pose_world()
    T[0, 3] += 1.0  # a caller's copy: the robot's pose is not changed by it
    assert not np.array_equal(robot.tool_pose_world(), T)
