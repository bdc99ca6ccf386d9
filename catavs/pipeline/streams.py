"""Random streams of a run, one per stage that draws (so a run split across processes draws the
same numbers as the same run in one process).

* ``render``: sensor noise of rendered images (teach frames first, then one per step) and the
  sampled model's noise (``--features sampled``), in the camera stage;
* ``model``: errors of the controller's model (perturbed line directions), in the controller.
"""

from __future__ import annotations

import numpy as np

__all__ = ["model_rng", "render_rng"]


def render_rng(seed: int) -> np.random.Generator:
    """The camera stage's stream of run ``seed``."""
    return np.random.default_rng(seed)


def model_rng(seed: int) -> np.random.Generator:
    """The controller's stream of run ``seed`` (model errors), independent of ``render_rng``."""
    return np.random.default_rng([seed, 1])
