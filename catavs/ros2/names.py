"""rmw_zenoh's names: data keys, liveliness tokens, QoS strings (no ROS installation needed).

Formats (ros2/rmw_zenoh ``docs/design.md``, Zenoh 1.x builds):

* data key ``<domain_id>/<fully qualified name without its leading '/'>/<DDS type>/<type hash>``,
  e.g. ``0/robot1/chatter/std_msgs::msg::dds_::String_/RIHS01_df66...``;
* node token ``@ros2_lv/<domain>/<session id>/<node id>/<node id>/NN/<enclave>/<namespace>/<node>``;
* entity token ``@ros2_lv/<domain>/<session id>/<node id>/<entity id>/<MP|MS|SS|SC>/<enclave>/
  <namespace>/<node>/<qualified name>/<DDS type>/<type hash>/<qos>``; names mangled ('/' -> '%'),
  an empty namespace or enclave is ``%``;
* QoS ``<reliability>:<durability>:<history>,<depth>:<deadline s>,<ns>:<lifespan s>,<ns>:
  <liveliness>,<s>,<ns>``, a field left empty when it is rmw_zenoh's default (reliable, volatile,
  keep-last; every duration infinite), e.g. ``::,10:,:,:,,`` for a default profile of depth 10.

Humble builds of rmw_zenoh carry no type hash: ``TypeHashNotSupported`` in its place.
"""

from __future__ import annotations

import re
from typing import Literal

from catavs.errors import CatavsError

__all__ = [
    "HASH_NOT_SUPPORTED",
    "LIVELINESS_ROOT",
    "dds_type_name",
    "data_key",
    "entity_token",
    "fully_qualified_name",
    "mangle",
    "node_token",
    "qos_keyexpr",
    "validate_namespace",
    "validate_node_name",
    "validate_topic",
]

LIVELINESS_ROOT = "@ros2_lv"
HASH_NOT_SUPPORTED = "TypeHashNotSupported"
EntityKind = Literal["MP", "MS", "SS", "SC"]

_TOKEN = r"[A-Za-z_][A-Za-z0-9_]*"
_TOPIC = re.compile(rf"/?{_TOKEN}(/{_TOKEN})*")
_NAMESPACE = re.compile(rf"(/{_TOKEN})*/?")
_NODE = re.compile(_TOKEN)
_TYPE = re.compile(rf"({_TOKEN})/(msg|srv)/({_TOKEN})")


def validate_topic(name: str) -> str:
    """``name`` if it is a ROS 2 topic name (relative ``cmd_vel`` or absolute ``/robot/cmd_vel``)."""
    if not isinstance(name, str) or not _TOPIC.fullmatch(name) or "__" in name:
        raise CatavsError(f"ROS topic {name!r}: use names like cmd_vel or /robot/joint_states "
                          "(letters, digits, _ ; chunks separated by /)")
    return name


def validate_namespace(ns: str) -> str:
    """``ns`` normalised to ``""`` (root) or ``/a/b`` (absolute, no trailing '/')."""
    if not isinstance(ns, str) or not _NAMESPACE.fullmatch(ns):
        raise CatavsError(f"ROS namespace {ns!r}: use '' or /name[/name...]")
    return ns.rstrip("/")


def validate_node_name(name: str) -> str:
    if not isinstance(name, str) or not _NODE.fullmatch(name):
        raise CatavsError(f"ROS node name {name!r}: use letters, digits and _ (not starting with a digit)")
    return name


def dds_type_name(ros_type: str) -> str:
    """``geometry_msgs/msg/Twist`` -> ``geometry_msgs::msg::dds_::Twist_`` (the CDR type name)."""
    m = _TYPE.fullmatch(ros_type) if isinstance(ros_type, str) else None
    if m is None:
        raise CatavsError(f"ROS type {ros_type!r}: use package/msg/Name")
    return f"{m.group(1)}::{m.group(2)}::dds_::{m.group(3)}_"


def fully_qualified_name(namespace: str, topic: str) -> str:
    """The topic's fully qualified name: ``/ns/topic`` (an absolute topic ignores the namespace)."""
    validate_topic(topic)
    if topic.startswith("/"):
        return topic
    ns = validate_namespace(namespace)
    return f"{ns}/{topic}"


def mangle(name: str) -> str:
    """A name inside a liveliness token: each '/' becomes '%', an empty name is ``%``."""
    return name.replace("/", "%") if name else "%"


def data_key(domain_id: int, namespace: str, topic: str, ros_type: str, type_hash: str) -> str:
    """The Zenoh key of a topic's samples: ``<domain>/<fqn without '/'>/<DDS type>/<hash>``."""
    if not isinstance(domain_id, int) or not 0 <= domain_id <= 232:
        raise CatavsError(f"ROS domain id {domain_id!r}: use 0..232")
    fqn = fully_qualified_name(namespace, topic)
    return f"{domain_id}/{fqn[1:]}/{dds_type_name(ros_type)}/{type_hash}"


def qos_keyexpr(depth: int = 10, reliability: Literal["reliable", "best_effort"] = "reliable",
                durability: Literal["volatile", "transient_local"] = "volatile") -> str:
    """The compact QoS of a token (rmw_zenoh's ``qos_to_keyexpr``): keep-last ``depth``;
    reliability and durability as rmw enums (reliable 1, best effort 2; transient local 1,
    volatile 2), empty where they are the default (reliable, volatile); infinite durations."""
    if not isinstance(depth, int) or depth < 0:
        raise CatavsError(f"QoS depth {depth!r}: use an integer >= 0")
    rel = {"reliable": "", "best_effort": "2"}[reliability]
    dur = {"volatile": "", "transient_local": "1"}[durability]
    return f"{rel}:{dur}:,{depth}:,:,:,,"


def node_token(domain_id: int, session_id: str, node_id: int, namespace: str, node: str,
               enclave: str = "") -> str:
    """The node's liveliness token (``ros2 node list`` shows the node from it)."""
    ns = validate_namespace(namespace)
    return (f"{LIVELINESS_ROOT}/{domain_id}/{session_id}/{node_id}/{node_id}/NN/{mangle(enclave)}/"
            f"{mangle(ns)}/{validate_node_name(node)}")


def entity_token(domain_id: int, session_id: str, node_id: int, entity_id: int, kind: EntityKind,
                 namespace: str, node: str, topic: str, ros_type: str, type_hash: str, qos: str,
                 enclave: str = "") -> str:
    """A publisher's (MP), subscription's (MS), service server's (SS) or client's (SC) token
    (``ros2 topic list`` shows the topic from it)."""
    if kind not in ("MP", "MS", "SS", "SC"):
        raise CatavsError(f"entity kind {kind!r}: use MP, MS, SS or SC")
    ns = validate_namespace(namespace)
    fqn = fully_qualified_name(ns, topic)
    return (f"{LIVELINESS_ROOT}/{domain_id}/{session_id}/{node_id}/{entity_id}/{kind}/{mangle(enclave)}/"
            f"{mangle(ns)}/{validate_node_name(node)}/{mangle(fqn)}/{dds_type_name(ros_type)}/{type_hash}/{qos}")
