"""Messages of the distributed runtime, and the registry of every message class by schema name.

Foxglove's well-known schemas keep Foxglove's exact field shape (``foxglove.RawImage``,
``foxglove.CompressedImage``, ``foxglove.Log``, ``foxglove.FrameTransform``); catavs' own carry a
``schema_version``. Binary data is standard base64 in JSON (:data:`~.base.Base64Bytes`). Sizes are
checked: an image's ``data`` holds ``step * height`` bytes, per-line arrays agree with their
counts, a camera matrix has 9 entries.

:data:`MESSAGE_REGISTRY` maps ``SCHEMA_NAME`` to class for these and the simulation messages
(:data:`.sim.ALL_MESSAGES`); the runtime decodes and records by it.
"""

from __future__ import annotations

from enum import IntEnum
from typing import Annotated, ClassVar, Literal

from pydantic import Field, model_validator

from .base import Base64Bytes, CatavsMessage, FoxgloveMessage, Message, Timestamp
from .pipeline import PIPELINE_MESSAGES
from .sim import ALL_MESSAGES, Quaternion, Vector3

__all__ = [
    "MESSAGE_REGISTRY",
    "RUNTIME_MESSAGES",
    "CameraInfo",
    "CompressedImage",
    "FrameTransform",
    "Log",
    "LogLevel",
    "RawImage",
    "ServiceStatus",
]

UInt32 = Annotated[int, Field(ge=0, le=2**32 - 1)]

BYTES_PER_PIXEL: dict[str, int] = {
    "mono8": 1, "8UC1": 1, "bayer_bggr8": 1, "bayer_gbrg8": 1, "bayer_grbg8": 1, "bayer_rggb8": 1,
    "mono16": 2, "16UC1": 2, "uyvy": 2, "yuv422": 2, "yuyv": 2, "yuv422_yuy2": 2,
    "rgb8": 3, "bgr8": 3, "8UC3": 3, "rgba8": 4, "bgra8": 4, "32FC1": 4,
}
"""Foxglove's raw image encodings and their bytes per pixel."""

RawEncoding = Literal[
    "mono8", "8UC1", "bayer_bggr8", "bayer_gbrg8", "bayer_grbg8", "bayer_rggb8", "mono16", "16UC1",
    "uyvy", "yuv422", "yuyv", "yuv422_yuy2", "rgb8", "bgr8", "8UC3", "rgba8", "bgra8", "32FC1",
]

_MAGIC = {"jpeg": (b"\xff\xd8\xff",), "png": (b"\x89PNG\r\n\x1a\n",), "webp": (b"RIFF",)}


class RawImage(FoxgloveMessage):
    """An uncompressed image (``foxglove.RawImage``): ``height`` rows of ``step`` bytes."""

    SCHEMA_NAME = "foxglove.RawImage"
    BINARY_FIELD: ClassVar[str] = "data"  # travels as raw bytes after a JSON header (catavs.runtime.wire)

    timestamp: Timestamp
    frame_id: str
    width: UInt32
    height: UInt32
    encoding: RawEncoding
    step: UInt32 = Field(description="Byte length of a single row.")
    data: Base64Bytes

    @model_validator(mode="after")
    def _sizes(self) -> RawImage:
        row = self.width * BYTES_PER_PIXEL[self.encoding]
        if self.step < row:
            raise ValueError(f"step {self.step} is shorter than a {self.width} px {self.encoding} "
                             f"row ({row} bytes)")
        if len(self.data) != self.step * self.height:
            raise ValueError(f"data has {len(self.data)} bytes, expected step * height = "
                             f"{self.step} * {self.height} = {self.step * self.height}")
        return self


class CompressedImage(FoxgloveMessage):
    """A JPEG, PNG or WebP image (``foxglove.CompressedImage``); ``data`` must start with the
    format's magic bytes."""

    SCHEMA_NAME = "foxglove.CompressedImage"
    BINARY_FIELD: ClassVar[str] = "data"  # travels as raw bytes after a JSON header (catavs.runtime.wire)

    timestamp: Timestamp
    frame_id: str
    data: Base64Bytes
    format: Literal["jpeg", "png", "webp"]

    @model_validator(mode="after")
    def _magic(self) -> CompressedImage:
        if not self.data.startswith(_MAGIC[self.format]):
            raise ValueError(f"data does not start with the magic bytes of a {self.format} image")
        return self


class LogLevel(IntEnum):
    """Foxglove's log levels (``foxglove.LogLevel``)."""

    UNKNOWN = 0
    DEBUG = 1
    INFO = 2
    WARNING = 3
    ERROR = 4
    FATAL = 5


class Log(FoxgloveMessage):
    """A log line (``foxglove.Log``); ``name`` is the process or service name."""

    SCHEMA_NAME = "foxglove.Log"

    timestamp: Timestamp
    level: LogLevel
    message: str
    name: str
    file: str
    line: UInt32


class FrameTransform(FoxgloveMessage):
    """``T_parent_child`` (``foxglove.FrameTransform``): the pose of ``child_frame_id`` in
    ``parent_frame_id``; rotation is a unit quaternion, scalar last."""

    SCHEMA_NAME = "foxglove.FrameTransform"

    timestamp: Timestamp
    parent_frame_id: str
    child_frame_id: str
    translation: Vector3
    rotation: Quaternion


class CameraInfo(CatavsMessage):
    """Calibration of a central catadioptric camera (unified model, see ``catavs.camera``)."""

    SCHEMA_NAME = "catavs.CameraInfo"

    xi: float = Field(ge=0.0, description="Mirror parameter xi of the unified model (above 1 for some calibrated "
                      "cameras, see catavs.camera).")
    K: tuple[float, ...] = Field(min_length=9, max_length=9,
                                 description="3x3 collineation K = Kc M, row-major, pixels.")
    width: UInt32 = Field(gt=0, description="Image width, px.")
    height: UInt32 = Field(gt=0, description="Image height, px.")
    max_view_angle_deg: float = Field(gt=0.0, le=180.0,
                                      description="Largest angle between a ray and the mirror axis.")
    distortion: tuple[float, float, float, float] = Field(
        (0.0, 0.0, 0.0, 0.0), description="Radial-tangential lens distortion (k1, k2, p1, p2) on the normalised plane, "
        "as OpenCV omnidir and Kalibr omni-radtan apply it; zeros: none.")


class ServiceStatus(CatavsMessage):
    """Counters and state of a runtime service, published under ``catavs/@control/status/<name>``."""

    SCHEMA_NAME = "catavs.ServiceStatus"

    name: str = Field(min_length=1)
    counters: dict[str, Annotated[int, Field(ge=0)]]
    state: str = Field(min_length=1, description="e.g. 'running', 'stopped'.")
    figures: dict[str, float] = Field(default_factory=dict, description="Measured figures the service reports "
                                      "(e.g. the driver's frame_to_command_ms_p50/p99, a compile time).")


RUNTIME_MESSAGES: list[type[Message]] = [
    RawImage, CompressedImage, Log, FrameTransform, CameraInfo, ServiceStatus, *PIPELINE_MESSAGES,
]
"""The message classes this module defines."""

MESSAGE_REGISTRY: dict[str, type[Message]] = {
    cls.SCHEMA_NAME: cls for cls in [*ALL_MESSAGES, *RUNTIME_MESSAGES]
}
"""Every message class with a schema, by ``SCHEMA_NAME``."""

if len(MESSAGE_REGISTRY) != len(ALL_MESSAGES) + len(RUNTIME_MESSAGES):  # pragma: no cover
    raise TypeError("two message classes share a SCHEMA_NAME")
