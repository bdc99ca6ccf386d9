"""Foxglove's well-known schemas a viewer needs to see the servo: a 3-D scene, transforms, image
annotations and a camera calibration, with Foxglove's exact field names and shapes.

``foxglove.SceneUpdate`` (entities made of lines, arrows, spheres, texts), ``foxglove.FrameTransforms``
(several ``foxglove.FrameTransform`` at once), ``foxglove.ImageAnnotations`` (points, circles, texts
in image pixels, origin at the top-left corner of the top-left pixel) and
``foxglove.CameraCalibration``. Every field Foxglove's published JSON schema requires is present
(empty arrays by default), so each message validates against those schemas (tests/data).

These are frozen, closed pydantic models like every catavs message; the JSON schema a channel
carries is generated from them (:func:`catavs.schemas.generate.schema_json`). They are not in
:data:`catavs.schemas.runtime.MESSAGE_REGISTRY`: they are derived from the pipeline's messages by
:mod:`catavs.view.scene`, never sent by a service; :data:`VIEW_MESSAGES` lists them.
"""

from __future__ import annotations

from enum import IntEnum
from typing import Annotated

from pydantic import Field

from catavs.schemas.base import FoxgloveMessage, Model, Timestamp
from catavs.schemas.runtime import FrameTransform
from catavs.schemas.sim import Pose, Vector3

__all__ = [
    "VIEW_MESSAGES", "ArrowPrimitive", "CameraCalibration", "CircleAnnotation", "Color", "Duration",
    "FrameTransforms", "ImageAnnotations", "KeyValuePair", "LinePrimitive", "LineType", "Point2",
    "Point3", "PointsAnnotation", "PointsType", "SceneEntity", "SceneEntityDeletion", "SceneUpdate",
    "SpherePrimitive", "TextAnnotation", "TextPrimitive",
]

Unit = Annotated[float, Field(ge=0.0, le=1.0)]
UInt32 = Annotated[int, Field(ge=0, le=2**32 - 1)]


class Color(Model):
    """RGBA, each in [0, 1] (``foxglove.Color``)."""

    r: Unit
    g: Unit
    b: Unit
    a: Unit = 1.0


class Point2(Model):
    """Image point, px (``foxglove.Point2``)."""

    x: float
    y: float


class Point3(Model):
    """3-D point, m (``foxglove.Point3``)."""

    x: float
    y: float
    z: float


class Duration(Model):
    """A duration (``duration``); zero: forever."""

    sec: int = 0
    nsec: Annotated[int, Field(ge=0, le=999_999_999)] = 0


class KeyValuePair(Model):
    """``foxglove.KeyValuePair``."""

    key: str
    value: str


class LineType(IntEnum):
    """``foxglove.LineType``."""

    LINE_STRIP = 0
    LINE_LOOP = 1
    LINE_LIST = 2


class LinePrimitive(Model):
    """Segments or a polyline in the entity's frame (``foxglove.LinePrimitive``)."""

    type: LineType
    pose: Pose
    thickness: float = Field(ge=0.0)
    scale_invariant: bool = True
    points: tuple[Point3, ...]
    color: Color
    colors: tuple[Color, ...] = ()
    indices: tuple[UInt32, ...] = ()


class ArrowPrimitive(Model):
    """An arrow along +x of ``pose`` (``foxglove.ArrowPrimitive``)."""

    pose: Pose
    shaft_length: float
    shaft_diameter: float
    head_length: float
    head_diameter: float
    color: Color


class SpherePrimitive(Model):
    """An ellipsoid (``foxglove.SpherePrimitive``)."""

    pose: Pose
    size: Vector3
    color: Color


class TextPrimitive(Model):
    """A label (``foxglove.TextPrimitive``)."""

    pose: Pose
    billboard: bool = True
    font_size: float = 12.0
    scale_invariant: bool = True
    color: Color
    text: str


class SceneEntity(Model):
    """A visual element whose primitives share ``frame_id`` (``foxglove.SceneEntity``); an entity
    replaces any earlier one of the same ``id`` on the topic."""

    timestamp: Timestamp
    frame_id: str
    id: str
    lifetime: Duration = Duration()
    frame_locked: bool = True
    metadata: tuple[KeyValuePair, ...] = ()
    arrows: tuple[ArrowPrimitive, ...] = ()
    cubes: tuple[()] = ()
    spheres: tuple[SpherePrimitive, ...] = ()
    cylinders: tuple[()] = ()
    lines: tuple[LinePrimitive, ...] = ()
    triangles: tuple[()] = ()
    texts: tuple[TextPrimitive, ...] = ()
    models: tuple[()] = ()


class SceneEntityDeletion(Model):
    """``foxglove.SceneEntityDeletion``: type 0 the entity ``id``, 1 all of the topic's."""

    timestamp: Timestamp
    type: Annotated[int, Field(ge=0, le=1)]
    id: str


class SceneUpdate(FoxgloveMessage):
    """Entities to add or replace and to delete in a 3-D scene (``foxglove.SceneUpdate``)."""

    SCHEMA_NAME = "foxglove.SceneUpdate"

    deletions: tuple[SceneEntityDeletion, ...] = ()
    entities: tuple[SceneEntity, ...] = ()


class FrameTransforms(FoxgloveMessage):
    """Several ``T_parent_child`` at once (``foxglove.FrameTransforms``)."""

    SCHEMA_NAME = "foxglove.FrameTransforms"

    transforms: tuple[FrameTransform, ...]


class PointsType(IntEnum):
    """``foxglove.PointsAnnotationType``."""

    UNKNOWN = 0
    POINTS = 1
    LINE_LOOP = 2
    LINE_STRIP = 3
    LINE_LIST = 4


class PointsAnnotation(Model):
    """Points or a polyline on an image, px (``foxglove.PointsAnnotation``)."""

    timestamp: Timestamp
    type: PointsType
    points: tuple[Point2, ...]
    outline_color: Color
    outline_colors: tuple[Color, ...] = ()
    fill_color: Color = Color(r=0.0, g=0.0, b=0.0, a=0.0)
    thickness: float = Field(2.0, ge=0.0)


class CircleAnnotation(Model):
    """A circle on an image, px (``foxglove.CircleAnnotation``)."""

    timestamp: Timestamp
    position: Point2
    diameter: float = Field(ge=0.0)
    thickness: float = Field(ge=0.0)
    fill_color: Color
    outline_color: Color


class TextAnnotation(Model):
    """A text on an image, px (``foxglove.TextAnnotation``)."""

    timestamp: Timestamp
    position: Point2
    text: str
    font_size: float = 14.0
    text_color: Color
    background_color: Color


class ImageAnnotations(FoxgloveMessage):
    """Annotations drawn over an image (``foxglove.ImageAnnotations``)."""

    SCHEMA_NAME = "foxglove.ImageAnnotations"

    circles: tuple[CircleAnnotation, ...] = ()
    points: tuple[PointsAnnotation, ...] = ()
    texts: tuple[TextAnnotation, ...] = ()


class CameraCalibration(FoxgloveMessage):
    """``foxglove.CameraCalibration`` of a camera image.

    Foxglove knows pinhole models only (with ``plumb_bob``, ``rational_polynomial``,
    ``kannala_brandt`` or ``fisheye62`` distortion); a central catadioptric camera (the unified
    model, mirror parameter xi) has none of them. catavs writes K (the collineation ``K = Kc M``),
    ``distortion_model`` ``""`` with no coefficients and ``P = [K | 0]``: a 3-D overlay Foxglove
    draws with this calibration is only right for xi = 0 (a perspective camera); catavs' own
    :class:`ImageAnnotations` are projected with the true unified model.
    """

    SCHEMA_NAME = "foxglove.CameraCalibration"

    timestamp: Timestamp
    frame_id: str
    width: UInt32
    height: UInt32
    distortion_model: str = ""
    D: tuple[float, ...] = ()
    K: tuple[float, ...] = Field(min_length=9, max_length=9)
    R: tuple[float, ...] = Field((1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0),
                                 min_length=9, max_length=9)
    P: tuple[float, ...] = Field(min_length=12, max_length=12)


VIEW_MESSAGES: dict[str, type[FoxgloveMessage]] = {
    cls.SCHEMA_NAME: cls
    for cls in (SceneUpdate, FrameTransforms, ImageAnnotations, CameraCalibration)
}
"""The view's message classes by schema name."""
