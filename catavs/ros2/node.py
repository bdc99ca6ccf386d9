"""A ROS 2 node over an open Zenoh session, in rmw_zenoh's wire format: the node's liveliness
token, publishers (MP token; every sample with its attachment) and subscriptions (MS token; samples
received through a bounded channel, never handled in a Zenoh callback).

Example::

    with zenoh.open(config) as session:
        node = RosNode(session, "catavs_driver", namespace="/ur", domain_id=0)
        pub = node.publisher("cmd_vel", TWIST)
        pub.publish(twist([0.1, 0, 0, 0, 0, 0.2]))
        sub = node.subscription("joint_states", JOINT_STATE)
        for sample in sub.take(): ...
        node.close()
"""

from __future__ import annotations

import hashlib
import time
from dataclasses import dataclass

import zenoh

from .attachment import Attachment, decode_attachment, encode_attachment
from .messages import type_hash
from .names import data_key, entity_token, node_token, qos_keyexpr, validate_namespace, validate_node_name

__all__ = ["RosNode", "RosPublisher", "RosSample", "RosSubscription"]


@dataclass(frozen=True)
class RosSample:
    """A received sample: CDR payload and attachment (None when the sample had none or a bad one)."""

    key: str
    payload: bytes
    attachment: Attachment | None


def _entity_keys(node: RosNode, topic: str, ros_type: str, entity_id: int, kind: str, depth: int) -> tuple[str, str]:
    """The data key expression and the liveliness token of a publisher (``kind`` "MP") or a
    subscription ("MS") of ``node`` on ``topic`` (rmw_zenoh's formats, :mod:`catavs.ros2.names`)."""
    h = type_hash(ros_type, node.distro)
    return (data_key(node.domain_id, node.namespace, topic, ros_type, h),
            entity_token(node.domain_id, node.session_id, node.node_id, entity_id, kind, node.namespace, node.name,
                         topic, ros_type, h, qos_keyexpr(depth)))


class RosPublisher:
    def __init__(self, node: RosNode, topic: str, ros_type: str, entity_id: int, depth: int) -> None:
        self.ros_type = ros_type
        self.key, self.token_key = _entity_keys(node, topic, ros_type, entity_id, "MP", depth)
        self.gid = hashlib.sha256(self.token_key.encode()).digest()[:16]
        self._pub = node.session.declare_publisher(self.key, congestion_control=zenoh.CongestionControl.BLOCK)
        self._token = node.session.liveliness().declare_token(self.token_key)
        self.sequence_number = 0

    def publish(self, cdr: bytes, source_timestamp_ns: int | None = None) -> Attachment:
        """Put ``cdr`` with the next sequence number (1, 2, ...) and the source timestamp (wall
        clock ns unless given); returns the attachment sent."""
        self.sequence_number += 1
        stamp = time.time_ns() if source_timestamp_ns is None else int(source_timestamp_ns)
        att = encode_attachment(self.sequence_number, stamp, self.gid)
        self._pub.put(cdr, attachment=att)
        return Attachment(self.sequence_number, stamp, self.gid)

    def close(self) -> None:
        self._token.undeclare()
        self._pub.undeclare()


class RosSubscription:
    def __init__(self, node: RosNode, topic: str, ros_type: str, entity_id: int, depth: int) -> None:
        self.ros_type = ros_type
        self.key, self.token_key = _entity_keys(node, topic, ros_type, entity_id, "MS", depth)
        # any publisher's hash matches (a robot on another distribution still reaches us)
        match = self.key.rsplit("/", 1)[0] + "/*"
        self._sub = node.session.declare_subscriber(match, zenoh.handlers.RingChannel(max(1, depth)))
        self._token = node.session.liveliness().declare_token(self.token_key)

    def take(self) -> list[RosSample]:
        """Every sample received since the last call (at most ``depth``: keep-last)."""
        out = []
        while True:
            sample = self._sub.try_recv()
            if sample is None:
                return out
            att = None
            if sample.attachment is not None:
                try:
                    att = decode_attachment(sample.attachment.to_bytes())
                except Exception:  # a malformed attachment: reported as none (the caller counts it)
                    att = None
            out.append(RosSample(str(sample.key_expr), sample.payload.to_bytes(), att))

    def close(self) -> None:
        self._token.undeclare()
        self._sub.undeclare()


class RosNode:
    """A node named ``name`` in ``namespace`` on ``domain_id``; ``distro`` (jazzy, humble) picks
    the type hashes. Entities get ids 1, 2, ... in the order they are made (node id 0)."""

    def __init__(self, session: zenoh.Session, name: str, namespace: str = "", domain_id: int = 0,
                 distro: str = "jazzy") -> None:
        self.session, self.name = session, validate_node_name(name)
        self.namespace, self.domain_id, self.distro = validate_namespace(namespace), int(domain_id), distro
        self.session_id = str(session.zid())
        self.node_id = 0
        self.token_key = node_token(self.domain_id, self.session_id, self.node_id, self.namespace, self.name)
        self._token = session.liveliness().declare_token(self.token_key)
        self._entities: list = []

    def _next_id(self) -> int:
        return len(self._entities) + 1

    def publisher(self, topic: str, ros_type: str, depth: int = 10) -> RosPublisher:
        pub = RosPublisher(self, topic, ros_type, self._next_id(), depth)
        self._entities.append(pub)
        return pub

    def subscription(self, topic: str, ros_type: str, depth: int = 10) -> RosSubscription:
        sub = RosSubscription(self, topic, ros_type, self._next_id(), depth)
        self._entities.append(sub)
        return sub

    def close(self) -> None:
        for e in reversed(self._entities):
            e.close()
        self._entities.clear()
        self._token.undeclare()
