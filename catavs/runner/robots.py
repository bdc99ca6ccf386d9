"""The one robot registry: each kind of scenario (``kind: arm``, ``kind: pioneer``) names its
robot here, and everything that differs between robots is chosen once, through
:func:`robot_for`: the in-process loop's side (:class:`~catavs.runner.arm.ArmLoop`,
:class:`~catavs.runner.pioneer.PioneerLoop`), the plant, the scene the cameras render, the step
budget, the key space of the services (``catavs/<robot>/...``).

Layering: the stages (:mod:`catavs.pipeline`) know no registry; the loop
(:mod:`catavs.pipeline.loop`) runs any :class:`~catavs.pipeline.loop.RobotLoop`; this registry,
the services and the CLI pick the robot.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from catavs.errors import ScenarioError
from catavs.measurement import FeatureMode
from catavs.pipeline.arm import ArmPlant, arm_task, build_lines
from catavs.pipeline.loop import StageTimer, measurers, run_loop
from catavs.pipeline.pioneer import PioneerPlant, pioneer_step_budget
from catavs.pipeline.scene import ImageSetup, image_setup, pioneer_line
from catavs.pipeline.streams import render_rng
from catavs.runner.arm import ArmLoop, ArmRunResult
from catavs.runner.pioneer import PioneerLoop, PioneerRunResult
from catavs.scenario import ArmScenario, PioneerScenario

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


@dataclass(frozen=True)
class Robot:
    """What one kind of robot brings: its name (the scenario's ``kind``, the services' key space),
    its scenario type, its loop side, its plant, its camera's scene, its command's velocity
    fields and how a run is cut to a number of steps."""

    name: str
    scenario_type: type
    loop: type  # (scenario, mode, seed, **overrides) -> RobotLoop with .start(teacher), .result(...)
    result_type: type
    plant: Callable  # scenario -> its simulated plant (ArmPlant, PioneerPlant)
    image_setup: Callable[[ArmScenario | PioneerScenario], ImageSetup]
    velocity_fields: tuple[str, ...]  # the command message's velocity fields
    cut: Callable  # (scenario, max_steps) -> the scenario stopped after max_steps steps
    step_budget: Callable[..., int]  # scenario -> steps allowed
    progress_steps: Callable[..., int | None]  # scenario -> steps a progress bar counts (None: ends by distance)


ROBOTS: dict[str, Robot] = {
    "arm": Robot("arm", ArmScenario, ArmLoop, ArmRunResult, lambda sc: ArmPlant(arm_task(sc)), _arm_image_setup,
                 ("v_x", "v_y", "v_z", "w_x", "w_y", "w_z"), _arm_max_steps, lambda sc: sc.control.max_steps,
                 lambda sc: sc.control.max_steps),
    "pioneer": Robot("pioneer", PioneerScenario, PioneerLoop, PioneerRunResult, PioneerPlant, _pioneer_image_setup,
                     ("v", "omega"), _pioneer_max_steps,
                     lambda sc: pioneer_step_budget(sc, sc.control.v_mps, sc.control.dt_s), lambda sc: None),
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
