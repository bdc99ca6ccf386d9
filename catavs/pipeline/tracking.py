"""The tracker stage: one image in, edge sites per line (moving edges) or dot centres out.

Lines: a :class:`~catavs.image.me.MultiLineTracker` (ESTIMATED camera), (re)initialised from
expected features ``init_s`` (k, 2) -- what a user's initial click gives; in simulation the camera
stage predicts them -- and tracking itself from frame to frame after that, re-initialising a lost
line from its last good curve. Out: the inlier sites of each line, its curve (the normal n of the
tracked great circle, for the feature stage's warm start), validity and status.

Dots: a :class:`~catavs.image.dots.DotTracker` started from ``init_marks_px`` (m, 2); when a dot
is lost the tracker re-detects all of them (one tracking-loss event).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from catavs.camera import CentralCamera
from catavs.errors import CatavsError
from catavs.image.dots import DotTracker
from catavs.image.me import MEConfig, MultiLineTracker

__all__ = ["DotTracks", "LineTracks", "TrackerStage", "TrackingError"]


class TrackingError(CatavsError):
    """The tracker cannot process this frame (no initialisation, nothing to track)."""


@dataclass(frozen=True, eq=False)
class LineTracks:
    """k lines of one frame: ``sites`` k arrays (M_i, 2) px (inliers), ``n`` (k, 3) tracked
    great-circle normals in the estimated camera's mirror frame (NaN where lost), ``valid`` (k,),
    ``status`` (k,) "tracked" / "recovered" / "lost"."""

    sites: list
    n: np.ndarray
    valid: np.ndarray
    status: np.ndarray


@dataclass(frozen=True, eq=False)
class DotTracks:
    """m dots of one frame: ``centres`` (m, 2) px (NaN where lost), ``found`` (m,)."""

    centres: np.ndarray
    found: np.ndarray


class TrackerStage:
    """Images (H, W) uint8 to :class:`LineTracks` (``n_dots`` None) or :class:`DotTracks`.
    ``lost_events`` counts line-frames lost, or frames where a dot had to be re-detected."""

    def __init__(self, camera_est: CentralCamera, me_config: MEConfig | None = None,
                 n_dots: int | None = None, dot_search_px: int = 8) -> None:
        self.camera, self.me_config = camera_est, me_config or MEConfig()
        self.n_dots, self.dot_search_px = n_dots, dot_search_px
        self.lost_events = 0
        self._lines: MultiLineTracker | None = None
        self._dots: DotTracker | None = None

    @property
    def kind(self) -> str:
        return "lines" if self.n_dots is None else "dots"

    @property
    def initialised(self) -> bool:
        """Whether there is something to track from (False until the first initialisation)."""
        return (self._lines if self.n_dots is None else self._dots) is not None

    def process(self, image: np.ndarray, init_s: np.ndarray | None = None,
                init_marks_px: np.ndarray | None = None) -> LineTracks | DotTracks:
        """Track one frame; ``init_s`` / ``init_marks_px`` (re)initialise first (required on the
        first frame)."""
        if self.n_dots is None:
            return self._track_lines(image, init_s)
        return self._track_dots(image, init_marks_px)

    def _track_lines(self, image: np.ndarray, init_s: np.ndarray | None) -> LineTracks:
        if init_s is not None:
            init_s = np.asarray(init_s, dtype=float).reshape(-1, 2)
            if not np.isfinite(init_s).all():
                raise TrackingError("tracker: a line to initialise is not visible in this frame")
            self._lines = MultiLineTracker(self.camera, self.me_config)
            res = self._lines.init_from_features(image, init_s)
        elif self._lines is None:
            raise TrackingError("tracker: no initialisation yet (expected features of the first frame)")
        else:
            res = self._lines.track(image)
        self.lost_events += int(np.count_nonzero(~res.valid))
        return LineTracks([np.asarray(p, float) for p in res.sites], res.n, res.valid, res.status)

    def _track_dots(self, image: np.ndarray, init_marks_px: np.ndarray | None) -> DotTracks:
        if init_marks_px is not None:
            marks = np.asarray(init_marks_px, dtype=float).reshape(-1, 2)
            if marks.shape[0] != self.n_dots or not np.isfinite(marks).all():
                raise TrackingError(f"tracker: {self.n_dots} visible marks needed to initialise, "
                                    f"got {int(np.isfinite(marks).all(axis=1).sum())}")
            self._dots = DotTracker(marks, search_radius_px=self.dot_search_px)
        elif self._dots is None:
            raise TrackingError("tracker: no initialisation yet (mark positions of the first frame)")
        res = self._dots.update(image)
        if not res.found.all():
            res = self._dots.reinitialise(image)
            self.lost_events += 1
        return DotTracks(np.asarray(res.centres, float), np.asarray(res.found, bool))
