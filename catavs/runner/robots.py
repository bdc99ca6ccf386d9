"""The one robot registry: each kind of scenario (``kind: arm``, ``kind: pioneer``) names its
robot here, and everything that differs between robots is chosen once, through
:func:`robot_for`: the in-process loop's side (:class:`~catavs.runner.arm.ArmLoop`,
:class:`~catavs.runner.pioneer.PioneerLoop`), the plant, the scene the cameras render, the step
budget, the key space of the services (``catavs/<robot>/...``); the simulator service's drivers
(simulated, ROS 2) and its step (a command executed, the state message it reports); the ROS 2
robot's side of ``ros2-robot``; what a viewer draws (:mod:`catavs.runner.views`); a run's steps
recorded and read back, a real-time run's final error (:mod:`catavs.runner.records`); its report's figures
(:mod:`catavs.figures`).
Nothing else tests which robot it has: it asks its entry.

Layering: the stages (:mod:`catavs.pipeline`) know no registry; the loop
(:mod:`catavs.pipeline.loop`) runs any :class:`~catavs.pipeline.loop.RobotLoop`; this registry,
the services and the CLI pick the robot.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from catavs.errors import ScenarioError
from catavs.figures import arm_figures, pioneer_figures
from catavs.measurement import FeatureMode
from catavs.pipeline.arm import ArmPlant, arm_task, build_lines
from catavs.pipeline.driver import RobotDriver, SimulatedArmDriver, SimulatedPioneerDriver
from catavs.pipeline.loop import StageTimer, measurers, run_loop
from catavs.pipeline.pioneer import PioneerPlant, pioneer_step_budget
from catavs.pipeline.scene import ImageSetup, image_setup, pioneer_line
from catavs.pipeline.streams import render_rng
from catavs.ros2.driver import Ros2ArmDriver, Ros2PioneerDriver
from catavs.ros2.robot import ArmRos2Robot, PioneerRos2Robot
from catavs.runner.arm import ArmLoop, ArmRunResult
from catavs.runner.pioneer import PioneerLoop, PioneerRunResult
from catavs.runner.records import (
    arm_final_errors,
    pioneer_final_errors,
    read_arm_result,
    read_pioneer_result,
    write_arm_steps,
    write_pioneer_steps,
)
from catavs.runner.views import SceneLayout, arm_scene_layout, pioneer_scene_layout
from catavs.scenario import ArmScenario, PioneerScenario
from catavs.schemas import ArmCommandMessage, ArmStateMessage, PioneerCommandMessage, PioneerStateMessage, Timestamp

__all__ = ["ROBOTS", "Robot", "robot_for", "robot_of", "simulate"]


def _arm_image_setup(sc: ArmScenario) -> ImageSetup:
    """The arm's target: white marks paired into lines (``line_marks``), or tapes along its lines."""
    return image_setup(sc.render, build_lines(sc), sc.marks_m, sc.line_marks)


def _pioneer_image_setup(sc: PioneerScenario) -> ImageSetup:
    """The Pioneer's ceiling line: a tape lying in the ceiling plane (surface normal: world Z)."""
    return image_setup(sc.render, pioneer_line(sc), surface_normal=(0.0, 0.0, 1.0))


def _arm_max_steps(sc: ArmScenario, max_steps: int) -> ArmScenario:
    return sc.model_copy(update={"control": sc.control.model_copy(update={"max_steps": max_steps})})


def _pioneer_max_steps(sc: PioneerScenario, max_steps: int) -> PioneerScenario:
    c = sc.control
    return sc.model_copy(update={"distance_m": min(sc.distance_m, max_steps * c.v_mps * c.dt_s)})


def _arm_execute(plant: ArmPlant, driver: RobotDriver, cmd: ArmCommandMessage, dt_s: float,
                 stamp: Timestamp) -> Callable[[], tuple[ArmCommandMessage, ArmStateMessage | None]]:
    """The simulator's step of the arm: ``cmd``'s twist applied now through ``driver`` for
    ``dt_s``; returned, its report, made when called (the lock-step simulator calls it once the
    next view has left): the command as executed (the twist applied) and the state before the step
    (joints, their velocities over the step, the pose error; None for the free flyer, which has no
    joints)."""
    q0 = plant.joint_state()
    T0 = plant.T_world_moving()  # the pose before the step (its error: in the report)
    applied = driver.apply_velocity(cmd.twist_vw(), dt_s).applied
    q1 = plant.joint_state()

    def report() -> tuple[ArmCommandMessage, ArmStateMessage | None]:
        executed = cmd.with_applied(applied)
        if q0 is None:
            return executed, None
        te, re = plant.pose_error(T0)
        return executed, ArmStateMessage(timestamp=stamp, step=cmd.step, joint_positions=q0.tolist(),
                                         joint_velocities=((q1 - q0) / dt_s).tolist(), translation_error_m=te,
                                         rotation_error_deg=re)

    return report


def _pioneer_execute(plant: PioneerPlant, driver: RobotDriver, cmd: PioneerCommandMessage, dt_s: float,
                     stamp: Timestamp) -> Callable[[], tuple[PioneerCommandMessage, PioneerStateMessage]]:
    """The simulator's step of the Pioneer: ``cmd``'s (v, omega) applied now through ``driver``
    for ``dt_s``, booked by the plant; returned, its report (as the arm's): the command as executed
    (applied v, omega) and the state before the step (x, y, theta, the distance travelled)."""
    x, y, th = plant.state
    distance = plant.distance
    rep = driver.apply_velocity(np.array([cmd.v, cmd.omega]), dt_s)
    av, aw = float(rep.applied[0]), float(rep.applied[1])
    plant.account(av, aw, rep.wheel_limited, dt_s)
    return lambda: (cmd.model_copy(update={"applied_v": av, "applied_omega": aw}),
                    PioneerStateMessage(timestamp=stamp, step=cmd.step, x=float(x), y=float(y), theta=float(th),
                                        distance_travelled=distance))


@dataclass(frozen=True)
class Robot:
    """What one kind of robot brings: its name (the scenario's ``kind``, the services' key space),
    its scenario type, its loop side, its plant, its camera's scene, its command's type and
    velocity fields, how a run is cut to a number of steps; the simulator service's drivers and
    step, the ROS 2 robot's side; what a viewer draws, its run file's steps and result, a
    real-time run's final error, its report's figures."""

    name: str
    scenario_type: type
    loop: type  # (scenario, mode, seed, **overrides) -> RobotLoop with .start(teacher), .result(...)
    result_type: type
    plant: Callable  # scenario -> its simulated plant (ArmPlant, PioneerPlant)
    image_setup: Callable[[ArmScenario | PioneerScenario], ImageSetup]
    velocity_fields: tuple[str, ...]  # the command message's velocity fields
    command_type: type  # the controller's command message (ArmCommandMessage, PioneerCommandMessage)
    cut: Callable  # (scenario, max_steps) -> the scenario stopped after max_steps steps
    step_budget: Callable[..., int]  # scenario -> steps allowed
    progress_steps: Callable[..., int | None]  # scenario -> steps a progress bar counts (None: ends by distance)
    simulated_driver: type  # (plant) -> the simulated robot as a RobotDriver (catavs.pipeline.driver)
    ros2_driver: type  # (plant, Ros2Params) -> the ROS 2 robot as a RobotDriver; .ros_topics(params)
    execute: Callable  # (plant, driver, command, dt_s, stamp): applied; -> report() -> (executed command, state | None)
    ros2_robot: type  # (plant, Ros2Params, arm_command) -> this robot's side of ros2-robot (catavs.ros2.robot)
    scene_layout: Callable[..., SceneLayout]  # scenario or None -> what a viewer draws (catavs.runner.views)
    write_steps: Callable  # (recorder, SimTopics, result) -> the run's steps recorded (catavs.runner.records)
    read_result: Callable  # (scenario, seed, messages, keys, end, s, s*, poses, losses) -> the run's result
    final_errors: Callable  # (scenario, messages by topic, keys, path) -> a real-time run's final error (dict)
    figures: Callable  # (result, pyplot) -> [(name, figure)] of its report (catavs.figures)


ROBOTS: dict[str, Robot] = {
    "arm": Robot(
        name="arm", scenario_type=ArmScenario, loop=ArmLoop, result_type=ArmRunResult,
        plant=lambda sc: ArmPlant(arm_task(sc)), image_setup=_arm_image_setup,
        velocity_fields=ArmCommandMessage.TWIST_FIELDS, command_type=ArmCommandMessage,
        cut=_arm_max_steps, step_budget=lambda sc: sc.control.max_steps, progress_steps=lambda sc: sc.control.max_steps,
        simulated_driver=SimulatedArmDriver, ros2_driver=Ros2ArmDriver, execute=_arm_execute,
        ros2_robot=ArmRos2Robot, scene_layout=arm_scene_layout, write_steps=write_arm_steps,
        read_result=read_arm_result, final_errors=arm_final_errors, figures=arm_figures),
    "pioneer": Robot(
        name="pioneer", scenario_type=PioneerScenario, loop=PioneerLoop, result_type=PioneerRunResult,
        plant=PioneerPlant, image_setup=_pioneer_image_setup,
        velocity_fields=("v", "omega"), command_type=PioneerCommandMessage,
        cut=_pioneer_max_steps, step_budget=lambda sc: pioneer_step_budget(sc, sc.control.v_mps, sc.control.dt_s),
        progress_steps=lambda sc: None,
        simulated_driver=SimulatedPioneerDriver, ros2_driver=Ros2PioneerDriver, execute=_pioneer_execute,
        ros2_robot=PioneerRos2Robot, scene_layout=pioneer_scene_layout, write_steps=write_pioneer_steps,
        read_result=read_pioneer_result, final_errors=pioneer_final_errors, figures=pioneer_figures),
}


def robot_for(scenario: ArmScenario | PioneerScenario) -> Robot:
    """The robot of ``scenario`` (chosen by its ``kind``)."""
    try:
        return ROBOTS[scenario.kind]
    except (AttributeError, KeyError):
        raise ScenarioError(f"kind: no robot for {getattr(scenario, 'kind', None)!r} "
                            f"(known: {', '.join(ROBOTS)})") from None


def robot_of(scenario: ArmScenario | PioneerScenario) -> str:
    """``"arm"`` or ``"pioneer"``: the robot's name (the services' key space ``catavs/<robot>``)."""
    return robot_for(scenario).name


def simulate(scenario: ArmScenario | PioneerScenario, feature_mode: str | None = None, seed: int | None = None,
             progress: Callable[[int, int, float], None] | None = None, timer: StageTimer | None = None,
             max_steps: int | None = None, **overrides) -> ArmRunResult | PioneerRunResult:
    """Run any scenario to its end in one process (:func:`catavs.pipeline.loop.run_loop`): its
    robot's loop, s* taught, then the loop. ``timer`` collects the stages' durations (the
    benchmark), ``max_steps`` caps the budget; ``overrides`` go to the robot's loop (the
    Pioneer's ``velocity_mps``, ``dt_s``)."""
    seed = scenario.seed if seed is None else seed
    mode = FeatureMode(feature_mode or scenario.features.mode)
    rng = render_rng(seed)
    loop = robot_for(scenario).loop(scenario, mode, seed, **overrides)
    teacher, measurer = measurers(scenario, mode, lambda: robot_for(scenario).image_setup(scenario),
                                  loop.camera_true, loop.camera_est, rng, timer)
    loop.start(teacher)
    if max_steps is not None:
        loop.budget = min(loop.budget, max_steps)
    measure = measurer.measure_normals if loop.normals else measurer.measure
    status, converged, n = run_loop(loop, measure, progress, timer)
    return loop.result(status, converged, n, measurer)
