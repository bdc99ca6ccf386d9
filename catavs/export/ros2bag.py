"""Export a catavs recording as a ROS 2 bag: an MCAP file with profile ``ros2``, ``ros2msg`` schemas
and CDR messages, which ``ros2 bag info`` / ``ros2 bag play`` take (storage id ``mcap``).

Messages are serialized with rosbags' typestore (ROS 2 Humble definitions, CDR little endian);
the schema text of each type is rosbags' ``generate_msgdef`` (the type and every type it uses,
``MSG:`` sections). What each catavs topic becomes (the ROS topic is ``/`` + the catavs topic):

======================================  ====================================================
catavs schema                           ROS 2 type
======================================  ====================================================
foxglove.CompressedImage                sensor_msgs/msg/CompressedImage (data as it was)
foxglove.RawImage                       sensor_msgs/msg/Image (data as it was)
foxglove.PoseInFrame                    geometry_msgs/msg/PoseStamped
catavs.ArmCommand                       geometry_msgs/msg/TwistStamped: the applied twist when
                                        the message has one (the simulator's), else commanded
catavs.PioneerCommand                   geometry_msgs/msg/TwistStamped (linear.x = v, angular.z = omega)
catavs.ArmState                         sensor_msgs/msg/JointState (UR10 joint names)
catavs.PioneerState                     catavs_msgs/msg/PioneerState
catavs.Features                         catavs_msgs/msg/Features
catavs.ControllerStatus                 catavs_msgs/msg/ControllerStatus
======================================  ====================================================

and ``/tf`` (tf2_msgs/msg/TFMessage): every frame the view derives from the poses and joint
states (:class:`catavs.view.scene.SceneBuilder`: world -> base -> flange -> camera, the target,
the desired pose). The custom messages' definitions are ``catavs/export/msg/*.msg``
(package ``catavs_msgs``). Other topics (the scenario, camera info, sites, logs, ...) are not
exported; :func:`export_ros2` reports them by topic. Header stamps are the messages' timestamps;
log times are the recording's.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

import numpy as np
from mcap.writer import CompressionType, Writer

from catavs.errors import CatavsError
from catavs.recording import ROBOTS, read_run
from catavs.schemas.runtime import MESSAGE_REGISTRY

__all__ = ["CUSTOM_TYPES", "UR10_JOINTS", "Ros2Export", "export_ros2", "ros2_typestore"]

UR10_JOINTS = ("shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint", "wrist_1_joint", "wrist_2_joint",
               "wrist_3_joint")
CUSTOM_TYPES = ("catavs_msgs/msg/Features", "catavs_msgs/msg/ControllerStatus", "catavs_msgs/msg/PioneerState")

_ROS_TYPE = {
    "foxglove.CompressedImage": "sensor_msgs/msg/CompressedImage",
    "foxglove.RawImage": "sensor_msgs/msg/Image",
    "foxglove.PoseInFrame": "geometry_msgs/msg/PoseStamped",
    "catavs.ArmCommand": "geometry_msgs/msg/TwistStamped",
    "catavs.PioneerCommand": "geometry_msgs/msg/TwistStamped",
    "catavs.ArmState": "sensor_msgs/msg/JointState",
    "catavs.PioneerState": "catavs_msgs/msg/PioneerState",
    "catavs.Features": "catavs_msgs/msg/Features",
    "catavs.ControllerStatus": "catavs_msgs/msg/ControllerStatus",
}


def ros2_typestore():
    """rosbags' ROS 2 Humble typestore with the catavs_msgs types registered."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.ROS2_HUMBLE)
    types = {}
    folder = resources.files("catavs") / "export" / "msg"
    for name in CUSTOM_TYPES:
        text = (folder / f"{name.rsplit('/', 1)[1]}.msg").read_text()
        types.update(get_types_from_msg(text, name))
    store.register(types)
    return store


@dataclass
class Ros2Export:
    """What :func:`export_ros2` wrote: per ROS topic, its type and count; catavs topics left out."""

    path: Path
    types: dict[str, str] = field(default_factory=dict)
    counts: Counter = field(default_factory=Counter)
    skipped: Counter = field(default_factory=Counter)


class _Converter:
    def __init__(self, store) -> None:
        self.store = store
        T = store.types
        self.Header, self.Time = T["std_msgs/msg/Header"], T["builtin_interfaces/msg/Time"]
        self.T = T

    def header(self, ts: dict, frame_id: str):
        return self.Header(stamp=self.Time(sec=int(ts["sec"]), nanosec=int(ts["nsec"])), frame_id=frame_id)

    def vec(self, x, y, z):
        return self.T["geometry_msgs/msg/Vector3"](x=float(x), y=float(y), z=float(z))

    def pose(self, p: dict):
        T = self.T
        return T["geometry_msgs/msg/Pose"](
            position=T["geometry_msgs/msg/Point"](x=p["position"]["x"], y=p["position"]["y"], z=p["position"]["z"]),
            orientation=T["geometry_msgs/msg/Quaternion"](**{k: p["orientation"][k] for k in "xyzw"}))

    def convert(self, schema: str, d: dict):
        T = self.T
        if schema == "foxglove.CompressedImage":
            import base64

            return T["sensor_msgs/msg/CompressedImage"](header=self.header(d["timestamp"], d["frame_id"]),
                                                        format=d["format"],
                                                        data=np.frombuffer(base64.b64decode(d["data"]), np.uint8))
        if schema == "foxglove.RawImage":
            import base64

            return T["sensor_msgs/msg/Image"](header=self.header(d["timestamp"], d["frame_id"]), height=d["height"],
                                              width=d["width"], encoding=d["encoding"], is_bigendian=0,
                                              step=d["step"], data=np.frombuffer(base64.b64decode(d["data"]), np.uint8))
        if schema == "foxglove.PoseInFrame":
            return T["geometry_msgs/msg/PoseStamped"](header=self.header(d["timestamp"], d["frame_id"]),
                                                      pose=self.pose(d["pose"]))
        if schema == "catavs.ArmCommand":
            pre = "applied_" if d.get("applied_v_x") is not None else ""
            twist = T["geometry_msgs/msg/Twist"](linear=self.vec(d[f"{pre}v_x"], d[f"{pre}v_y"], d[f"{pre}v_z"]),
                                                 angular=self.vec(d[f"{pre}w_x"], d[f"{pre}w_y"], d[f"{pre}w_z"]))
            return T["geometry_msgs/msg/TwistStamped"](header=self.header(d["timestamp"], d["frame"]), twist=twist)
        if schema == "catavs.PioneerCommand":
            v = d["applied_v"] if d.get("applied_v") is not None else d["v"]
            w = d["applied_omega"] if d.get("applied_omega") is not None else d["omega"]
            twist = T["geometry_msgs/msg/Twist"](linear=self.vec(v, 0, 0), angular=self.vec(0, 0, w))
            return T["geometry_msgs/msg/TwistStamped"](header=self.header(d["timestamp"], "base"), twist=twist)
        if schema == "catavs.ArmState":
            q = np.array(d["joint_positions"], float)
            return T["sensor_msgs/msg/JointState"](header=self.header(d["timestamp"], "base"),
                                                   name=list(UR10_JOINTS[: q.size]), position=q,
                                                   velocity=np.array(d["joint_velocities"], float),
                                                   effort=np.zeros(0))
        if schema == "catavs.PioneerState":
            return T["catavs_msgs/msg/PioneerState"](header=self.header(d["timestamp"], "world"), step=d["step"],
                                                     x=d["x"], y=d["y"], theta=d["theta"],
                                                     distance_travelled=d["distance_travelled"])
        if schema == "catavs.Features":
            return T["catavs_msgs/msg/Features"](
                header=self.header(d["timestamp"], "camera"), step=d["step"], s=np.array(d["s"], float),
                s_star=np.array(d["s_star"], float), error=np.array(d["error"], float), error_norm=d["error_norm"],
                valid=np.array(d["valid"], bool), phase=d.get("phase", "run"))
        if schema == "catavs.ControllerStatus":
            return T["catavs_msgs/msg/ControllerStatus"](
                header=self.header(d["timestamp"], ""), step=d["step"], phase=d["phase"], mode=d["mode"],
                error_norm=d["error_norm"], gain=d["gain"], converged=d["converged"], status=d["status"])
        raise KeyError(schema)

    def tf(self, transforms) -> object:
        T = self.T
        out = []
        for t in transforms:
            out.append(T["geometry_msgs/msg/TransformStamped"](
                header=self.Header(stamp=self.Time(sec=t.timestamp.sec, nanosec=t.timestamp.nsec),
                                   frame_id=t.parent_frame_id),
                child_frame_id=t.child_frame_id,
                transform=T["geometry_msgs/msg/Transform"](
                    translation=self.vec(t.translation.x, t.translation.y, t.translation.z),
                    rotation=T["geometry_msgs/msg/Quaternion"](x=t.rotation.x, y=t.rotation.y, z=t.rotation.z,
                                                               w=t.rotation.w))))
        return T["tf2_msgs/msg/TFMessage"](transforms=out)


def export_ros2(source: str | Path, out: str | Path) -> Ros2Export:
    """Write ``source`` (a catavs recording) to ``out`` as a ROS 2 MCAP bag (see the module docstring)."""
    from catavs.view.scene import SceneBuilder

    source, out = Path(source), Path(out)
    if out.resolve() == source.resolve():
        raise CatavsError(f"{out}: the output must not be the recording itself")
    store = ros2_typestore()
    conv = _Converter(store)
    report = Ros2Export(out)
    builders: dict[str, SceneBuilder] = {}
    try:
        stream = open(out, "wb")
    except OSError as err:
        raise CatavsError(f"{out}: cannot create ({err.strerror})") from None
    with stream:
        writer = Writer(stream, compression=CompressionType.ZSTD)
        writer.start(profile="ros2", library="catavs ros2 export")
        schema_ids: dict[str, int] = {}
        channel_ids: dict[str, int] = {}

        def channel(topic: str, typename: str) -> int:
            if topic not in channel_ids:
                if typename not in schema_ids:
                    text, _ = store.generate_msgdef(typename, ros_version=2)
                    schema_ids[typename] = writer.register_schema(name=typename, encoding="ros2msg",
                                                                  data=text.encode("utf-8"))
                channel_ids[topic] = writer.register_channel(topic=topic, message_encoding="cdr",
                                                             schema_id=schema_ids[typename])
                report.types[topic] = typename
            return channel_ids[topic]

        def write(topic: str, typename: str, message, log_time: int) -> None:
            data = bytes(store.serialize_cdr(message, typename))
            writer.add_message(channel_id=channel(topic, typename), log_time=log_time, publish_time=log_time,
                               data=data, sequence=report.counts[topic] % 2**32)
            report.counts[topic] += 1

        for m in read_run(source):
            typename = _ROS_TYPE.get(m.schema_name)
            parts = m.topic.split("/", 2)
            robot = parts[1] if len(parts) == 3 and parts[0] == "catavs" and parts[1] in ROBOTS else None
            if robot is not None and m.schema_name in MESSAGE_REGISTRY:
                builder = builders.setdefault(robot, SceneBuilder(robot, scene_every=0))
                kind = parts[2]
                if kind in ("sim/scenario", "sim/pose", "sim/state"):
                    message = MESSAGE_REGISTRY[m.schema_name].model_validate(m.data)
                    for _, derived in builder.feed(kind, message):
                        if derived.SCHEMA_NAME == "foxglove.FrameTransforms":
                            write("/tf", "tf2_msgs/msg/TFMessage", conv.tf(derived.transforms), m.log_time_ns)
            if typename is None:
                report.skipped[m.topic] += 1
                continue
            write("/" + m.topic, typename, conv.convert(m.schema_name, m.data), m.log_time_ns)
        writer.finish()
    return report
