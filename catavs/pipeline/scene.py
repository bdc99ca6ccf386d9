"""What the image stages of a scenario share: the rendered scene, the tracker's settings and, for
a target of marks, the pairs of marks that define the lines.

Arm scenarios with ``line_marks``: white marks, tracked as dots, lines through pairs. Otherwise
(arm lines, the Pioneer's ceiling line): tapes (strips) along the lines, moving-edge tracking.
The Pioneer's line is a tape lying in the ceiling plane (surface normal: world Z).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from catavs.image.me import MEConfig
from catavs.image.measure import line_scene, mark_scene
from catavs.image.render import Scene
from catavs.lines import PluckerLine
from catavs.scenario import ArmScenario, PioneerScenario, RenderSpec

__all__ = ["ImageSetup", "image_measurer", "image_setup", "pioneer_line", "scenario_image_setup"]


@dataclass(frozen=True, eq=False)
class ImageSetup:
    """``scene`` (in the frame of ``lines_scene``); ``pairs`` (marks defining each line) or None
    for strips; the tracker settings."""

    scene: Scene
    lines_scene: PluckerLine
    spec: RenderSpec
    me_config: MEConfig
    pairs: list[tuple[int, int]] | None

    @property
    def n_dots(self) -> int | None:
        return None if self.pairs is None else len(self.scene.marks)


def pioneer_line(scenario: PioneerScenario) -> PluckerLine:
    """The ceiling line in the world: along X at Y = 0, ``line_height_m`` above the camera."""
    return PluckerLine.from_point_direction(np.array([[0.0, 0.0, scenario.line_height_m]]),
                                            np.array([[1.0, 0.0, 0.0]]))


def image_setup(scenario: ArmScenario | PioneerScenario, lines_scene: PluckerLine) -> ImageSetup:
    """The image stages' set-up of ``scenario`` whose lines (scene frame) are ``lines_scene``."""
    spec = scenario.render
    me = MEConfig(range_px=spec.me_range_px, model=spec.me_model)
    if isinstance(scenario, ArmScenario) and scenario.line_marks:
        return ImageSetup(mark_scene(np.array(scenario.marks_m, dtype=float), spec), lines_scene, spec, me,
                          [tuple(p) for p in scenario.line_marks])
    normal = (0.0, 0.0, 1.0) if isinstance(scenario, PioneerScenario) else None
    return ImageSetup(line_scene(lines_scene, spec, surface_normal=normal), lines_scene, spec, me, None)


def scenario_image_setup(scenario: ArmScenario | PioneerScenario) -> ImageSetup:
    """:func:`image_setup` with the scenario's own lines (the arm's target, the Pioneer's ceiling)."""
    from catavs.pipeline.arm import build_lines

    return image_setup(scenario, build_lines(scenario) if isinstance(scenario, ArmScenario) else pioneer_line(scenario))


def image_measurer(scenario: ArmScenario | PioneerScenario, lines_scene: PluckerLine, camera_true, camera_est,
                   rng: np.random.Generator, average_frames: int = 1):
    """The in-process ``--features image`` measurer (camera, tracker and feature stages chained)."""
    from catavs.image.measure import ImageMeasurer

    setup = image_setup(scenario, lines_scene)
    return ImageMeasurer(setup.scene, camera_true, camera_est, setup.spec, rng, pairs=setup.pairs,
                         me_config=setup.me_config, average_frames=average_frames)
