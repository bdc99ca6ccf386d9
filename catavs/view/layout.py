"""The Foxglove layout of the live view and of recordings (``catavs view --layout FILE``).

Built with foxglove-sdk's layout types (:mod:`foxglove.layouts`); the shipped copy,
``catavs/view/layouts/catavs.json``, is :func:`layout_json` (tests/test_view.py checks they agree;
regenerate with ``python -m catavs.view.layout``). Panels, left to right:

* Image (the arm's camera) with the annotations: tracked sites, current and desired line images;
* 3-D: the lines, the camera (or target) frame and trajectory, the desired pose, every frame;
* plots: s - s* per feature, the applied velocities, the pose errors;
* a second row for the Pioneer: its image with annotations, its 3-D scene, y and theta estimates,
  the commands; and the services' logs.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

__all__ = ["SHIPPED", "layout_json", "write_layout"]

SHIPPED = Path(__file__).resolve().parent / "layouts" / "catavs.json"


def _row(robot: str, plots: list[list[tuple[str, str]]]):
    import foxglove.layouts as fl

    image = fl.ImagePanel(title=f"{robot} camera", config=fl.ImageConfig(image_mode=fl.ImageModeConfig(
        image_topic=f"catavs/{robot}/camera/image", calibration_topic=f"catavs/{robot}/view/calibration",
        annotations={f"catavs/{robot}/view/annotations": fl.ImageAnnotationSettings(visible=True)})))
    scene = fl.ThreeDeePanel(title=f"{robot} scene", config=fl.ThreeDeeConfig(
        follow_tf="world", topics={f"catavs/{robot}/view/scene": fl.BaseRendererSceneUpdateTopicSettings(visible=True),
                                   f"catavs/{robot}/sim/pose": fl.BaseRendererPoseTopicSettings(visible=True)}))
    plot_items = [fl.SplitItem(content=fl.PlotPanel(title=title, config=fl.PlotConfig(
        paths=[fl.PlotSeries(value=path, label=label) for label, path in series[1:]])), proportion=1)
        for series in plots for title in [series[0][0]]]
    return fl.SplitContainer(direction="row", items=[
        fl.SplitItem(content=image, proportion=2), fl.SplitItem(content=scene, proportion=2),
        fl.SplitItem(content=fl.SplitContainer(direction="column", items=plot_items), proportion=2)])


def layout_json() -> str:
    """The layout as JSON text (indented, trailing newline)."""
    import foxglove.layouts as fl

    arm_plots = [
        [("s - s*", "")] + [(f"e{i}", f"catavs/arm/controller/features.error[{i}]") for i in range(8)],
        [("velocities (applied)", "")] + [(c, f"catavs/arm/sim/command.applied_{c}")
                                          for c in ("v_x", "v_y", "v_z", "w_x", "w_y", "w_z")],
        [("pose error", "")] + [("translation (m)", "catavs/arm/sim/state.translation_error_m"),
                                ("rotation (deg)", "catavs/arm/sim/state.rotation_error_deg")],
    ]
    pioneer_plots = [
        [("s - s*", "")] + [(f"e{i}", f"catavs/pioneer/controller/features.error[{i}]") for i in range(2)],
        [("velocities (applied)", "")] + [("v", "catavs/pioneer/sim/command.applied_v"),
                                          ("omega", "catavs/pioneer/sim/command.applied_omega")],
        [("pose error", "")] + [("lateral error (est.)", "catavs/pioneer/sim/command.lateral_error"),
                                ("theta (est.)", "catavs/pioneer/sim/command.theta_hat")],
    ]
    content = fl.TabContainer(tabs=[
        fl.TabItem(title="arm", content=_row("arm", arm_plots)),
        fl.TabItem(title="pioneer", content=_row("pioneer", pioneer_plots)),
        fl.TabItem(title="logs", content=fl.LogPanel(title="service logs")),
    ])
    return json.dumps(json.loads(fl.Layout(content=content).to_json()), indent=2) + "\n"


def write_layout(path: str | Path) -> Path:
    """Write the shipped layout to ``path``; CatavsError if it cannot be written."""
    from catavs.errors import CatavsError

    path = Path(path)
    try:
        path.write_text(SHIPPED.read_text())
    except OSError as err:
        raise CatavsError(f"--layout {path}: cannot write ({err.strerror})") from None
    return path


if __name__ == "__main__":  # regenerate the shipped copy
    SHIPPED.write_text(layout_json())
    sys.exit(0)
