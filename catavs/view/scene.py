"""What a viewer needs to see the servo, derived from the pipeline's own messages.

:class:`SceneBuilder` is fed the messages of one robot's run (the scenario, the camera info, the
true pose, the robot state, the tracked sites or dots, the controller's features), in the order a
run produces them, and returns the Foxglove messages they imply:

* ``catavs/<robot>/view/tf`` (``foxglove.FrameTransforms``): every frame, ``T_parent_child``:
  arm with a UR10: world -> base -> flange (forward kinematics of the joints) -> camera
  (eye-in-hand) or target (eye-to-hand); a free flyer: world -> camera or world -> target;
  eye-to-hand, the camera fixed at the world origin: world -> camera; the Pioneer: world -> base
  (x, y, theta) -> camera (mounted at the base origin, axis up). The desired pose is the frame
  ``camera_desired`` or ``target_desired``.
* ``catavs/<robot>/view/scene`` (``foxglove.SceneUpdate``): the 3-D lines as segments (in the
  target frame; the Pioneer's ceiling line in the world), the trajectory of the camera, target or
  robot in the world (a polyline of at most :data:`TRAJECTORY_POINTS` points), the desired pose
  (axes) and the Pioneer's desired path; every ``scene_every`` poses, whole (a viewer that joins
  late gets it all).
* ``catavs/<robot>/view/annotations`` (``foxglove.ImageAnnotations``), to draw over
  ``catavs/<robot>/camera/image``, as the paper's Figs. 4 and 14: the tracked edge sites (points)
  or dots (circles), the current line images (green) from s and the desired ones (red) from s*.
  A line image is the projection of the great circle of the sphere orthogonal to the
  interpretation-plane normal ``n = (B3, B4, 1) / |.|`` (eqs. (5), (7)) through the camera of
  ``camera/info`` (the unified model, eq. (1)).
* ``catavs/<robot>/view/calibration`` (``foxglove.CameraCalibration``) of the image's frame.

Timestamps are those of the messages they are derived from (the image's for annotations, so
Foxglove pairs them). Nothing here does I/O; the live view (:mod:`catavs.view.server`) and the
recorders call it.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field

import numpy as np

from catavs.camera import CentralCamera
from catavs.errors import CatavsError
from catavs.features import normal_from_features
from catavs.runner.robots import ROBOTS, robot_for
from catavs.runner.views import SceneLayout
from catavs.schemas import PoseInFrame, Timestamp
from catavs.schemas.base import Message
from catavs.schemas.runtime import CameraInfo, FrameTransform
from catavs.schemas.sim import Pose, Quaternion, Vector3

from .messages import (
    ArrowPrimitive,
    CameraCalibration,
    CircleAnnotation,
    Color,
    FrameTransforms,
    ImageAnnotations,
    LinePrimitive,
    LineType,
    Point2,
    Point3,
    PointsAnnotation,
    PointsType,
    SceneEntity,
    SceneUpdate,
    TextPrimitive,
)

__all__ = ["TRAJECTORY_POINTS", "SceneBuilder", "ViewTopics", "line_image_px", "view_topics"]

#: Longest trajectory polyline in a scene update (older points are thinned out, every other one).
TRAJECTORY_POINTS = 400
#: Points per line image before clipping to the image.
LINE_IMAGE_SAMPLES = 91

GREEN = Color(r=0.1, g=0.9, b=0.2, a=1.0)
RED = Color(r=0.95, g=0.15, b=0.15, a=1.0)
YELLOW = Color(r=1.0, g=0.85, b=0.1, a=1.0)
BLUE = Color(r=0.2, g=0.5, b=1.0, a=1.0)
WHITE = Color(r=1.0, g=1.0, b=1.0, a=1.0)
CLEAR = Color(r=0.0, g=0.0, b=0.0, a=0.0)
_IDENTITY = Pose(position=Vector3(x=0.0, y=0.0, z=0.0), orientation=Quaternion(x=0.0, y=0.0, z=0.0, w=1.0))


@dataclass(frozen=True)
class ViewTopics:
    """The derived topics of one robot (Zenoh key expressions and MCAP topics)."""

    tf: str
    scene: str
    annotations: str
    calibration: str


def view_topics(robot: str) -> ViewTopics:
    """``catavs/<robot>/view/{tf,scene,annotations,calibration}``."""
    base = f"catavs/{robot}/view"
    return ViewTopics(f"{base}/tf", f"{base}/scene", f"{base}/annotations", f"{base}/calibration")


def line_image_px(s_k: np.ndarray, camera: CentralCamera, samples: int = LINE_IMAGE_SAMPLES) -> list[np.ndarray]:
    """The image of each line of features ``s_k`` (k, 2), as pixel polylines.

    The line's image is the projection (eq. (1)) of the great circle ``{X : n . X = 0, |X| = 1}``
    with ``n`` of eq. (7); it is sampled at ``samples`` angles over the full circle, kept where
    the camera sees it and inside the image. Returns, per line, the visible runs as arrays
    (M, 2) of (u, v) px (each run at least 2 points); a line with no visible run gets none.
    """
    s_k = np.asarray(s_k, dtype=float).reshape(-1, 2)
    n = normal_from_features(s_k)  # (k, 3)
    a = np.cross(n, np.array([1.0, 0.0, 0.0]))
    a = np.where(np.linalg.norm(a, axis=-1, keepdims=True) < 1e-6, np.cross(n, np.array([0.0, 1.0, 0.0])), a)
    a /= np.linalg.norm(a, axis=-1, keepdims=True)
    b = np.cross(n, a)
    phi = np.linspace(0.0, 2.0 * np.pi, samples)
    X = np.cos(phi)[None, :, None] * a[:, None, :] + np.sin(phi)[None, :, None] * b[:, None, :]  # (k, S, 3)
    uv, visible = camera.project(X)
    seen = visible & camera.in_image(uv)
    out = []
    for i in range(s_k.shape[0]):
        idx = np.flatnonzero(seen[i])
        runs = np.split(idx, np.flatnonzero(np.diff(idx) > 1) + 1) if idx.size else []
        out.append([uv[i, r] for r in runs if r.size >= 2])
    return out


def _points2(uv_px: np.ndarray) -> list[dict]:
    """Point2 fields of pixel coordinates (M, 2) (pydantic-core validates a list of dicts in one go)."""
    return [{"x": u, "y": v} for u, v in np.asarray(uv_px, dtype=float).tolist()]


def quaternion_xyzw(R: np.ndarray) -> tuple[float, float, float, float]:
    """The unit quaternion (x, y, z, w), w >= 0, of a rotation matrix R (3, 3) (Shepperd's method:
    the largest of w, x, y, z is taken from the diagonal, the others from off-diagonal sums)."""
    m = R.tolist()
    (m00, m01, m02), (m10, m11, m12), (m20, m21, m22) = m
    tr = m00 + m11 + m22
    if tr >= max(m00, m11, m22):
        w = 0.5 * (1.0 + tr) ** 0.5
        x, y, z = (m21 - m12) / (4 * w), (m02 - m20) / (4 * w), (m10 - m01) / (4 * w)
    elif m00 >= m11 and m00 >= m22:
        x = 0.5 * (1.0 + m00 - m11 - m22) ** 0.5
        w, y, z = (m21 - m12) / (4 * x), (m01 + m10) / (4 * x), (m02 + m20) / (4 * x)
    elif m11 >= m22:
        y = 0.5 * (1.0 - m00 + m11 - m22) ** 0.5
        w, x, z = (m02 - m20) / (4 * y), (m01 + m10) / (4 * y), (m12 + m21) / (4 * y)
    else:
        z = 0.5 * (1.0 - m00 - m11 + m22) ** 0.5
        w, x, y = (m10 - m01) / (4 * z), (m02 + m20) / (4 * z), (m12 + m21) / (4 * z)
    n = (x * x + y * y + z * z + w * w) ** 0.5
    s = 1.0 / n if w >= 0 else -1.0 / n
    return x * s, y * s, z * s, w * s


def _pose_fast(T: np.ndarray) -> Pose:
    """The Pose of a rigid transform T (4, 4), built without scipy or re-validation (hot path)."""
    x, y, z, w = quaternion_xyzw(T[:3, :3])
    t = T[:3, 3].tolist()
    return Pose.model_construct(position=Vector3.model_construct(x=t[0], y=t[1], z=t[2]),
                                orientation=Quaternion.model_construct(x=x, y=y, z=z, w=w))


def _transform(t: Timestamp, parent: str, child: str, T_parent_child: np.ndarray | Pose) -> FrameTransform:
    p = T_parent_child if isinstance(T_parent_child, Pose) else _pose_fast(np.asarray(T_parent_child, float))
    return FrameTransform.model_construct(timestamp=t, parent_frame_id=parent, child_frame_id=child,
                                          translation=p.position, rotation=p.orientation)


def _axes(t: Timestamp, frame: str, entity_id: str, length_m: float, label: str) -> SceneEntity:
    """Three arrows along x (red), y (green), z (blue) of ``frame``, and a label."""
    q_x, q_y, q_z = ((0.0, 0.0, 0.0, 1.0), (0.0, 0.0, 0.7071067811865476, 0.7071067811865476),
                     (0.0, -0.7071067811865476, 0.0, 0.7071067811865476))
    colours = (RED, GREEN, BLUE)
    arrows = tuple(
        ArrowPrimitive(pose=Pose(position=Vector3(x=0.0, y=0.0, z=0.0),
                                 orientation=Quaternion(x=q[0], y=q[1], z=q[2], w=q[3])),
                       shaft_length=0.8 * length_m, shaft_diameter=0.05 * length_m,
                       head_length=0.2 * length_m, head_diameter=0.1 * length_m, color=c)
        for q, c in zip((q_x, q_y, q_z), colours, strict=True))
    text = TextPrimitive(pose=_IDENTITY, color=WHITE, text=label, font_size=14.0)
    return SceneEntity(timestamp=t, frame_id=frame, id=entity_id, arrows=arrows, texts=(text,))


def _segments(lines, extent_m: float) -> tuple[Point3, ...]:
    """LINE_LIST points: each line from ``closest point - extent u`` to ``+ extent u``."""
    P = lines.closest_point
    pts = []
    for p, u in zip(np.atleast_2d(P), np.atleast_2d(lines.u), strict=True):
        for end in (p - extent_m * u, p + extent_m * u):
            pts.append(Point3(x=float(end[0]), y=float(end[1]), z=float(end[2])))
    return tuple(pts)


@dataclass
class SceneBuilder:
    """Derives the view's messages of one robot (see the module docstring).

    ``feed(kind, message)`` with ``kind`` the last chunks of the topic the message came on
    (``sim/scenario``, ``camera/info``, ``sim/pose``, ``sim/state``, ``tracker/sites``,
    ``tracker/dots``, ``controller/features``) returns a list of ``(topic, message)``; anything
    else returns ``[]``. ``scene_every``: a scene update every that many poses (the trajectory); 0: none.
    """

    robot: str
    scene_every: int = 5
    topics: ViewTopics = field(init=False)
    _scenario: object = field(default=None, init=False)
    _camera: CentralCamera | None = field(default=None, init=False)
    _info: CameraInfo | None = field(default=None, init=False)
    _layout: SceneLayout = field(init=False)  # the robot's frames, lines, axes (its registry entry's)
    _arm: object = field(default=None, init=False)  # the arm model whose joints place the tool (UR10), or None
    _trajectory: list = field(default_factory=list, init=False)
    _poses: int = field(default=0, init=False)
    _sites: object = field(default=None, init=False)
    _dots: object = field(default=None, init=False)

    def __post_init__(self) -> None:
        self.topics = view_topics(self.robot)
        self._layout = ROBOTS[self.robot].scene_layout(None)

    # ------------------------------------------------------------------ dispatch
    def feed(self, kind: str, message: Message) -> list[tuple[str, Message]]:
        """The view messages implied by ``message`` arriving on ``catavs/<robot>/<kind>``."""
        handler = _HANDLERS.get(kind)
        if handler is None:
            return []
        return handler(self, message)

    # ------------------------------------------------------------------ handlers
    def _on_scenario(self, msg) -> list[tuple[str, Message]]:
        from catavs.scenario import cameras, parse_scenario

        try:
            scenario = parse_scenario(json.loads(msg.scenario_json), "scenario message")
        except (CatavsError, ValueError):
            return []
        self._scenario = scenario
        if self._camera is None:
            self._camera = cameras(scenario)[1]
        robot = robot_for(scenario)
        self._layout = robot.scene_layout(scenario)
        try:
            model = robot.plant(scenario).robot
            self._arm = model if hasattr(model, "T_flange_tool") else None  # joints to draw the arm by
        except CatavsError:
            self._arm = None
        return [(self.topics.scene, self._static_scene(Timestamp(sec=0, nsec=0)))]

    def _on_info(self, msg: CameraInfo) -> list[tuple[str, Message]]:
        self._info = msg
        K = np.array(msg.K, dtype=float).reshape(3, 3)
        self._camera = CentralCamera(xi=msg.xi, K=K, width_px=msg.width, height_px=msg.height,
                                     max_view_angle_rad=float(np.radians(msg.max_view_angle_deg)),
                                     distortion=tuple(msg.distortion))
        return [(self.topics.calibration, self.calibration(Timestamp(sec=0, nsec=0)))]

    @property
    def has_camera(self) -> bool:
        """Whether the camera is known (from camera/info or the scenario)."""
        return self._camera is not None

    def calibration(self, t: Timestamp) -> CameraCalibration:
        """The CameraCalibration of the camera frame (see :class:`CameraCalibration`)."""
        assert self._camera is not None
        K = [float(x) for x in np.asarray(self._camera.K, dtype=float).reshape(-1)]
        P = K[0:3] + [0.0] + K[3:6] + [0.0] + K[6:9] + [0.0]
        return CameraCalibration(timestamp=t, frame_id="camera", width=int(self._camera.width_px),
                                 height=int(self._camera.height_px), K=tuple(K), P=tuple(P))

    def _on_pose(self, msg: PoseInFrame) -> list[tuple[str, Message]]:
        T = msg.to_matrix()
        t = msg.timestamp
        self._trajectory.append(T[:3, 3].copy())
        if len(self._trajectory) > TRAJECTORY_POINTS:
            self._trajectory = self._trajectory[::2]
        self._poses += 1
        out: list[tuple[str, Message]] = [(self.topics.tf, FrameTransforms.model_construct(
            transforms=self._transforms(t, msg.pose)))]
        if self.scene_every > 0 and (self._poses % self.scene_every == 1 or self.scene_every == 1):
            out.append((self.topics.scene, self._trajectory_scene(t)))
        return out

    def _on_state(self, msg) -> list[tuple[str, Message]]:
        if self._arm is None or not hasattr(msg, "joint_positions"):
            return []
        from catavs.sim.arm import forward_kinematics

        T_base_flange = forward_kinematics(self._arm.arm, np.array(msg.joint_positions, dtype=float))
        tool = self._layout.moving  # the tool carries the frame the robot moves
        return [(self.topics.tf, FrameTransforms.model_construct(transforms=(
            _transform(msg.timestamp, "world", "base", self._arm.T_world_base),
            _transform(msg.timestamp, "base", "flange", T_base_flange),
            _transform(msg.timestamp, "flange", tool, self._arm.T_flange_tool))))]

    def _on_sites(self, msg) -> list[tuple[str, Message]]:
        self._sites = msg
        return []

    def _on_dots(self, msg) -> list[tuple[str, Message]]:
        self._dots = msg
        return []

    def _on_features(self, msg) -> list[tuple[str, Message]]:
        if self._camera is None:
            return []
        return [(self.topics.annotations, self.annotations(msg))]

    # ------------------------------------------------------------------ builders
    def annotations(self, features) -> ImageAnnotations:
        """Sites or dots of the same step, current (green) and desired (red) line images."""
        t = features.timestamp
        points: list[PointsAnnotation] = []
        circles: list[CircleAnnotation] = []
        for s, colour in ((features.s_star, RED), (features.s, GREEN)):
            for runs in line_image_px(np.array(s), self._camera):
                for run in runs:
                    points.append(PointsAnnotation(
                        timestamp=t, type=PointsType.LINE_STRIP, outline_color=colour, thickness=2.0,
                        points=_points2(run)))
        sites = self._sites
        if sites is not None and sites.step == features.step and len(sites.u_px):
            points.append(PointsAnnotation(
                timestamp=t, type=PointsType.POINTS, outline_color=YELLOW, fill_color=YELLOW, thickness=4.0,
                points=_points2(np.column_stack([sites.u_px, sites.v_px]))))
        dots = self._dots
        if dots is not None and dots.step == features.step:
            for u, v, found in zip(dots.u_px, dots.v_px, dots.found, strict=True):
                if found:
                    circles.append(CircleAnnotation(timestamp=t, position=Point2(x=float(u), y=float(v)),
                                                    diameter=12.0, thickness=2.0, fill_color=CLEAR,
                                                    outline_color=YELLOW))
        return ImageAnnotations(points=tuple(points), circles=tuple(circles))

    def _transforms(self, t: Timestamp, T_world_x: Pose) -> tuple[FrameTransform, ...]:
        """The fixed frames, the moving one at ``T_world_x`` (unless the arm's joints place it:
        :meth:`_on_state`), the frames it carries."""
        lay = self._layout
        out = [_transform(t, parent, child, T) for parent, child, T in lay.fixed]
        if self._arm is None:
            out.append(_transform(t, "world", lay.moving, T_world_x))
        out += [_transform(t, parent, child, T) for parent, child, T in lay.carried]
        return tuple(out)

    def _static_scene(self, t: Timestamp) -> SceneUpdate:
        lay = self._layout
        prims = [LinePrimitive(type=LineType.LINE_LIST, pose=_IDENTITY, thickness=3.0,
                               points=_segments(lay.lines, lay.lines_extent_m), color=YELLOW)]
        if lay.path is not None:
            path = tuple(Point3(x=float(x), y=float(y), z=float(z)) for x, y, z in lay.path)
            prims.append(LinePrimitive(type=LineType.LINE_STRIP, pose=_IDENTITY, thickness=2.0, color=RED, points=path))
        entities = [SceneEntity(timestamp=t, frame_id=lay.lines_frame, id="lines", lines=tuple(prims))]
        entities += [_axes(t, frame, entity_id, length, label) for frame, entity_id, length, label in lay.axes]
        return SceneUpdate(entities=tuple(entities))

    def _trajectory_scene(self, t: Timestamp) -> SceneUpdate:
        pts = [{"x": x, "y": y, "z": z} for x, y, z in np.array(self._trajectory).tolist()]
        if len(pts) < 2:
            pts = pts * 2
        entity = SceneEntity(timestamp=t, frame_id="world", id="trajectory", lines=(LinePrimitive(
            type=LineType.LINE_STRIP, pose=_IDENTITY, thickness=2.0, points=pts, color=BLUE),))
        static = self._static_scene(t).entities if self._scenario is not None else ()
        return SceneUpdate(entities=(*static, entity))


_HANDLERS = {
    "sim/scenario": SceneBuilder._on_scenario,
    "camera/info": SceneBuilder._on_info,
    "sim/pose": SceneBuilder._on_pose,
    "sim/state": SceneBuilder._on_state,
    "tracker/sites": SceneBuilder._on_sites,
    "tracker/dots": SceneBuilder._on_dots,
    "controller/features": SceneBuilder._on_features,
}
