"""Message schemas of catavs: frozen, closed, versioned pydantic models.

``base`` holds the base classes and shared field types, ``sim`` the messages a simulation run
writes, ``runtime`` those of the distributed runtime (images, logs, transforms, camera info, edge
sites, service status) and ``MESSAGE_REGISTRY``, every message class by schema name.
``python -m catavs.schemas.generate`` writes their JSON Schemas into ``schemas/json/`` (checked in
sync by tests/test_schemas.py); ``catavs.schemas.generate.schema_json`` is the schema a recording
stores with each channel.
"""

from .base import Base64Bytes, CatavsMessage, FoxgloveMessage, Message, Model, Timestamp
from .pipeline import ControllerStatus, Dots, EdgeSites, FeatureEstimate, FrameInfo, RunEnd, View, Watchdog
from .runtime import (
    MESSAGE_REGISTRY,
    RUNTIME_MESSAGES,
    CameraInfo,
    CompressedImage,
    FrameTransform,
    Log,
    LogLevel,
    RawImage,
    ServiceStatus,
)
from .sim import (
    ALL_MESSAGES,
    ArmCommandMessage,
    ArmStateMessage,
    DepthEstimateMessage,
    FeaturesMessage,
    PioneerCommandMessage,
    PioneerStateMessage,
    Pose,
    PoseInFrame,
    Quaternion,
    ScenarioMessage,
    Vector3,
    matrix_from_pose,
    pose_from_matrix,
)

__all__ = [
    "ControllerStatus",
    "Dots",
    "FeatureEstimate",
    "FrameInfo",
    "RunEnd",
    "Watchdog",
    "View",
    "ALL_MESSAGES",
    "MESSAGE_REGISTRY",
    "RUNTIME_MESSAGES",
    "CameraInfo",
    "CompressedImage",
    "EdgeSites",
    "FrameTransform",
    "Log",
    "LogLevel",
    "RawImage",
    "ServiceStatus",
    "ArmCommandMessage",
    "ArmStateMessage",
    "Base64Bytes",
    "CatavsMessage",
    "DepthEstimateMessage",
    "FeaturesMessage",
    "FoxgloveMessage",
    "Message",
    "Model",
    "PioneerCommandMessage",
    "PioneerStateMessage",
    "Pose",
    "PoseInFrame",
    "Quaternion",
    "ScenarioMessage",
    "Timestamp",
    "Vector3",
    "matrix_from_pose",
    "pose_from_matrix",
]
