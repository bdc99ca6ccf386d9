"""Messages a simulation run writes each control step (and, later, the distributed runtime).

Fields are flat where Foxglove plots want them (one number per field); per-line features are arrays
(``s[0]``, ``s[1]`` are B3, B4 of line 0). Units are SI unless a suffix says otherwise; angles are
radians. Every ``timestamp`` is simulation time (the sim clock, counted from the start of the run);
``step`` is the control step index, from 0.

Sequences are tuples (deeply immutable messages); they accept lists and are JSON arrays.
"""

from __future__ import annotations

import json
from typing import Annotated, ClassVar, Literal

import numpy as np
from pydantic import Field, field_validator, model_validator
from scipy.spatial.transform import Rotation

from catavs.errors import ShapeError

from .base import CatavsMessage, FoxgloveMessage, Message, Model, Timestamp

__all__ = [
    "ALL_MESSAGES",
    "ArmCommandMessage",
    "ArmStateMessage",
    "DepthEstimateMessage",
    "FeaturesMessage",
    "PioneerCommandMessage",
    "PioneerStateMessage",
    "Pose",
    "PoseInFrame",
    "Quaternion",
    "ScenarioMessage",
    "Vector3",
    "matrix_from_pose",
    "pose_from_matrix",
]

_QUATERNION_NORM_TOL = 1e-6
_ROTATION_TOL = 1e-6
_LAST_ROW, _EYE3 = np.array([0.0, 0.0, 0.0, 1.0]), np.eye(3)  # what pose_from_matrix compares with
_LAST_ROW_TOL, _EYE3_TOL = _ROTATION_TOL + 1e-5 * _LAST_ROW, _ROTATION_TOL + 1e-5 * _EYE3  # allclose's bounds

StepIndex = Annotated[int, Field(ge=0, description="Control step index, from 0.")]


class ScenarioMessage(CatavsMessage):
    """The scenario of a run, written once at its start so the run can be analysed without code."""

    SCHEMA_NAME = "catavs.Scenario"

    scenario_json: str = Field(description="The full scenario as JSON text.")
    name: str = Field(min_length=1)
    catavs_version: str = Field(min_length=1)
    seed: int
    feature_mode: str = Field(min_length=1)

    @field_validator("scenario_json")
    @classmethod
    def _is_json(cls, value: str) -> str:
        try:
            json.loads(value)
        except json.JSONDecodeError as exc:
            raise ValueError(f"scenario_json is not valid JSON: {exc}") from exc
        return value


#: Wall-clock time (``time.time_ns()``, ns since the epoch) the frame was captured (rendered, or
#: read from the device), carried unchanged by every stage down to the command it produced, so the
#: driver measures frame-to-command latency; null from a source that does not stamp its frames.
CaptureNs = Annotated[int | None, Field(ge=0, description="Wall-clock ns (time.time_ns) of the capture of "
                                        "the frame this message comes from; null if not stamped.")]


class StepMessage(CatavsMessage):
    """A catavs message of one control step: its time (simulation time of the step, or the
    capture time in real time) and the step's index. The fields every step message starts with."""

    timestamp: Timestamp
    step: StepIndex


class FeaturesMessage(StepMessage):
    """Visual features of one step: s = (B3, B4) per line, the desired s*, and their error."""

    SCHEMA_NAME = "catavs.Features"

    s: tuple[float, ...] = Field(description="Current features, 2 per line: B3, B4 of each line.")
    s_star: tuple[float, ...] = Field(description="Desired features, same layout as s.")
    error: tuple[float, ...] = Field(description="s - s_star.")
    error_norm: float = Field(ge=0.0, description="Euclidean norm of error.")
    valid: tuple[bool, ...] = Field(description="Per line: was the line measured this step.")
    phase: Literal["teach", "run"] = Field("run", description="'teach': a frame of the desired "
                                           "image (s* being taught); 'run': a control step.")
    covariance: tuple[float, ...] = Field((), description="Per line, cov(s) row-major (4 values: "
                                          "xx, xy, yx, yy); empty when unknown.")
    feature_set: Literal["paper", "sphere"] = Field(
        "paper", description="'paper': s = (B3, B4), 2 per line; 'sphere': the unit normal n, 3 per line "
        "(error: the geodesic log map, see catavs.feature_sets).")

    @model_validator(mode="after")
    def _lengths(self) -> FeaturesMessage:
        if self.feature_set == "sphere":
            n3 = 3 * len(self.valid)
            lengths = {"s": len(self.s), "s_star": len(self.s_star), "error": len(self.error)}
            if any(length != n3 for length in lengths.values()) or self.covariance:
                raise ValueError(f"sphere features need 3 values per line ({n3}) and no covariance; "
                                 f"got lengths {lengths}, covariance {len(self.covariance)}")
            return self
        n = 2 * len(self.valid)
        lengths = {"s": len(self.s), "s_star": len(self.s_star), "error": len(self.error)}
        if self.covariance and len(self.covariance) != 2 * n:
            raise ValueError(f"covariance needs 4 values per line ({2 * n}); got {len(self.covariance)}")
        if any(length != n for length in lengths.values()):
            raise ValueError(
                f"s, s_star and error need 2 values per line ({len(self.valid)} lines in valid, "
                f"so {n}); got lengths {lengths}"
            )
        return self


class DepthEstimateMessage(StepMessage):
    """The online estimates of the lines' distances h (``control.interaction: estimated`` for an
    arm, ``control.h_estimation: online`` for the Pioneer, where h is the line's height), one step."""

    SCHEMA_NAME = "catavs.DepthEstimate"

    h_hat_m: tuple[float, ...] = Field(description="Estimated distance (m) per line.")
    h_sigma_m: tuple[float, ...] = Field(description="Its standard deviation (m), same layout.")
    h_true_m: tuple[float, ...] = Field((), description="Simulation only: the true value, same layout; "
                                        "empty when unknown.")

    @model_validator(mode="after")
    def _lengths(self) -> DepthEstimateMessage:
        k = len(self.h_hat_m)
        if len(self.h_sigma_m) != k or (self.h_true_m and len(self.h_true_m) != k):
            raise ValueError(f"h_sigma_m (and h_true_m) need one value per line ({k}); got "
                             f"{len(self.h_sigma_m)} and {len(self.h_true_m)}")
        return self


class ArmCommandMessage(StepMessage):
    """The 6-DOF velocity command of one step: commanded and applied (after limits) twists.

    The controller publishes it without the applied twist (``applied_*`` null); the plant (the
    simulator) republishes it as executed, with the applied twist."""

    SCHEMA_NAME = "catavs.ArmCommand"

    frame: Literal["camera", "base"] = Field(description="Frame the twists are expressed in.")
    v_x: float
    v_y: float
    v_z: float
    w_x: float
    w_y: float
    w_z: float
    applied_v_x: float | None = None
    applied_v_y: float | None = None
    applied_v_z: float | None = None
    applied_w_x: float | None = None
    applied_w_y: float | None = None
    applied_w_z: float | None = None
    gain: float = Field(description="Control gain lambda.")
    saturated: bool = Field(description="The controller scaled the twist down to its velocity saturation.")
    rank: int = Field(ge=0, description="Rank of the interaction matrix.")
    condition_number: Annotated[float, Field(ge=1.0)] | None = Field(
        description="Condition number of the interaction matrix; null when it is rank-deficient "
        "(infinite condition number, which JSON cannot carry).",
    )
    hold: bool = Field(False, description="A stop request (zero twist): the controller holds, lines lost or "
                       "features stale. The driver stops at once and does not take it as a sign of life.")
    capture_ns: CaptureNs = None
    frame_to_command_ms: float | None = Field(None, ge=0, description="Driver's executed command only: wall-clock "
                                              "ms from the frame's capture to the command's arrival at the driver.")

    TWIST_FIELDS: ClassVar[tuple[str, ...]] = ("v_x", "v_y", "v_z", "w_x", "w_y", "w_z")  # the order of twist_vw
    APPLIED_FIELDS: ClassVar[tuple[str, ...]] = tuple(f"applied_{f}" for f in TWIST_FIELDS)

    @classmethod
    def from_twist(cls, twist_vw, applied_vw=None, **fields) -> ArmCommandMessage:
        """The command of ``twist_vw`` (6,) = (v, w) in ``frame`` (m/s, rad/s), with the applied
        twist (6,) when given; ``fields``: every other field (timestamp, step, frame, gain, ...)."""
        twist = {k: float(x) for k, x in zip(cls.TWIST_FIELDS, _twist6(twist_vw), strict=True)}
        applied = {} if applied_vw is None else dict(zip(cls.APPLIED_FIELDS, map(float, _twist6(applied_vw)),
                                                        strict=True))
        return cls(**twist, **applied, **fields)

    def twist_vw(self) -> np.ndarray:
        """The commanded twist (6,) = (v_x, v_y, v_z, w_x, w_y, w_z), m/s and rad/s, in ``frame``."""
        return np.array([getattr(self, f) for f in self.TWIST_FIELDS])

    def applied_twist_vw(self) -> np.ndarray:
        """The applied twist (6,) as :meth:`twist_vw`; NaN where not applied (the controller's command)."""
        return np.array([getattr(self, f) for f in self.APPLIED_FIELDS], dtype=float)

    def with_applied(self, applied_vw) -> ArmCommandMessage:
        """This command as executed: the applied twist (6,) filled in."""
        return self.model_copy(update=dict(zip(self.APPLIED_FIELDS, map(float, _twist6(applied_vw)), strict=True)))


def _twist6(twist_vw) -> np.ndarray:
    t = np.asarray(twist_vw, dtype=float)
    if t.shape != (6,):
        raise ShapeError(f"a twist (v, w) has shape (6,), got {t.shape}")
    return t


class PioneerCommandMessage(StepMessage):
    """The unicycle command of one Pioneer step, with the line-following estimates behind it."""

    SCHEMA_NAME = "catavs.PioneerCommand"

    v: float = Field(description="Commanded linear velocity, m/s.")
    omega: float = Field(description="Commanded angular velocity, rad/s.")
    applied_v: float | None = Field(None, description="Applied linear velocity (after limits), m/s; "
                                    "null in the controller's command (the plant applies it).")
    applied_omega: float | None = Field(None, description="Applied angular velocity (after limits), "
                                        "rad/s; null in the controller's command.")
    y_hat: float = Field(description="Estimated lateral offset from the line, m.")
    theta_hat: float = Field(description="Estimated heading relative to the line, rad.")
    lateral_error: float = Field(description="Estimated lateral error y_hat - y*, m (what the law regulates).")
    stage: int = Field(ge=0, description="Stage of the theta* strategy: 1 align (|theta| near pi/2), 2 follow.")
    status: str = Field(description="Controller status: 'follow' or 'align'.")
    hold: bool = Field(False, description="A stop request (zero velocities): the controller holds. The driver "
                       "stops at once and does not take it as a sign of life.")
    capture_ns: CaptureNs = None
    frame_to_command_ms: float | None = Field(None, ge=0, description="Driver's executed command only: wall-clock "
                                              "ms from the frame's capture to the command's arrival at the driver.")


class PioneerStateMessage(StepMessage):
    """The true state of the simulated Pioneer."""

    SCHEMA_NAME = "catavs.PioneerState"

    x: float = Field(description="World x, m.")
    y: float = Field(description="World y, m.")
    theta: float = Field(description="Heading, rad.")
    distance_travelled: float = Field(ge=0.0, description="Path length so far, m.")


class ArmStateMessage(StepMessage):
    """The true state of the simulated arm and its distance to the goal pose."""

    SCHEMA_NAME = "catavs.ArmState"

    joint_positions: tuple[float, ...] = Field(description="rad (m for prismatic joints).")
    joint_velocities: tuple[float, ...] = Field(description="rad/s (m/s for prismatic joints).")
    translation_error_m: float = Field(ge=0.0)
    rotation_error_deg: float = Field(ge=0.0)

    @model_validator(mode="after")
    def _lengths(self) -> ArmStateMessage:
        if len(self.joint_positions) != len(self.joint_velocities):
            raise ValueError(
                f"joint_positions and joint_velocities differ in length: "
                f"{len(self.joint_positions)} != {len(self.joint_velocities)}"
            )
        return self


# --- foxglove.PoseInFrame -------------------------------------------------------------------------


class Vector3(Model):
    """A 3-vector (Foxglove ``Vector3``)."""

    x: float
    y: float
    z: float


class Quaternion(Model):
    """A unit quaternion, scalar last (Foxglove ``Quaternion``)."""

    x: float
    y: float
    z: float
    w: float

    @model_validator(mode="after")
    def _unit(self) -> Quaternion:
        norm = float(np.sqrt(self.x**2 + self.y**2 + self.z**2 + self.w**2))
        if abs(norm - 1.0) > _QUATERNION_NORM_TOL:
            raise ValueError(f"quaternion must have unit norm, got norm {norm!r}")
        return self


class Pose(Model):
    """A position and orientation (Foxglove ``Pose``)."""

    position: Vector3
    orientation: Quaternion


class PoseInFrame(FoxgloveMessage):
    """A pose expressed in frame ``frame_id`` (Foxglove's well-known ``foxglove.PoseInFrame``).

    In catavs terms the message holds ``T_frame_x``: the pose of x (the topic says which: camera,
    target or robot) in frame ``frame_id``. ``timestamp`` is simulation time for sim runs.
    """

    SCHEMA_NAME = "foxglove.PoseInFrame"

    timestamp: Timestamp
    frame_id: str
    pose: Pose

    @classmethod
    def from_matrix(cls, T_frame_x: np.ndarray, frame_id: str, time_ns: int) -> PoseInFrame:
        """The PoseInFrame of a 4x4 pose ``T_frame_x`` at ``time_ns`` (:func:`pose_from_matrix`)."""
        return cls(timestamp=Timestamp.from_ns(time_ns), frame_id=frame_id,
                   pose=pose_from_matrix(T_frame_x))

    def to_matrix(self) -> np.ndarray:
        """The 4x4 pose ``T_frame_x`` this message holds, shape (4, 4)."""
        return matrix_from_pose(self.pose)


def pose_from_matrix(T_a_b: np.ndarray) -> Pose:
    """A Foxglove :class:`Pose` (position, quaternion xyzw) of a homogeneous pose ``T_a_b``.

    Parameters: T_a_b, array shape (4, 4): a rigid transform (orthonormal rotation, det +1, last row
    ``[0, 0, 0, 1]``, tolerance 1e-6). Returns: Pose with ``position = t`` and ``orientation`` the
    unit quaternion of ``R`` (scalar last, as Foxglove and scipy order it).
    Raises ShapeError for a wrong shape, ValueError for a matrix that is not a rigid transform.
    """
    T = np.asarray(T_a_b, dtype=float)
    if T.shape != (4, 4):
        raise ShapeError(f"T_a_b: expected shape (4, 4), got {T.shape}")
    R = T[:3, :3]
    # np.allclose(a, b, atol=_ROTATION_TOL) written out (|a - b| <= atol + rtol |b|, rtol 1e-5 as
    # its default; NaN and inf fail as there): the same test without its ~20 us of overhead a call
    if (
        not (np.abs(T[3] - _LAST_ROW) <= _LAST_ROW_TOL).all()
        or not (np.abs(R.T @ R - _EYE3) <= _EYE3_TOL).all()
        or np.linalg.det(R) <= 0.0
    ):
        raise ValueError(
            "T_a_b is not a rigid transform (rotation not orthonormal or bad last row)"
        )
    q_xyzw = Rotation.from_matrix(R).as_quat()
    t = T[:3, 3]
    return Pose(
        position=Vector3(x=float(t[0]), y=float(t[1]), z=float(t[2])),
        orientation=Quaternion(
            x=float(q_xyzw[0]), y=float(q_xyzw[1]), z=float(q_xyzw[2]), w=float(q_xyzw[3])
        ),
    )


def matrix_from_pose(pose: Pose) -> np.ndarray:
    """The homogeneous pose, shape (4, 4), of a Foxglove :class:`Pose` (inverse of
    :func:`pose_from_matrix`)."""
    q = pose.orientation
    T = np.eye(4)
    T[:3, :3] = Rotation.from_quat([q.x, q.y, q.z, q.w]).as_matrix()
    T[:3, 3] = [pose.position.x, pose.position.y, pose.position.z]
    return T


ALL_MESSAGES: list[type[Message]] = [
    ScenarioMessage,
    FeaturesMessage,
    DepthEstimateMessage,
    ArmCommandMessage,
    ArmStateMessage,
    PioneerCommandMessage,
    PioneerStateMessage,
    PoseInFrame,
]
"""Every message class with a schema: what generate.py writes and the tests check."""
