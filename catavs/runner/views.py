"""What a viewer draws of each robot's scene, as plain data (frames, lines, axes): the registry
entry's ``scene_layout`` (:mod:`catavs.runner.robots`); :class:`catavs.view.scene.SceneBuilder`
turns it into Foxglove messages alike for every robot.

Frames: the arm's pose messages move the camera (eye-in-hand) or the target (eye-to-hand), the
desired one fixed as ``camera_desired`` / ``target_desired``; the Pioneer's move its ``base``,
which carries the camera (mounted at the base origin, axis up).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from catavs.lines import PluckerLine
from catavs.pipeline.arm import arm_task, build_lines
from catavs.pipeline.scene import pioneer_line
from catavs.scenario import ArmScenario, PioneerScenario

__all__ = ["SceneLayout", "arm_scene_layout", "pioneer_scene_layout"]

_EYE = np.eye(4)


@dataclass(frozen=True)
class SceneLayout:
    """One robot's scene for a viewer. ``moving``: the frame a pose message (``T_world_moving``)
    moves; ``fixed``: (parent, child, T_parent_child (4, 4)) of the frames that never move;
    ``carried``: those the moving frame carries; ``lines`` (in ``lines_frame``) drawn as segments
    ``lines_extent_m`` either side of their closest point; ``axes``: (frame, entity id, length m,
    label) of the axes drawn; ``path`` (2, 3): the desired path in the world (None: none). Before
    the scenario is known, only the frames are (no lines, no axes)."""

    moving: str
    fixed: tuple[tuple[str, str, np.ndarray], ...] = ()
    carried: tuple[tuple[str, str, np.ndarray], ...] = ()
    lines_frame: str = "world"
    lines: PluckerLine | None = None
    lines_extent_m: float = 0.0
    axes: tuple[tuple[str, str, float, str], ...] = ()
    path: np.ndarray | None = None


def arm_scene_layout(scenario: ArmScenario | None) -> SceneLayout:
    """The arm's: the lines in the target frame (at most 1.5 m either side), the desired pose's
    axes and the moving frame's; eye-in-hand the target at the world origin, eye-to-hand the
    camera (at its desired pose, which it keeps)."""
    if scenario is None:
        return SceneLayout(moving="camera")
    task = arm_task(scenario)
    if task.eye_in_hand:
        moving, desired = "camera", "camera_desired"
        fixed = (("world", "target", _EYE), ("world", desired, task.T_w_c_star))
    else:
        moving, desired = "target", "target_desired"
        fixed = (("world", "camera", task.T_w_c_star), ("world", desired, task.T_w_o_star))
    return SceneLayout(moving, fixed, (), "target", build_lines(scenario),
                       min(float(scenario.render.strip_extent_m), 1.5),
                       ((desired, "desired", 0.15, "desired"), (moving, "current", 0.1, "")))


def pioneer_scene_layout(scenario: PioneerScenario | None) -> SceneLayout:
    """The Pioneer's: the base carrying the camera, the ceiling line in the world (2 m past the
    run's distance), the desired path y = y* on the floor, the base's axes."""
    carried = (("base", "camera", _EYE),)
    if scenario is None:
        return SceneLayout(moving="base", carried=carried)
    extent = float(scenario.distance_m) + 2.0
    y_star = float(scenario.target.y_star_m)
    return SceneLayout("base", (), carried, "world", pioneer_line(scenario), extent, (("base", "current", 0.3, ""),),
                       np.array([[-2.0, y_star, 0.0], [extent, y_star, 0.0]]))
