"""Message schemas: frozen, closed, finite, versioned, JSON round trips, generated files in sync."""

from __future__ import annotations

import base64
import json
import math
from typing import Any, ClassVar

import numpy as np
import pytest
from pydantic import BaseModel, ValidationError
from scipy.spatial.transform import Rotation

from catavs.errors import ShapeError
from catavs.schemas import (
    ALL_MESSAGES,
    ArmCommandMessage,
    ArmStateMessage,
    Base64Bytes,
    CatavsMessage,
    DepthEstimateMessage,
    FeaturesMessage,
    FoxgloveMessage,
    Message,
    PioneerCommandMessage,
    PioneerStateMessage,
    PoseInFrame,
    ScenarioMessage,
    Timestamp,
    matrix_from_pose,
    pose_from_matrix,
)
from catavs.schemas.generate import COMMENT, JSON_DIR, check_schemas, schema_json, write_schemas
from catavs.schemas.pipeline import (
    ControllerStatus,
    Dots,
    EdgeSites,
    FeatureEstimate,
    FrameInfo,
    RunEnd,
    View,
    Watchdog,
)
from catavs.schemas.runtime import (
    MESSAGE_REGISTRY,
    CameraInfo,
    CompressedImage,
    FrameTransform,
    Log,
    RawImage,
    ServiceStatus,
)

TS = {"sec": 12, "nsec": 345_000_000}

SAMPLES: dict[type[Message], dict[str, Any]] = {
    ScenarioMessage: {
        "scenario_json": json.dumps({"name": "arm_4_lines", "lines": 4}),
        "name": "arm_4_lines",
        "catavs_version": "0.1.0",
        "seed": 7,
        "feature_mode": "exact",
    },
    FeaturesMessage: {
        "timestamp": TS,
        "step": 3,
        "s": [0.1, -0.2, 0.3, 0.4],
        "s_star": [0.0, -0.1, 0.2, 0.5],
        "error": [0.1, -0.1, 0.1, -0.1],
        "error_norm": 0.2,
        "valid": [True, False],
    },
    DepthEstimateMessage: {
        "timestamp": TS,
        "step": 3,
        "h_hat_m": [1.2, 0.8],
        "h_sigma_m": [0.01, 0.02],
        "h_true_m": [1.19, 0.81],
    },
    ArmCommandMessage: {
        "timestamp": TS,
        "step": 3,
        "frame": "camera",
        "v_x": 0.01, "v_y": -0.02, "v_z": 0.03, "w_x": 0.1, "w_y": -0.2, "w_z": 0.3,
        "applied_v_x": 0.01, "applied_v_y": -0.02, "applied_v_z": 0.03,
        "applied_w_x": 0.1, "applied_w_y": -0.2, "applied_w_z": 0.25,
        "gain": 0.5,
        "saturated": True,
        "rank": 6,
        "condition_number": 12.5,
    },
    PioneerCommandMessage: {
        "timestamp": TS, "step": 3, "v": 0.3, "omega": -0.1, "applied_v": 0.3,
        "applied_omega": -0.1, "y_hat": 0.05, "theta_hat": 0.02, "lateral_error": 0.04,
        "stage": 1, "status": "tracking",
    },
    PioneerStateMessage: {
        "timestamp": TS, "step": 3, "x": 1.0, "y": -0.5, "theta": 0.7, "distance_travelled": 2.5,
    },
    ArmStateMessage: {
        "timestamp": TS, "step": 3,
        "joint_positions": [0.1, 0.2, 0.3, 0.4, 0.5, 0.6],
        "joint_velocities": [0.0, -0.1, 0.0, 0.1, 0.0, 0.2],
        "translation_error_m": 0.01,
        "rotation_error_deg": 1.5,
    },
    PoseInFrame: {
        "timestamp": TS,
        "frame_id": "world",
        "pose": {
            "position": {"x": 0.1, "y": 0.2, "z": 0.3},
            "orientation": {"x": 0.0, "y": 0.0, "z": math.sqrt(0.5), "w": math.sqrt(0.5)},
        },
    },
    RawImage: {
        "timestamp": TS, "frame_id": "camera", "width": 4, "height": 2, "encoding": "mono8", "step": 4,
        "data": base64.b64encode(bytes(range(250, 256)) + b"\xfb\xff").decode(),
    },
    CompressedImage: {
        "timestamp": TS, "frame_id": "camera", "format": "png",
        "data": base64.b64encode(b"\x89PNG\r\n\x1a\n" + b"\x00" * 8).decode(),
    },
    Log: {"timestamp": TS, "level": 2, "message": "started", "name": "tracker", "file": "me.py", "line": 12},
    FrameTransform: {
        "timestamp": TS, "parent_frame_id": "world", "child_frame_id": "camera",
        "translation": {"x": 0.1, "y": 0.2, "z": 0.3}, "rotation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0},
    },
    CameraInfo: {"xi": 1.0, "K": [161.0, 0.0, 300.0, 0.0, -161.0, 270.0, 0.0, 0.0, 1.0], "width": 640,
                 "height": 480, "max_view_angle_deg": 180.0},
    EdgeSites: {"timestamp": TS, "step": 3, "phase": "run", "counts": [2, 1], "u_px": [10.5, 11.5, 200.25],
                "v_px": [20.0, 21.0, 30.5], "n": [0.1, 0.2, 0.97, 0.0, 0.0, 0.0], "valid": [True, False],
                "status": ["tracked", "lost"]},
    View: {"timestamp": TS, "step": 0, "phase": "teach",
           "T_camera_scene": {"position": {"x": 0.0, "y": 0.1, "z": 1.0},
                              "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}}},
    FrameInfo: {"timestamp": TS, "step": 0, "phase": "run", "init_s": [0.5, -0.25], "init_marks_px": []},
    Dots: {"timestamp": TS, "step": 1, "phase": "run", "u_px": [10.5, 0.0], "v_px": [3.25, 0.0],
           "found": [True, False]},
    FeatureEstimate: {"timestamp": TS, "step": 2, "phase": "run", "s": [0.5, -0.25], "valid": [True],
                      "covariance": [1e-6, 0.0, 0.0, 2e-6]},
    ControllerStatus: {"timestamp": TS, "step": 2, "phase": "run", "mode": "servo", "error_norm": 0.5,
                       "gain": 0.1, "converged": False, "status": "running"},
    RunEnd: {"timestamp": TS, "steps": 10, "converged": True, "status": "converged",
             "final_feature_error": 0.003, "frame_to_command_p50_ms": 18.5, "frame_to_command_p99_ms": 30.0,
             "commanded_frames": 9, "stale_commands": 1},
    Watchdog: {"timestamp": TS, "step": 12, "state": "stopped", "reason": "no command for 240 ms",
               "command_age_s": 0.24, "wall_time_ns": 1_797_000_000_000_000_000},
    ServiceStatus: {"name": "tracker", "counters": {"received": 10, "dropped_bad_json": 2}, "state": "running"},
}

messages = pytest.mark.parametrize("cls", list(MESSAGE_REGISTRY.values()), ids=lambda c: c.SCHEMA_NAME)


def _float_paths(obj: Any, prefix: tuple = ()) -> list[tuple]:
    """Paths to every float leaf of a nested dict/list sample."""
    if isinstance(obj, dict):
        return [p for k, v in obj.items() for p in _float_paths(v, (*prefix, k))]
    if isinstance(obj, list):
        return [p for i, v in enumerate(obj) for p in _float_paths(v, (*prefix, i))]
    return [prefix] if isinstance(obj, float) else []


def _replaced(obj: Any, path: tuple, value: Any) -> Any:
    obj = json.loads(json.dumps(obj))
    target = obj
    for key in path[:-1]:
        target = target[key]
    target[path[-1]] = value
    return obj


def test_every_message_has_a_sample_and_a_unique_schema_name():
    assert set(SAMPLES) == set(MESSAGE_REGISTRY.values())
    names = [cls.SCHEMA_NAME for cls in ALL_MESSAGES]
    assert len(set(names)) == len(names)
    assert all(name.startswith(("catavs.", "foxglove.")) for name in names)


@messages
def test_frozen(cls):
    msg = cls.model_validate(SAMPLES[cls])
    field = next(iter(cls.model_fields))
    with pytest.raises(ValidationError):
        setattr(msg, field, getattr(msg, field))
    nested = [v for v in msg.__dict__.values() if isinstance(v, BaseModel)]
    for part in nested:
        with pytest.raises(ValidationError):
            setattr(part, next(iter(type(part).model_fields)), None)
    for name, value in msg.__dict__.items():
        assert not isinstance(value, list), "sequences must be immutable tuples"
        # the mapping fields (ServiceStatus.counters and .figures, JSON objects) stay dicts: known
        # limitation, pydantic cannot serialise a read-only mapping proxy
        assert not isinstance(value, dict) or (cls, name) in ((ServiceStatus, "counters"), (ServiceStatus, "figures"))


@messages
def test_rejects_extra_fields(cls):
    with pytest.raises(ValidationError, match="extra"):
        cls.model_validate({**SAMPLES[cls], "bogus": 1})


def test_rejects_extra_nested_fields():
    sample = _replaced(SAMPLES[PoseInFrame], ("pose", "position", "w"), 1.0)
    with pytest.raises(ValidationError, match="extra"):
        PoseInFrame.model_validate(sample)
    with pytest.raises(ValidationError, match="extra"):
        FeaturesMessage.model_validate(_replaced(SAMPLES[FeaturesMessage], ("timestamp", "ns"), 1))


@messages
@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf], ids=["nan", "inf", "-inf"])
def test_rejects_non_finite_floats(cls, bad):
    paths = _float_paths(SAMPLES[cls])
    if cls in (ScenarioMessage, RawImage, CompressedImage, Log, ServiceStatus):  # no float field
        assert paths == []
        return
    assert paths, f"{cls.__name__} sample has no float field"
    for path in paths:
        with pytest.raises(ValidationError, match="finite"):
            cls.model_validate(_replaced(SAMPLES[cls], path, bad))


@messages
def test_json_round_trip(cls):
    msg = cls.model_validate(SAMPLES[cls])
    text = msg.model_dump_json()
    back = cls.model_validate_json(text)
    assert back == msg
    assert cls.model_validate(json.loads(text)) == msg


@messages
def test_version(cls):
    msg = cls.model_validate(SAMPLES[cls])
    if issubclass(cls, CatavsMessage):
        assert msg.schema_version == cls.SCHEMA_VERSION == 1
        assert json.loads(msg.model_dump_json())["schema_version"] == 1
        with pytest.raises(ValidationError):
            cls.model_validate({**SAMPLES[cls], "schema_version": 2})
    else:
        assert issubclass(cls, FoxgloveMessage)
        assert "schema_version" not in cls.model_fields


def test_version_mismatch_fails_at_class_creation():
    with pytest.raises(TypeError, match="SCHEMA_VERSION"):

        class Bad(CatavsMessage):
            SCHEMA_NAME = "catavs.Bad"
            SCHEMA_VERSION = 2


def test_validators_check_lengths_and_ranges():
    with pytest.raises(ValidationError, match="2 values per line"):
        FeaturesMessage.model_validate({**SAMPLES[FeaturesMessage], "valid": [True]})
    with pytest.raises(ValidationError, match="differ in length"):
        ArmStateMessage.model_validate({**SAMPLES[ArmStateMessage], "joint_velocities": [0.0]})
    with pytest.raises(ValidationError, match="not valid JSON"):
        ScenarioMessage.model_validate({**SAMPLES[ScenarioMessage], "scenario_json": "{"})
    with pytest.raises(ValidationError, match="unit norm"):
        PoseInFrame.model_validate(
            _replaced(SAMPLES[PoseInFrame], ("pose", "orientation", "w"), 2.0)
        )
    with pytest.raises(ValidationError):
        ArmCommandMessage.model_validate({**SAMPLES[ArmCommandMessage], "frame": "tool"})
    rank_deficient = {**SAMPLES[ArmCommandMessage], "rank": 5, "condition_number": None}
    assert ArmCommandMessage.model_validate(rank_deficient).condition_number is None


def test_timestamp_ns_round_trip():
    for ns in [0, 1, 999_999_999, 1_000_000_000, 1_712_345_678_901_234_567 // 1000]:
        ts = Timestamp.from_ns(ns)
        assert ts.to_ns() == ns and 0 <= ts.nsec < 1_000_000_000
    with pytest.raises(ValueError):
        Timestamp.from_ns(-1)
    with pytest.raises(TypeError):
        Timestamp.from_ns(1.5)  # type: ignore[arg-type]
    with pytest.raises(ValidationError):
        Timestamp(sec=0, nsec=1_000_000_000)


# --- Base64Bytes ---------------------------------------------------------------------------------


class _Blob(Message):
    SCHEMA_NAME: ClassVar[str] = "catavs.test.Blob"
    data: Base64Bytes


def test_base64_bytes_is_standard_base64():
    raw = b"\xfb\xff\xbf\xfb\xef\xff"  # standard base64 "+/+/++//", url-safe would be "-_-_--__"
    blob = _Blob(data=raw)
    encoded = json.loads(blob.model_dump_json())["data"]
    assert encoded == base64.b64encode(raw).decode() == "+/+/++//"
    assert "+" in encoded and "/" in encoded
    assert blob.model_dump()["data"] == raw  # python mode keeps bytes
    assert _Blob.model_validate_json(blob.model_dump_json()) == blob
    padded = _Blob(data=b"\xfb\xff")
    assert json.loads(padded.model_dump_json())["data"] == "+/8="
    assert _Blob.model_validate_json(padded.model_dump_json()).data == b"\xfb\xff"


def test_base64_bytes_schema_and_bad_input():
    prop = _Blob.model_json_schema()["properties"]["data"]
    assert {k: v for k, v in prop.items() if k != "title"} == {
        "type": "string",
        "contentEncoding": "base64",
    }
    assert "format" not in prop  # not pydantic's base64url
    assert _Blob.model_json_schema(mode="serialization")["properties"]["data"] == prop
    with pytest.raises(ValidationError, match="base64"):
        _Blob.model_validate_json('{"data": "-_-_"}')  # url-safe alphabet is rejected
    with pytest.raises(ValidationError):
        _Blob(data=12)  # type: ignore[arg-type]


# --- PoseInFrame ---------------------------------------------------------------------------------


def test_pose_in_frame_shape_is_foxglove():
    msg = PoseInFrame.model_validate(SAMPLES[PoseInFrame])
    assert PoseInFrame.SCHEMA_NAME == "foxglove.PoseInFrame"
    data = json.loads(msg.model_dump_json())
    assert set(data) == {"timestamp", "frame_id", "pose"}
    assert set(data["timestamp"]) == {"sec", "nsec"}
    assert set(data["pose"]) == {"position", "orientation"}
    assert set(data["pose"]["position"]) == {"x", "y", "z"}
    assert set(data["pose"]["orientation"]) == {"x", "y", "z", "w"}


def test_pose_in_frame_matrix_round_trip():
    rng = np.random.default_rng(20080601)
    for _ in range(50):
        T = np.eye(4)
        T[:3, :3] = Rotation.random(random_state=rng).as_matrix()
        T[:3, 3] = rng.normal(scale=2.0, size=3)
        msg = PoseInFrame.from_matrix(T, frame_id="world", time_ns=1_234_567_890)
        assert msg.timestamp.to_ns() == 1_234_567_890
        np.testing.assert_allclose(msg.to_matrix(), T, rtol=0, atol=1e-12)
        back = PoseInFrame.model_validate_json(msg.model_dump_json())
        np.testing.assert_allclose(matrix_from_pose(back.pose), T, rtol=0, atol=1e-12)
    identity = pose_from_matrix(np.eye(4)).orientation
    assert (identity.x, identity.y, identity.z, identity.w) == (0.0, 0.0, 0.0, 1.0)


def test_pose_from_matrix_rejects_bad_input():
    with pytest.raises(ShapeError, match=r"\(3, 3\)"):
        pose_from_matrix(np.eye(3))
    scaled = np.eye(4)
    scaled[:3, :3] *= 2.0
    with pytest.raises(ValueError, match="rigid"):
        pose_from_matrix(scaled)
    reflected = np.diag([1.0, 1.0, -1.0, 1.0])
    with pytest.raises(ValueError, match="rigid"):
        pose_from_matrix(reflected)


# --- generated files -----------------------------------------------------------------------------


def test_json_files_are_in_sync(tmp_path):
    fresh = write_schemas(tmp_path)
    assert sorted(p.name for p in JSON_DIR.glob("*.json")) == sorted(p.name for p in fresh), (
        "schemas/json out of date: run python -m catavs.schemas.generate"
    )
    for path in fresh:
        assert (JSON_DIR / path.name).read_text(encoding="utf-8") == path.read_text(
            encoding="utf-8"
        ), f"{path.name} out of date: run python -m catavs.schemas.generate"
    assert check_schemas() == []


@messages
def test_json_files_carry_comment_and_match_schema_json(cls):
    on_disk = json.loads((JSON_DIR / f"{cls.SCHEMA_NAME}.json").read_text(encoding="utf-8"))
    assert on_disk["$comment"] == COMMENT
    assert on_disk == schema_json(cls)
    assert on_disk["additionalProperties"] is False


def test_check_schemas_reports_stale_and_edited_files(tmp_path):
    write_schemas(tmp_path)
    (tmp_path / "catavs.Old.json").write_text("{}")
    edited = tmp_path / "catavs.Features.json"
    edited.write_text(edited.read_text().replace("Control step", "Edited step"))
    assert check_schemas(tmp_path) == ["catavs.Old.json", "catavs.Features.json"]
    write_schemas(tmp_path)
    assert check_schemas(tmp_path) == []
