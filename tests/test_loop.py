"""The one in-process loop (catavs/pipeline/loop.py), the robot registry (catavs/runner/robots.py)
and the plants' state: every way a run ends, the first-frame initialisation's branches, the
Pioneer plant's end-of-run rule and snapshot, the registry's choice."""

from __future__ import annotations

import numpy as np
import pytest

from catavs.errors import ScenarioError
from catavs.pipeline.loop import TEACH_FRAMES, LoopStep, initial_click, run_loop
from catavs.pipeline.pioneer import PioneerPlant
from catavs.runner.robots import ROBOTS, robot_for, robot_of, simulate
from catavs.scenario import load_scenario


class _FakeRobot:
    """A robot whose run ends where the test says: by its view, its controller, its convergence or
    its plant; it counts what the loop asked."""

    lines_scene = None

    def __init__(self, budget=5, view_stop=None, control_stop=None, converge_at=None, end_at=None):
        self.budget = budget
        self.view_stop, self.control_stop, self.converge_at, self.end_at = view_stop, control_stop, converge_at, end_at
        self.applied: list[int] = []

    def view(self, step):
        return f"view stop {step}" if step == self.view_stop else (np.eye(4), None)

    def control(self, step, s_k, valid, T):
        if step == self.control_stop:
            return LoopStep(None, f"control stop {step}")
        return LoopStep(step, "converged" if step == self.converge_at else "running", step == self.converge_at)

    def apply(self, step, answer):
        self.applied.append(step)

    def end_of_run(self, step):
        return f"plant end {step}" if step == self.end_at else None

    def progress_error(self, answer):
        return float(answer.command)


def _measure(lines_c, T):
    return np.zeros((1, 2)), np.ones(1, bool), np.ones(1)


@pytest.mark.parametrize("kw,want", [
    ({}, ("step limit reached", False, 5, [0, 1, 2, 3, 4])),
    ({"view_stop": 2}, ("view stop 2", False, 2, [0, 1])),
    ({"control_stop": 3}, ("control stop 3", False, 3, [0, 1, 2])),
    ({"converge_at": 1}, ("converged", True, 2, [0, 1])),
    ({"end_at": 0}, ("plant end 0", False, 1, [0])),
    ({"end_at": 4}, ("plant end 4", False, 5, [0, 1, 2, 3, 4])),  # the plant's end at the last step wins
    ({"budget": 0}, ("step limit reached", False, 0, [])),
])
def test_every_way_a_run_ends(kw, want):
    robot = _FakeRobot(**kw)
    seen = []
    status, converged, n = run_loop(robot, _measure, lambda *a: seen.append(a))
    assert (status, converged, n, robot.applied) == want
    assert [s[0] for s in seen] == [k + 1 for k in robot.applied]  # progress after every applied step


def test_timer_collects_every_applied_steps_control_and_total():
    timer: dict[str, list[float]] = {}
    run_loop(_FakeRobot(control_stop=3), _measure, None, timer)
    assert len(timer["control"]) == len(timer["step"]) == 3


def test_registry_chooses_by_kind_and_refuses_an_unknown_one():
    arm, pioneer = load_scenario("arm-eye-in-hand"), load_scenario("pioneer-para")
    assert robot_of(arm) == "arm" and robot_of(pioneer) == "pioneer"
    assert robot_for(arm) is ROBOTS["arm"] and isinstance(robot_for(pioneer).plant(pioneer), PioneerPlant)
    with pytest.raises(ScenarioError, match="no robot"):
        robot_for(object())
    assert ROBOTS["arm"].cut(arm, 7).control.max_steps == 7
    c = pioneer.control
    assert ROBOTS["pioneer"].cut(pioneer, 3).distance_m == pytest.approx(3 * c.v_mps * c.dt_s)
    assert ROBOTS["pioneer"].progress_steps(pioneer) is None
    assert ROBOTS["pioneer"].step_budget(pioneer) > pioneer.distance_m / (c.v_mps * c.dt_s)


def test_max_steps_caps_the_loop_and_the_result_matches_the_first_steps():
    sc = load_scenario("arm-eye-in-hand")
    full, cut = simulate(sc, "exact"), simulate(sc, "exact", max_steps=4)
    assert cut.t_s.size == 4 and cut.status == "step limit reached"
    np.testing.assert_array_equal(cut.s, full.s[:4])


def test_pioneer_plant_end_of_run_rule():
    sc = load_scenario("pioneer-para").model_copy(update={"distance_m": 0.05})
    plant = PioneerPlant(sc)
    assert plant.end_of_run(0) is None
    while plant.end_of_run(0) is None:  # straight ahead until the distance is covered
        plant.apply(sc.control.v_mps, 0.0, sc.control.dt_s)
    assert plant.end_of_run(7) == "covered 0.05 m along the line"
    from catavs.sim.pioneer import SimulatedPioneer

    under = PioneerPlant(sc.model_copy(update={"distance_m": 10.0}),
                         SimulatedPioneer(np.array([0.0, 0.01, -np.pi / 2])))  # heading for the line
    under.apply(0.5, 0.0, 0.1)
    assert under.end_of_run(3) == "step 3: the robot crossed under the line (y <= 0)"
    assert not under.converged_at_end(under.end_of_run(3))


def test_pioneer_plant_snapshot_round_trip():
    sc = load_scenario("pioneer-para")
    plant = PioneerPlant(sc)
    for _ in range(5):
        plant.apply(0.4, 0.3, sc.control.dt_s)
    again = PioneerPlant(sc)
    again.restore(plant.snapshot(), plant.states[1:])
    np.testing.assert_array_equal(again.state, plant.state)
    np.testing.assert_array_equal(np.array(again.states), np.array(plant.states))
    assert (again.distance, again.wheel_limited) == (plant.distance, plant.wheel_limited)
    np.testing.assert_array_equal(again.T_camera_scene(), plant.T_camera_scene())


class _Frame:
    def __init__(self, visible):
        self.marks_visible = np.array(visible)
        self.marks_px = np.arange(2.0 * len(visible)).reshape(-1, 2)


class _Camera:
    def __init__(self, s):
        self.s = np.array(s, float)

    def predict(self, lines_c):
        return self.s


def test_initial_click_branches():
    init_s, marks = initial_click(_Camera([[0.1, 0.2]]), "lines", _Frame([True]), None)
    np.testing.assert_array_equal(init_s, [[0.1, 0.2]])
    assert marks is None
    init_s, marks = initial_click(_Camera([[np.nan, 0.0]]), "dots", _Frame([True, True]), None)
    assert init_s is None and marks.shape == (2, 2)
    with pytest.raises(ScenarioError, match="a line is not visible"):
        initial_click(_Camera([[np.nan, 0.0]]), "lines", _Frame([True]), None)
    with pytest.raises(ScenarioError, match="a mark is not visible"):
        initial_click(_Camera([[0.0, 0.0]]), "dots", _Frame([True, False]), None)


def test_the_simulator_service_in_real_time_is_the_driver():
    from catavs.services.realtime_driver import RealtimeDriverService
    from catavs.services.simulator import SimulatorParams, SimulatorService

    lock = SimulatorService(SimulatorParams(scenario="pioneer-para"))
    real = SimulatorService(SimulatorParams(scenario="pioneer-para", mode="realtime"))
    assert type(lock) is SimulatorService and type(real) is RealtimeDriverService
    assert lock.params.teach_frames == TEACH_FRAMES
    assert isinstance(lock.plant, PioneerPlant) and lock.robot is lock.plant.robot


def test_in_process_benchmark_runs_the_loop():
    from catavs.bench.loop import _in_process

    out = _in_process(load_scenario("arm-eye-in-hand"), 3)
    assert out["steps"] == 3
    assert all(out["stages_ms"][k]["p50"] is not None for k in ("render", "track", "features", "control"))
