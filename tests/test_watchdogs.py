"""The watchdogs, with a fake clock: the robot driver (simulator, real time) stops the robot when
commands stop or the controller's liveliness goes and resumes on fresh commands; it ignores
commands older than its timeout; restarted mid-run it puts the robot back where it was. The
controller holds (zero command) when lines are lost or features stop, and resumes; a restarted
controller reads its taught s* back."""

from __future__ import annotations

import time

import numpy as np
import pytest

from catavs.schemas import ArmCommandMessage, ControllerStatus, FeatureEstimate, Timestamp, View, Watchdog
from catavs.services.controller import ArmControllerService, ControllerParams, PioneerControllerService
from catavs.services.simulator import SimulatorParams, SimulatorService


@pytest.fixture
def clock(monkeypatch):
    now = [100.0]
    monkeypatch.setattr(time, "monotonic", lambda: now[0])
    return now


def _cmd(step: int, v: float = 0.01) -> ArmCommandMessage:
    return ArmCommandMessage(timestamp=Timestamp.from_ns(0), step=step, frame="camera", v_x=v, v_y=0.0, v_z=0.0,
                             w_x=0.0, w_y=0.0, w_z=0.0, gain=0.1, saturated=False, rank=6, condition_number=10.0)


def _of(out, cls):
    return [m for _, m in out if isinstance(m, cls)]


def _running_sim(**kw) -> SimulatorService:
    params = SimulatorParams(scenario="arm-eye-in-hand", mode="realtime", teach_frames=2, command_timeout_s=0.2,
                             watch=["controller-arm"], **kw)
    sim = SimulatorService(params)
    assert sim.tick_period_s == sim.dt
    views = [_of(sim.tick(), View)[0] for _ in range(3)]
    assert [v.phase for v in views] == ["teach", "teach", "run"]
    return sim


def test_driver_holds_the_last_command_then_stops_and_resumes(clock):
    sim = _running_sim()
    sim.handle("", _cmd(0))
    applied = _of(sim.tick(), ArmCommandMessage)
    assert len(applied) == 1 and applied[0].applied_v_x == pytest.approx(0.01)
    clock[0] += 0.1  # within the timeout: the last command is held
    out = sim.tick()
    assert _of(out, ArmCommandMessage)[0].applied_v_x == pytest.approx(0.01) and not _of(out, Watchdog)
    clock[0] += 0.15  # 250 ms since the last command: stopped, zero applied and reported, once
    before = sim.plant.T_camera_target()
    out = sim.tick()
    (wd,) = _of(out, Watchdog)
    assert wd.state == "stopped" and "no command for 250 ms" in wd.reason and wd.command_age_s == pytest.approx(0.25)
    (zero,) = _of(out, ArmCommandMessage)
    assert zero.v_x == 0.0 and zero.applied_v_x == 0.0
    np.testing.assert_array_equal(sim.plant.T_camera_target(), before)
    clock[0] += 0.04
    out = sim.tick()
    assert not _of(out, Watchdog) and _of(out, ArmCommandMessage)[0].applied_v_x == 0.0
    sim.handle("", _cmd(sim.step - 1, v=0.02))  # commands are back
    out = sim.tick()
    assert _of(out, Watchdog)[0].state == "running"
    assert _of(out, ArmCommandMessage)[0].applied_v_x == pytest.approx(0.02)
    assert not np.allclose(sim.plant.T_camera_target(), before)


def test_driver_stops_at_once_when_the_controller_goes(clock):
    sim = _running_sim()
    sim.handle("", _cmd(0))
    sim.tick()
    out = sim.on_liveliness("controller-arm", False)  # link down or controller killed: no waiting
    assert _of(out, Watchdog)[0].state == "stopped" and "controller-arm lost" in _of(out, Watchdog)[0].reason
    sim.handle("", _cmd(1))  # even a fresh command does not move it while the controller is gone
    out = sim.tick()
    assert _of(out, ArmCommandMessage)[0].applied_v_x == 0.0
    assert sim.on_liveliness("controller-arm", True) == []
    sim.handle("", _cmd(sim.step - 1))
    out = sim.tick()
    assert _of(out, Watchdog)[0].state == "running" and _of(out, ArmCommandMessage)[0].applied_v_x > 0


def test_driver_ignores_commands_older_than_its_timeout(clock):
    sim = _running_sim()
    for _ in range(10):
        sim.tick()
    assert sim.step == 10
    sim.handle("", _cmd(2))  # a frame 8 steps (320 ms) old: a backlog, not a command
    assert sim.stale_commands == 1 and sim.command is None
    assert not _of(sim.tick(), ArmCommandMessage)  # nothing had moved the robot: nothing to stop
    sim.handle("", _cmd(sim.step - 2))
    assert sim.stale_commands == 1 and sim.command is not None


def test_driver_restarted_mid_run_puts_the_robot_back(clock, tmp_path):
    state = tmp_path / "robot.json"
    sim = _running_sim(state_file=str(state))
    for _k in range(6):
        sim.handle("", _cmd(sim.step, v=0.05))
        sim.tick()
        clock[0] += 0.04
    T, step = sim.plant.T_world_camera(), sim.step
    again = SimulatorService(sim.params)  # a new process after kill -9
    assert again.step == step and again._tick_phase == "run"
    np.testing.assert_allclose(again.plant.T_world_camera(), T, atol=1e-12)
    (wd,) = _of(again.on_start(), Watchdog)  # it says so, and moves nothing until commands come
    assert wd.state == "stopped" and wd.reason.startswith(f"driver restarted at step {step}")
    assert not _of(again.tick(), ArmCommandMessage)
    again.handle("", _cmd(again.step - 1))
    assert _of(again.tick(), Watchdog)[0].state == "running"



def test_pioneer_driver_restarts_with_its_track(clock, tmp_path):
    from catavs.schemas import PioneerCommandMessage

    state = tmp_path / "robot.json"
    sim = SimulatorService(SimulatorParams(scenario="pioneer-para", mode="realtime", teach_frames=0,
                                           state_file=str(state)))
    sim.tick()
    for _ in range(5):
        sim.handle("", PioneerCommandMessage(timestamp=Timestamp.from_ns(0), step=sim.step, v=0.1, omega=0.01,
                                             y_hat=0.0, theta_hat=0.0, lateral_error=0.0, stage=2, status="follow"))
        sim.tick()
    sim.tick()  # a tick with no command: no state added to the track
    sim.tick()
    again = SimulatorService(sim.params)
    np.testing.assert_allclose(again.robot.state, sim.robot.state)
    assert len(again.states) == len(sim.states) and again.distance == pytest.approx(sim.distance)
    np.testing.assert_allclose(np.array(again.states), np.array(sim.states))
    with open(f"{state}.states", "a") as f:  # a line cut by kill -9 in the middle of a write
        f.write("[0.1, 0.2")
    assert len(SimulatorService(sim.params).states) == len(sim.states)


def _estimate(step: int, s, valid, phase="run") -> FeatureEstimate:
    s = np.asarray(s, float)
    return FeatureEstimate(timestamp=Timestamp.from_ns(step), step=step, phase=phase, s=s.reshape(-1).tolist(),
                           covariance=(), valid=list(valid))


def _controller(**kw):
    c = ArmControllerService(ControllerParams(scenario="arm-eye-in-hand", s_star="scenario", on_loss="hold",
                                              feature_timeout_s=0.2, **kw))
    return c, c.predicted_s_star().reshape(-1, 2)


def test_controller_holds_while_a_line_is_lost_then_resumes(clock, tmp_path):
    c, s_star = _controller()
    s = s_star + 0.05
    (st,) = _of(c.handle("", _estimate(0, s, [True] * 4)), ControllerStatus)
    assert st.mode == "servo"
    out = c.handle("", _estimate(1, s, [True, False, True, True]))
    (cmd,) = _of(out, ArmCommandMessage)
    assert (cmd.v_x, cmd.v_y, cmd.v_z, cmd.w_x, cmd.w_y, cmd.w_z) == (0.0,) * 6
    assert _of(out, ControllerStatus)[0].mode == "hold" and "line 1 lost" in _of(out, ControllerStatus)[0].status
    out = c.handle("", _estimate(2, s, [True] * 4))
    assert _of(out, ControllerStatus)[0].mode == "servo" and np.linalg.norm(
        [getattr(_of(out, ArmCommandMessage)[0], f) for f in ("v_x", "v_y", "v_z")]) > 0


def test_controller_stops_commanding_when_features_go_stale(clock, tmp_path):
    c, s_star = _controller()
    c.handle("", _estimate(0, s_star + 0.05, [True] * 4))
    clock[0] += 0.1
    assert c.tick() == []
    clock[0] += 0.15
    out = c.tick()
    assert _of(out, ArmCommandMessage)[0].v_x == 0.0
    (st,) = _of(out, ControllerStatus)
    assert st.mode == "hold" and "no features for 250 ms" in st.status
    assert c.tick() == []  # once
    out = c.handle("", _estimate(1, s_star + 0.05, [True] * 4))
    assert _of(out, ControllerStatus)[0].mode == "servo"


def test_controller_on_loss_stop_ends_the_run(clock):
    c = ArmControllerService(ControllerParams(scenario="arm-eye-in-hand", s_star="scenario"))
    s = c.predicted_s_star()
    out = c.handle("", _estimate(0, s, [False, True, True, True]))
    assert not _of(out, ArmCommandMessage) and _of(out, ControllerStatus)[0].mode == "stopped"
    assert _of(c.handle("", _estimate(1, s, [True] * 4)), ControllerStatus)[0].mode == "stopped"


def test_pioneer_controller_holds_while_the_line_is_lost(clock):
    from catavs.schemas import PioneerCommandMessage

    c = PioneerControllerService(ControllerParams(scenario="pioneer-para", s_star="scenario", on_loss="hold"))
    s = c.predicted_s_star()
    out = c.handle("", _estimate(0, s, [False]))
    (cmd,) = _of(out, PioneerCommandMessage)
    assert (cmd.v, cmd.omega) == (0.0, 0.0) and _of(out, ControllerStatus)[0].mode == "hold"
    assert _of(c.handle("", _estimate(1, s, [True])), ControllerStatus)[0].mode == "servo"


def test_a_restarted_controller_reads_its_taught_s_star_back(clock, tmp_path):
    path = tmp_path / "s_star.json"
    params = ControllerParams(scenario="arm-eye-in-hand", on_loss="hold", s_star_file=str(path))
    c = ArmControllerService(params)
    s_star = c.predicted_s_star()
    for k in range(3):
        c.handle("", _estimate(k, s_star + 0.001 * k, [True] * 4, phase="teach"))
    c.handle("", _estimate(0, s_star + 0.05, [True] * 4))
    assert path.is_file()
    again = ArmControllerService(params)  # after kill -9: no teach frames come again
    (st,) = _of(again.handle("", _estimate(7, s_star + 0.05, [True] * 4)), ControllerStatus)
    assert st.mode == "servo"
    np.testing.assert_allclose(again.s_star, c.s_star)
    fresh = ArmControllerService(ControllerParams(scenario="arm-eye-in-hand", on_loss="hold"))
    assert _of(fresh.handle("", _estimate(0, s_star, [True] * 4)), ControllerStatus)[0].mode == "stopped"


def test_hold_commands_stop_the_driver_at_once_and_are_not_a_sign_of_life(clock):
    sim = _running_sim()
    sim.handle("", _cmd(0))
    sim.tick()
    hold = _cmd(0, v=0.0).model_copy(update={"hold": True, "step": 0})  # older than the lag: still honoured
    for _ in range(8):
        sim.tick()
        clock[0] += 0.01
    out = sim.handle("", hold)
    assert _of(out, Watchdog)[0].state == "stopped" and "holds" in _of(out, Watchdog)[0].reason
    assert _of(sim.tick(), ArmCommandMessage)[0].applied_v_x == 0.0
    assert sim.stale_commands == 0
    sim.handle("", _cmd(sim.step - 1, v=0.03))
    out = sim.tick()
    assert _of(out, Watchdog)[0].state == "running" and _of(out, ArmCommandMessage)[0].applied_v_x > 0


def test_after_the_controller_comes_back_only_a_new_command_moves_the_robot(clock):
    sim = _running_sim()
    sim.handle("", _cmd(0))
    sim.tick()
    sim.on_liveliness("controller-arm", False)
    sim.on_liveliness("controller-arm", True)  # back within the timeout: the old command is not replayed
    out = sim.tick()
    assert not _of(out, Watchdog) and _of(out, ArmCommandMessage)[0].applied_v_x == 0.0


def test_a_real_time_pioneer_run_ends_when_it_covered_its_distance(clock):
    from catavs.schemas import PioneerCommandMessage, RunEnd

    sim = SimulatorService(SimulatorParams(scenario="pioneer-para", mode="realtime", teach_frames=0))
    sim.tick()
    end = []
    while not end and sim.step < sim.max_steps:
        sim.handle("", PioneerCommandMessage(timestamp=Timestamp.from_ns(0), step=sim.step, v=0.1, omega=0.0,
                                             y_hat=0.0, theta_hat=0.0, lateral_error=0.0, stage=2, status="follow"))
        end = _of(sim.tick(), RunEnd)
        clock[0] += 0.04
    assert end and end[0].status.startswith("covered") and end[0].steps < sim.max_steps


def test_a_damaged_state_file_is_a_one_line_error(tmp_path):
    from catavs.errors import CatavsError

    state = tmp_path / "robot.json"
    state.write_text('{"step": 3}')
    with pytest.raises(CatavsError, match="state file .* is damaged"):
        SimulatorService(SimulatorParams(scenario="arm-eye-in-hand", mode="realtime", state_file=str(state)))
