"""Messages between the stages of the distributed pipeline (:mod:`catavs.services`).

The loop, lock-step (one message of each per control step, ``step`` counting from 0, ``phase``
"teach" for the frames of the desired image that teach s*, then "run"):

    simulator --View--> camera --FrameInfo, image--> tracker --EdgeSites | Dots--> features
    --FeatureEstimate--> controller --ArmCommand | PioneerCommand, ControllerStatus--> simulator

Timestamps are simulation time. Per-line arrays are flat (2 or 3 values per line) so Foxglove
plots them; invalid entries hold 0 and say so in ``valid`` (messages carry no NaN).
"""

from __future__ import annotations

from typing import Annotated, Literal

import numpy as np
from pydantic import Field, model_validator

from .base import CatavsMessage, Timestamp
from .sim import CaptureNs, Pose, StepMessage

__all__ = ["PIPELINE_MESSAGES", "ControllerStatus", "Dots", "EdgeSites", "FeatureEstimate", "FrameInfo", "RunEnd",
           "View"]

Phase = Literal["teach", "run"]


class PhaseMessage(StepMessage):
    """A step message of a phase: "teach" (s* being taught) or "run"."""

    phase: Phase


class FrameMessage(PhaseMessage):
    """A step message about one camera frame: the phase and the frame's capture time."""

    capture_ns: CaptureNs = None


class View(PhaseMessage):
    """Where the camera is: the pose of the scene (the target for an arm, the world for a
    Pioneer) in the camera frame, ``T_camera_scene``; the simulator's request for a frame."""

    SCHEMA_NAME = "catavs.View"

    T_camera_scene: Pose


class FrameInfo(FrameMessage):
    """Published by the camera just before each image (same ``timestamp``): the step and phase
    of the frame and, on a frame where the tracker must (re)initialise, what it starts from:
    the expected features (2 per line) or the mark positions (2 px per mark)."""

    SCHEMA_NAME = "catavs.FrameInfo"

    init_s: tuple[float, ...] = Field((), description="Expected s, B3 B4 per line; empty: keep tracking.")
    init_marks_px: tuple[float, ...] = Field((), description="Mark centres u v px; empty: keep tracking.")


class EdgeSites(FrameMessage):
    """Edge sites (inliers) found along each line's image: line ``i`` owns ``counts[i]``
    consecutive entries of ``u_px`` / ``v_px``; ``n`` the tracked great circle's normal (3 per
    line, estimated camera's mirror frame; 0 where not valid)."""

    SCHEMA_NAME = "catavs.EdgeSites"

    counts: tuple[Annotated[int, Field(ge=0)], ...] = Field(description="Sites per line.")
    u_px: tuple[float, ...] = Field(description="Site columns, px, lines concatenated.")
    v_px: tuple[float, ...] = Field(description="Site rows, px, lines concatenated.")
    n: tuple[float, ...] = Field(description="Tracked normals, 3 per line.")
    valid: tuple[bool, ...] = Field(description="Per line: tracked this frame.")
    status: tuple[Literal["tracked", "recovered", "lost"], ...]

    @model_validator(mode="after")
    def _sizes(self) -> EdgeSites:
        k, total = len(self.counts), sum(self.counts)
        if len(self.u_px) != total or len(self.v_px) != total:
            raise ValueError(f"u_px and v_px need sum(counts) = {total} entries; got "
                             f"{len(self.u_px)} and {len(self.v_px)}")
        if len(self.n) != 3 * k or len(self.valid) != k or len(self.status) != k:
            raise ValueError(f"{k} lines: n needs {3 * k} values, valid and status {k}; got "
                             f"{len(self.n)}, {len(self.valid)}, {len(self.status)}")
        return self

    @classmethod
    def from_tracks(cls, tracks, **head) -> EdgeSites:
        """The message of a tracker's :class:`~catavs.pipeline.tracking.LineTracks` of k lines
        (``sites`` k arrays (M_i, 2) px, ``n`` (k, 3) NaN where lost, ``valid`` (k,), ``status``
        (k,)); ``head``: timestamp, step, phase, capture_ns. A lost line's normal is sent as 0."""
        sites = [np.asarray(p).reshape(-1, 2) for p in tracks.sites]
        allp = np.concatenate(sites) if sites else np.zeros((0, 2))
        n = np.where(tracks.valid[:, None], np.nan_to_num(tracks.n), 0.0)
        return cls(**head, counts=[len(p) for p in sites], u_px=allp[:, 0].tolist(), v_px=allp[:, 1].tolist(),
                   n=n.reshape(-1).tolist(), valid=tracks.valid.tolist(), status=[str(x) for x in tracks.status])

    def to_tracks(self) -> tuple[list, np.ndarray, np.ndarray, np.ndarray]:
        """``(sites, n, valid, status)``, the fields of a
        :class:`~catavs.pipeline.tracking.LineTracks` (``LineTracks(*m.to_tracks())``): sites k
        arrays (M_i, 2) px, n (k, 3) with NaN where not valid, valid (k,) bool, status (k,)."""
        P = np.column_stack([self.u_px, self.v_px]).reshape(-1, 2)
        sites = np.split(P, np.cumsum(self.counts)[:-1]) if self.counts else []
        valid = np.array(self.valid, bool)
        n = np.array(self.n, float).reshape(-1, 3)
        return sites, np.where(valid[:, None], n, np.nan), valid, np.array(self.status)


class Dots(FrameMessage):
    """Dot centres of one frame (0 where not found)."""

    SCHEMA_NAME = "catavs.Dots"

    u_px: tuple[float, ...]
    v_px: tuple[float, ...]
    found: tuple[bool, ...]

    @model_validator(mode="after")
    def _sizes(self) -> Dots:
        if not len(self.u_px) == len(self.v_px) == len(self.found):
            raise ValueError(f"u_px, v_px and found differ in length: {len(self.u_px)}, "
                             f"{len(self.v_px)}, {len(self.found)}")
        return self

    @classmethod
    def from_tracks(cls, tracks, **head) -> Dots:
        """The message of a tracker's :class:`~catavs.pipeline.tracking.DotTracks` (``centres``
        (m, 2) px NaN where lost, ``found`` (m,)); ``head`` as :meth:`EdgeSites.from_tracks`."""
        c = np.where(tracks.found[:, None], tracks.centres, 0.0)
        return cls(**head, u_px=c[:, 0].tolist(), v_px=c[:, 1].tolist(), found=tracks.found.tolist())

    def to_tracks(self) -> tuple[np.ndarray, np.ndarray]:
        """``(centres, found)``, the fields of a :class:`~catavs.pipeline.tracking.DotTracks`:
        centres (m, 2) px (0 where not found, as sent), found (m,) bool."""
        return np.column_stack([self.u_px, self.v_px]).reshape(-1, 2), np.array(self.found, bool)


class FeatureEstimate(FrameMessage):
    """The feature stage's output for one frame: s = (B3, B4) per line (0 where not valid), its
    covariance (4 per line, row-major; empty when unknown, e.g. from dots) and validity; and (optional
    fields added within version 1, empty in older recordings) the fitted unit normal n of each
    line's interpretation plane (3 per line, 0 where ``n_valid`` is false; n_z >= 0 as fitted),
    defined where s is not (n_z = 0): what the ``sphere`` feature set servoes on."""

    SCHEMA_NAME = "catavs.FeatureEstimate"

    s: tuple[float, ...]
    covariance: tuple[float, ...] = ()
    valid: tuple[bool, ...]
    n: tuple[float, ...] = Field((), description="Unit normal per line, n_x n_y n_z (0 where not n_valid); "
                                 "empty when not sent.")
    n_valid: tuple[bool, ...] = Field((), description="Per line: n was fitted (n_z = 0 included); same "
                                      "presence as n.")

    @model_validator(mode="after")
    def _sizes(self) -> FeatureEstimate:
        k = len(self.valid)
        if len(self.s) != 2 * k or (self.covariance and len(self.covariance) != 4 * k):
            raise ValueError(f"{k} lines: s needs {2 * k} values and covariance {4 * k} (or none); "
                             f"got {len(self.s)} and {len(self.covariance)}")
        if (self.n or self.n_valid) and (len(self.n) != 3 * k or len(self.n_valid) != k):
            raise ValueError(f"{k} lines: n needs {3 * k} values and n_valid {k} (or neither); "
                             f"got {len(self.n)} and {len(self.n_valid)}")
        return self


class ControllerStatus(PhaseMessage):
    """The controller's state after each features message: ``mode`` "teach" (averaging s*),
    "servo" (a command was published just before, same step), "hold" (a zero command was published:
    lines lost or features stale; servoing resumes when they are back) or "stopped" (no command,
    for good: the reason is in ``status``); the error and gain; ``converged`` once the error stayed
    below tolerance for the convergence window."""

    SCHEMA_NAME = "catavs.ControllerStatus"

    mode: Literal["teach", "servo", "hold", "stopped"]
    error_norm: float = Field(ge=0.0)
    gain: float
    converged: bool
    status: str


class RunEnd(CatavsMessage):
    """The simulator's last word on a run: steps done, outcome, final errors."""

    SCHEMA_NAME = "catavs.RunEnd"

    timestamp: Timestamp
    steps: Annotated[int, Field(ge=0)]
    converged: bool
    status: str
    final_feature_error: float = Field(ge=0.0, description="|s - s*| of the last step.")
    velocity_limited_steps: Annotated[int, Field(ge=0)] = 0
    position_limited_steps: Annotated[int, Field(ge=0)] = 0
    near_singular_steps: Annotated[int, Field(ge=0)] = 0
    wheel_limited_steps: Annotated[int, Field(ge=0)] = 0
    frame_to_command_p50_ms: float | None = Field(None, ge=0.0, description="Real time: from a view's "
                                                  "publication to its command's arrival at the driver, median.")
    frame_to_command_p99_ms: float | None = Field(None, ge=0.0, description="... 99th percentile.")
    commanded_frames: Annotated[int, Field(ge=0)] = 0
    stale_commands: Annotated[int, Field(ge=0)] = Field(0, description="Real time: commands ignored as older "
                                                        "than the watchdog timeout.")
    run_time_s: float | None = Field(None, ge=0.0, description="Real time: wall-clock s from the driver's first "
                                     "run tick (since its last start) to the end.")


class Watchdog(StepMessage):
    """The robot's safety watchdog changed state: ``stopped`` (zero velocity applied from this
    step on: ``reason`` says why: no command for the timeout, the controller's liveliness lost,
    the controller holding, the driver restarted) or ``running`` (commands are back). ``command_age_s`` is how long
    before the trip the last command arrived; ``wall_time_ns`` when it happened (UNIX time)."""

    SCHEMA_NAME = "catavs.Watchdog"

    state: Literal["stopped", "running"]
    reason: str
    command_age_s: float | None = Field(None, ge=0.0)
    wall_time_ns: Annotated[int, Field(ge=0)]


PIPELINE_MESSAGES = [View, FrameInfo, EdgeSites, Dots, FeatureEstimate, ControllerStatus, RunEnd, Watchdog]
