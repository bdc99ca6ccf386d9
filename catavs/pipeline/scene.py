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
from catavs.scenario import PioneerScenario, RenderSpec

__all__ = ["ImageSetup", "image_setup", "pioneer_line"]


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


def image_setup(spec: RenderSpec, lines_scene: PluckerLine, marks_m=None, line_marks=None,
                surface_normal: tuple[float, float, float] | None = None) -> ImageSetup:
    """The image stages' set-up of a scene whose lines (scene frame) are ``lines_scene``: white
    marks at ``marks_m`` (m, 3) when ``line_marks`` pairs them into the lines, else tapes along
    the lines (``surface_normal``: the plane they lie in; None: facing the camera). Each robot's
    own set-up: :meth:`catavs.runner.robots.Robot.image_setup`."""
    me = MEConfig(range_px=spec.me_range_px, model=spec.me_model)
    if line_marks:
        return ImageSetup(mark_scene(np.array(marks_m, dtype=float), spec), lines_scene, spec, me,
                          [tuple(p) for p in line_marks])
    return ImageSetup(line_scene(lines_scene, spec, surface_normal=surface_normal), lines_scene, spec, me, None)
