"""The scenes ``--features image`` renders: tapes (strips) along lines, or white marks.

The measurer that renders, tracks and estimates s from them in a closed loop is
:class:`catavs.pipeline.loop.ImageMeasurer` (the image stages chained); this package holds the
image processing only and imports nothing of :mod:`catavs.pipeline`.
"""

from __future__ import annotations

import numpy as np

from catavs.image.render import Mark, Scene, Strip
from catavs.lines import PluckerLine
from catavs.scenario import RenderSpec


def line_scene(lines_o: PluckerLine, spec: RenderSpec, surface_normal=None) -> Scene:
    """Strips along every line (scene frame = the lines' frame)."""
    return Scene(
        strips=tuple(Strip(lines_o[i], spec.strip_width_m, spec.strip_extent_m, spec.intensity, surface_normal)
                     for i in range(len(lines_o))),
        background=spec.background,
    )


def mark_scene(marks_m: np.ndarray, spec: RenderSpec) -> Scene:
    """White disks at the marks (scene frame = the target frame)."""
    return Scene(marks=tuple(Mark(tuple(m), spec.mark_radius_m) for m in marks_m), background=spec.background)
